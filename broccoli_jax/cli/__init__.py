"""The ``broccoli-jax`` command: synth, show, demo, bench, train, detect, evaluate, track
(one module per command group: ``data``, ``demo``, ``bench``, ``detector``, ``tracker``)."""

from __future__ import annotations

import argparse
import sys

from broccoli_jax.cli.demo import demo_tracking

__all__ = ["main", "build_parser", "demo_tracking"]


class _Help(argparse.HelpFormatter):
    """Shows each option's default where its help does not already say it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text.lower() or action.default in (None, False, argparse.SUPPRESS)
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


def build_parser() -> argparse.ArgumentParser:
    from broccoli_jax._version import __version__
    from broccoli_jax.cli import bench, data, demo, detector, tracker

    p = argparse.ArgumentParser(prog="broccoli-jax", description="Find and follow broccoli "
                                "heads in organised RGB-D point clouds (after Montes, 2022).")
    p.add_argument("--version", action="version", version=f"broccoli-jax {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    data.add_commands(sub)
    demo.add_commands(sub)
    bench.add_commands(sub)
    detector.add_commands(sub)
    tracker.add_track_command(sub)
    for command in sub.choices.values():
        command.formatter_class = _Help
    return p


def _interrupt_events():
    """(seen, reported) of the console command's watchdog (``broccoli_jax_launch``),
    or events nobody sets when the command runs from Python."""
    import threading

    launch = sys.modules.get("broccoli_jax_launch")
    if launch is None:
        return threading.Event(), threading.Event()
    return launch.SIGINT_SEEN, launch.REPORTED


def main(argv: list[str] | None = None, *, console: bool = False) -> int:
    """The command line; ``console`` when it runs as the ``broccoli-jax`` command (its
    launcher watches for Ctrl-C), not from Python (tests, notebooks)."""
    args = build_parser().parse_args(argv)
    from broccoli_jax.io import DepthError, PCDError

    seen, _ = _interrupt_events()

    try:
        return args.func(args)
    except (PCDError, DepthError, FileNotFoundError, FileExistsError, NotADirectoryError,
            IsADirectoryError, PermissionError, ValueError) as err:
        if seen.is_set():
            return _interrupted(args.command, console)
        print(f"broccoli-jax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(args.command, console)
    except Exception:
        # A Ctrl-C inside an extension's import or a compiled call can surface as another
        # error (open3d's "initialization failed"): an interrupt all the same.
        if seen.is_set():
            return _interrupted(args.command, console)
        raise


def _interrupted(command: str, console: bool) -> int:
    # Outputs go to their folders whole or not at all (io.outputs), so an interrupt
    # leaves nothing half-written.
    print(f"broccoli-jax {command}: interrupted; nothing written", file=sys.stderr)
    _interrupt_events()[1].set()
    if console:
        # Not the interpreter's shutdown: it waits on XLA's compile threads (tens of
        # seconds) and can crash in them. The outputs were cleaned while unwinding.
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return 130


if __name__ == "__main__":
    sys.exit(main())
