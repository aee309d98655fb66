"""Diagnostic: XLA's elementwise atan2 / cos / sin / exp against fastmath's polynomials
on one 512 x 424 grid. Medians of warm compiled runs (ms).

    .venv/bin/python scripts/fastmath_timing.py [--repeats 25]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=25)
    args = ap.parse_args(argv)

    from broccoli_jax.evaluate.timing import median_ms
    from broccoli_jax.geometry.fastmath import atan2, cos_sin

    rng = np.random.default_rng(0)
    y, x = (jnp.asarray(rng.normal(size=(424, 512)), jnp.float32) for _ in range(2))
    t = jnp.asarray(rng.uniform(-np.pi / 2, np.pi / 2, (424, 512)), jnp.float32)
    rows = [("jnp.arctan2", jnp.arctan2, (y, x)), ("fastmath.atan2", atan2, (y, x)),
            ("jnp.cos + jnp.sin", lambda a: (jnp.cos(a), jnp.sin(a)), (t,)),
            ("fastmath.cos_sin", cos_sin, (t,)), ("jnp.exp", jnp.exp, (t,))]
    for name, fn, a in rows:
        print(f"{name:20s} {median_ms(jax.jit(fn), *a, repeats=args.repeats):6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
