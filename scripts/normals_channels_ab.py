"""Diagnostic: three ways to build the covariance normals' ten integer channels
(``geometry.surface._covariance_channels``: count, q, q_i q_j) with the summed-area table
after them: ``jnp.stack`` (what the library does), selects on a broadcast index, and
products of one [H, 4, W] array. Checks the three are equal bit for bit, then prints
alternating medians of warm compiled runs (ms).

    .venv/bin/python scripts/normals_channels_ab.py FRAME.pcd [--rounds 3] [--repeats 20]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax.evaluate.timing import median_ms
from broccoli_jax.geometry import surface as S
from broccoli_jax.io import read_pcd


def channels_select(xyz, finite):
    q = S._fixed_point(xyz, finite)
    planes = [finite.astype(jnp.int32), q[..., 0], q[..., 1], q[..., 2]] + [
        q[..., i] * q[..., j] for i, j in S._PAIRS]
    idx = jnp.arange(len(planes)).reshape(1, -1, 1)
    out = planes[-1][:, None, :]
    for i in range(len(planes) - 2, -1, -1):
        out = jnp.where(idx == i, planes[i][:, None, :], out)
    return out


def channels_products(xyz, finite):
    q = S._fixed_point(xyz, finite)
    base = jnp.transpose(jnp.concatenate([finite.astype(jnp.int32)[..., None], q], -1), (0, 2, 1))
    # (1, q0, q1, q2) x (1, q0, q1, q2): count, q, then q_i q_j in _PAIRS order (q is 0
    # where the count is)
    i = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 3])
    j = np.array([0, 1, 2, 3, 1, 2, 3, 2, 3, 3])
    return base[:, i, :] * base[:, j, :]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("frame")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args(argv)
    xyz = jnp.asarray(read_pcd(args.frame).xyz, jnp.float32)
    finite = jnp.isfinite(xyz).all(-1)
    variants = {name: jax.jit(lambda x, f, c=c: S._sat(c(x, f))) for name, c in (
        ("stack", S._covariance_channels), ("selects", channels_select),
        ("products", channels_products))}
    ref = np.asarray(variants["stack"](xyz, finite))
    for name, fn in variants.items():
        print(f"{name}: equal to stack bit for bit: {np.array_equal(np.asarray(fn(xyz, finite)), ref)}")
    times = {name: [] for name in variants}
    for _ in range(args.rounds):
        for name, fn in variants.items():
            times[name].append(median_ms(fn, xyz, finite, repeats=args.repeats))
    for name, ms in times.items():
        print(f"{name:9s} " + " / ".join(f"{m:.2f}" for m in ms) + " ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
