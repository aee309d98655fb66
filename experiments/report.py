"""How the experiments write their reports: markdown and JSON written atomically, the
header that names the command which reproduces them, tables and figures."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def publish(out: Path, name: str, text: str, results) -> None:
    """Writes ``name``.md and ``name``.json to ``out`` (atomically) and prints the table."""
    write_atomic(out / f"{name}.md", text)
    write_atomic(out / f"{name}.json", json.dumps(results, indent=2))
    print(text)


def feature_note(features: str) -> str:
    """A report's sentence on a detector's ``DetectorConfig.features`` past the thesis's
    VFH ('' for VFH)."""
    return {"vfh+shape": " Features: VFH and the segment's size and shape "
            "(describe.segment_shape; past the thesis, which classifies VFH alone).",
            "points": " Classifier: a PointNet on a 12 x 12 lattice of each segment's "
            "points read from the full grid, their normals and relief (describe."
            "segment_lattice), and its size and shape (classify.PointNetModel, trained "
            "with augmentation of roll, tilt, size, noise and missing points), in place of "
            "VFH and the SVM; past the thesis."}.get(features, "")


def feature_suffix(features: str) -> str:
    """What an experiment appends to its output names for ``DetectorConfig.features``:
    "" for the thesis's VFH, "_shape" with the size and shape block, "_points" for the
    point classifier."""
    return {"vfh+shape": "_shape", "points": "_points"}.get(features, "")


def save_figure(fig, out: Path, name: str, *, dpi: int = 120) -> Path:
    """Lays out ``fig``, writes ``out/name`` and closes it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / name, dpi=dpi)
    plt.close(fig)
    return out / name


def pct(v: float) -> str:
    return f"{100 * v:.1f}"


def write_atomic(path: Path, text: str) -> Path:
    from broccoli_jax.io.atomic import atomic_write

    with atomic_write(path, "w") as f:
        f.write(text)
    return path


def header(title: str) -> str:
    import platform

    return (f"# {title}\n\nbroccoli-jax, {time.strftime('%Y-%m-%d')}, {platform.machine()} "
            f"{os.cpu_count()} cores, JAX {jax.__version__} ({jax.default_backend()}). "
            f"Reproduce: `{command()}`\n")


def command() -> str:
    """The command line that is running, as ``python -m experiments.NAME ARGS``."""
    name = Path(sys.argv[0]).stem
    return " ".join([".venv/bin/python -m", f"experiments.{name}"] + sys.argv[1:])


def md_table(head: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def synthetic_main(doc: str, run, argv=None, *, features: bool = False,
                   realtime: bool = False, options: argparse.ArgumentParser | None = None
                   ) -> int:
    """The command line the synthetic-field experiments share; ``features``: ``run``
    takes ``features=`` (``DetectorConfig.features``) and the command ``--features``;
    ``realtime``: ``run`` takes ``realtime=`` and the command ``--realtime``.
    ``options``: a parser (``add_help=False``) of an experiment's own options, listed in
    ``--help`` with the rest and passed to ``run`` as keywords (their ``dest`` names)."""

    from experiments.protocol import METHODS

    ap = _parser(doc, options, frames=300, help="frames per preset (thesis: 300)")
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    if features:
        from broccoli_jax.detect import FEATURE_SETS

        ap.add_argument("--features", choices=FEATURE_SETS, default="vfh",
                        help="the classifier's features: the thesis's VFH, VFH and the "
                        "segment's size and shape (writes the table as NAME_shape), or "
                        "'points', the point classifier (NAME_points)")
    if realtime:
        ap.add_argument("--realtime", action="store_true",
                        help="the real-time detector (DetectorConfig.realtime: every 2nd "
                        "row and column); writes the table as NAME_realtime")
    args = ap.parse_args(argv)
    extra = {"features": args.features} if features else {}
    if realtime:
        extra["realtime"] = args.realtime
    extra.update(_own(args, options))
    run(args.frames, args.methods, args.out, cache=not args.no_cache, progress=not args.quiet,
        **extra)
    return 0


def field_main(doc: str, run, argv=None, *, frames: int,
               options: argparse.ArgumentParser | None = None) -> int:
    """The command line of an experiment on fields of its own (no ``--methods``):
    ``--frames`` (default ``frames``), ``--out``, ``--no-cache``, ``--quiet`` and
    ``options``' own, passed to ``run(frames, out, cache=, progress=, **own)``."""
    ap = _parser(doc, options, frames=frames, help="frames per field")
    args = ap.parse_args(argv)
    run(args.frames, args.out, cache=not args.no_cache, progress=not args.quiet,
        **_own(args, options))
    return 0


def _parser(doc: str, options, *, frames: int, help: str) -> argparse.ArgumentParser:
    from experiments.protocol import RESULTS

    ap = argparse.ArgumentParser(description=doc.splitlines()[0],
                                 parents=[options] if options is not None else [])
    ap.add_argument("--frames", type=int, default=frames, help=help)
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    return ap


def _own(args, options) -> dict:
    return {} if options is None else {k: getattr(args, k)
                                       for k in vars(options.parse_args([]))}
