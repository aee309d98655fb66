"""The ``broccoli-jax`` console command's entry point.

It sets up the Ctrl-C watchdog before importing the library (JAX and its companions
take seconds to import, and an interrupt there would otherwise be swallowed or end in a
traceback), then runs ``broccoli_jax.cli.main``. The watchdog: Python runs its own
SIGINT handler only between bytecodes, and XLA compiles for tens of seconds; the
signal's C-level wakeup byte reaches a thread at once, and when the command has not
ended within a second the thread removes the runs' temporary output folders
(``broccoli_jax.io.outputs.OutputFolder.in_progress``) and exits with status 130.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
import time

GRACE_S = 1.0
SIGINT_SEEN = threading.Event()
REPORTED = threading.Event()


def _command() -> str:
    return next((a for a in sys.argv[1:] if not a.startswith("-")), "")


def _watch(r: int) -> None:
    while True:
        byte = os.read(r, 1)
        if byte and byte[0] == signal.SIGINT:
            SIGINT_SEEN.set()
            time.sleep(GRACE_S)
            outputs = sys.modules.get("broccoli_jax.io.outputs")
            for tmp in list(getattr(getattr(outputs, "OutputFolder", None), "in_progress", ())):
                shutil.rmtree(tmp, ignore_errors=True)
            if not REPORTED.is_set():
                sys.stderr.write(f"broccoli-jax {_command()}: interrupted; nothing written\n")
                sys.stderr.flush()
            os._exit(130)


def _unraisable(hook):
    def quiet(info):
        # A Ctrl-C landing in a callback Python cannot raise from (a gc callback of
        # XLA's) is the watchdog's to handle, not a traceback to print.
        if not issubclass(info.exc_type, KeyboardInterrupt):
            hook(info)
    return quiet


def install() -> bool:
    """Starts the watchdog (once, from the main thread); False where it cannot run."""
    if threading.current_thread() is not threading.main_thread():
        return False
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    r, w = os.pipe()
    os.set_blocking(w, False)
    try:
        signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    except ValueError:
        return False
    threading.Thread(target=_watch, args=(r,), name="interrupt-watchdog", daemon=True).start()
    return True


def main() -> None:
    install()
    try:
        from broccoli_jax.cli import main as cli_main
    except BaseException:  # an interrupt during the library's import
        if SIGINT_SEEN.is_set() or sys.exc_info()[0] is KeyboardInterrupt:
            sys.stderr.write(f"broccoli-jax {_command()}: interrupted; nothing written\n")
            sys.stderr.flush()
            os._exit(130)
        raise
    sys.exit(cli_main(console=True))


if __name__ == "__main__":
    main()
