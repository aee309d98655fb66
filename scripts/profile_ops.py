"""Where a compiled program's time goes, operation by operation (the profiles behind
``geometry/fastmath.py``'s reduction-free helpers and the normals' planes).

    .venv/bin/python scripts/profile_ops.py [PCD] [--program detector|chain|normals|edges|fec|tracker]
        [--runs 5] [--top 25]

Traces ``--runs`` warm runs of the program with ``jax.profiler`` and prints, per run,
the wall time, the summed time of the operations (both cores: it can exceed the wall
time), each stage's share (the ``jit(...)`` names in XLA's ``op_name`` metadata), and
the ``--top`` operations with their shapes. A ``ynn_fusion`` is XLA's library kernel for
a reduction; a ``concatenate`` fusion is evaluated element by element. Default frame:
the mOSD frame shipped in ``tests/data``.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

FRAME = Path(__file__).resolve().parents[1] / "tests" / "data" / "mosd" / "test30.pcd"


def program(name: str, xyz):
    """(compiled function, its arguments) for ``--program name`` on the frame ``xyz``."""
    import jax

    from broccoli_jax.detect.pipeline import detect
    from broccoli_jax.detect.training import default_model
    from broccoli_jax.evaluate.timing import kernel_stages
    from broccoli_jax.geometry import normals

    if name == "detector":
        model, cfg = default_model("oes", features="vfh")
        return jax.jit(lambda x: detect(x, model, cfg)), (xyz,)
    if name == "chain":
        return kernel_stages()["chain"], (xyz,)
    if name == "edges":  # the bench's edges stage, normals given
        return kernel_stages()["edges"], (xyz, normals(xyz).normals)
    if name == "fec":  # the bench's FEC clustering stage
        return kernel_stages()["fec_clusters"], (xyz,)
    if name == "tracker":  # the bench's step: 8 tracks x 100 particles on this frame
        from broccoli_jax.evaluate.timing import step_program
        from broccoli_jax.track import TrackerConfig, detect_and_observe

        model, cfg = default_model("oes", features="vfh")
        return step_program(*detect_and_observe(xyz, model, cfg),
                            config=TrackerConfig(capacity=8, particles=100))
    return jax.jit(lambda x: normals(x).normals), (xyz,)


def profile(fn, args, *, runs: int) -> tuple[list[float], dict, str]:
    """(wall ms per run, {operation: (summed us, count)}, compiled HLO text)."""
    import jax

    for _ in range(2):
        jax.block_until_ready(fn(*args))
    hlo = fn.lower(*args).compile().as_text()
    with tempfile.TemporaryDirectory() as d:
        jax.profiler.start_trace(d)
        for _ in range(runs):
            jax.block_until_ready(fn(*args))
        jax.profiler.stop_trace()
        files = glob.glob(f"{d}/plugins/profile/*/*.trace.json.gz")
        if not files:
            raise RuntimeError("jax.profiler wrote no trace")
        events = [e for e in json.load(gzip.open(files[0]))["traceEvents"] if e.get("ph") == "X"]
    wall = [e["dur"] / 1000 for e in events if "block_until_ready" in e["name"]]
    ops: dict = collections.defaultdict(lambda: [0.0, 0])
    for e in events:
        if not e["name"].startswith(("ThunkExecutor", "$", "Pjit", "CommonPjRt")):
            ops[e["name"]][0] += e["dur"]
            ops[e["name"]][1] += 1
    return wall, dict(ops), hlo


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("frame", nargs="?", default=str(FRAME), help="an organised PCD")
    ap.add_argument("--program", default="detector",
                    choices=("detector", "chain", "normals", "edges", "fec", "tracker"))
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args(argv)

    import jax.numpy as jnp

    from broccoli_jax.io import read_pcd

    xyz = jnp.asarray(read_pcd(args.frame).xyz, jnp.float32)
    wall, ops, hlo = profile(*program(args.program, xyz), runs=args.runs)
    stages: dict = collections.defaultdict(float)
    rows = []
    for name, (us, count) in ops.items():
        m = re.search(r"%" + re.escape(name) + r" = (\S+) .*?op_name=\"([^\"]*)\"", hlo)
        shape, op = (m.group(1), m.group(2)) if m else ("?", "?")
        jits = [j for j in re.findall(r"jit\((\w+)\)", op) if j not in ("detect", "chain", "tracker_step")]
        stages["/".join(jits[:2]) or "(top level)"] += us
        rows.append((us, count, name, shape, op))
    n = args.runs
    print(f"{args.program} on {args.frame}: wall median {np.median(wall):.1f} ms, operations "
          f"{sum(us for us, _ in ops.values()) / 1000 / n:.1f} ms a run")
    print("ms/run  stage")
    for stage, us in sorted(stages.items(), key=lambda kv: -kv[1]):
        print(f"{us / 1000 / n:6.2f}  {stage}")
    print("ms/run  calls  operation                       shape                      op_name (end)")
    for us, count, name, shape, op in sorted(rows, reverse=True)[:args.top]:
        print(f"{us / 1000 / n:6.2f}  {count // n:5d}  {name[:30]:30s}  {shape[:26]:26s}  {op[-60:]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
