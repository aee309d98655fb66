"""Diagnostic: the bench's covariance normals, chain and FEC stages on one frame under
XLA CPU flags, each setting in a fresh process (medians of warm compiled runs, ms), and
whether the normals stay bit for bit those of the default flags.

    .venv/bin/python scripts/xla_flags_ab.py FRAME.pcd [--rounds 3]
        [--flags default xla_cpu_prefer_vector_width=256 ...]

(flags without their leading dashes; ``default`` is XLA's own settings.)

Each round runs every setting once, in turn, so that the machine's drift spreads
over all of them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

FLAGS = ("default", "xla_cpu_prefer_vector_width=256", "xla_cpu_use_thunk_runtime=false",
         "xla_cpu_use_xnnpack=true", "xla_cpu_use_fusion_emitters=false",
         "xla_cpu_enable_fast_min_max=true", "xla_cpu_parallel_codegen_split_count=1")

_CHILD = """
import json, sys
import jax.numpy as jnp, numpy as np
from broccoli_jax.evaluate.timing import kernel_stages, median_ms
from broccoli_jax.io import read_pcd
xyz = jnp.asarray(read_pcd(sys.argv[1]).xyz)
st = kernel_stages()
n = np.asarray(st["normals_covariance"](xyz))
ref = sys.argv[2]
same = None
try:
    same = bool(np.array_equal(n, np.load(ref), equal_nan=True))
except FileNotFoundError:
    np.save(ref, n)
print(json.dumps({"same_normals": same, **{k: round(median_ms(st[k], xyz, repeats=15), 2)
                  for k in ("normals_covariance", "chain", "fec_clusters")}}))
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("frame")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--flags", nargs="+", default=list(FLAGS),
                    help="XLA flags without their dashes, one setting each ('default': "
                    "none); the first setting's normals are the reference")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        ref = os.path.join(tmp, "normals.npy")
        for r in range(args.rounds):
            for flags in args.flags:
                xla = "" if flags == "default" else f"--{flags.lstrip('-')}"
                env = dict(os.environ, XLA_FLAGS=xla, JAX_ENABLE_COMPILATION_CACHE="false")
                out = subprocess.run([sys.executable, "-c", _CHILD, args.frame, ref], env=env,
                                     capture_output=True, text=True, check=True)
                row = json.loads(out.stdout.strip().splitlines()[-1])
                print(json.dumps({"round": r + 1, "flags": flags, **row}),
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
