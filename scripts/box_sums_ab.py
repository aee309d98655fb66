"""Diagnostic: the covariance normals' window sums by four corner gathers (what
``geometry.surface`` does) against static-offset reads, one per window width, picked by
each pixel's width. Checks the two agree on every pixel whose window is used, then prints
alternating medians of warm compiled runs (ms).

    .venv/bin/python scripts/box_sums_ab.py FRAME.pcd [--rounds 3] [--repeats 20]
"""

from __future__ import annotations

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np

SMOOTHING = 10.0  # the normals' default smoothing size: windows 2 to 10 px wide
PAD = int(SMOOTHING) // 2  # half the widest window


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("frame")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args(argv)

    from broccoli_jax.evaluate.timing import median_ms
    from broccoli_jax.geometry import surface as S
    from broccoli_jax.io import read_pcd

    xyz = jnp.asarray(read_pcd(args.frame).xyz)
    h, w, _ = xyz.shape

    ok, kk, y0, x0, y1, x1 = jax.jit(functools.partial(
        S._windows, max_depth_change_factor=0.02, smoothing_size=SMOOTHING))(xyz[..., 2])
    chans = S._covariance_channels(xyz, jnp.isfinite(xyz).all(-1))  # [H, C, W]

    @jax.jit
    def gathers(chans, y0, x0, y1, x1):
        return S._box(S._sat(chans), y0, x0, y1, x1)

    @jax.jit
    def static_offsets(chans, kk):
        s = jax.lax.associative_scan(jnp.add, S._cumsum0(chans), axis=2)
        s = jnp.pad(s, ((1 + PAD, PAD), (0, 0), (1 + PAD, PAD)))  # [H + 1 + 2 PAD, C, ...]

        def at(r, c):
            return jax.lax.slice(s, (r, 0, c), (r + h, s.shape[1], c + w))

        out = None
        for width in range(2, int(SMOOTHING) + 1):
            r0 = PAD - width // 2
            r1 = r0 + width
            box = at(r1, r1) - at(r0, r1) - at(r1, r0) + at(r0, r0)
            out = box if out is None else jnp.where((kk == width)[:, None, :], box, out)
        return jnp.transpose(out, (1, 0, 2))

    a = np.asarray(gathers(chans, y0, x0, y1, x1))
    b = np.asarray(static_offsets(chans, kk))
    mask = np.asarray(ok)
    print(f"{args.frame}: {mask.sum()} pixels whose window is used; the two agree on all of them: "
          f"{np.array_equal(a[:, mask], b[:, mask])}")
    for r in range(args.rounds):
        g = median_ms(gathers, chans, y0, x0, y1, x1, repeats=args.repeats)
        o = median_ms(static_offsets, chans, kk, repeats=args.repeats)
        print(f"round {r + 1}: gathers {g:.1f} ms, static offsets {o:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
