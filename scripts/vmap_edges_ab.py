"""Diagnostic: the bench's chain and edges stages on one frame and under ``vmap`` over
four copies of it (medians of warm compiled runs, ms), to see what batching costs.

    .venv/bin/python scripts/vmap_edges_ab.py FRAME.pcd [FRAME.pcd ...] [--repeats 7]

Run from a checkout with ``PYTHONPATH=CHECKOUT`` (from a folder outside this one) to
compare commits.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from broccoli_jax.evaluate.timing import kernel_stages, median_ms
from broccoli_jax.geometry import normals
from broccoli_jax.io import read_pcd


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("frames", nargs="+")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    stages = kernel_stages()
    chain, edges = stages["chain"], stages["edges"]
    for path in args.frames:
        x = jnp.asarray(read_pcd(path).xyz, jnp.float32)
        n = normals(x).normals
        xs, ns = jnp.stack([x] * 4), jnp.stack([n] * 4)
        r = args.repeats
        row = {"chain": median_ms(chain, x, repeats=r),
               "vmap chain x4": median_ms(jax.jit(jax.vmap(chain)), xs, repeats=r),
               "edges": median_ms(edges, x, n, repeats=r),
               "vmap edges x4": median_ms(jax.jit(jax.vmap(edges)), xs, ns, repeats=r)}
        print(path, " ".join(f"{k}={v:.1f}ms" for k, v in row.items()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
