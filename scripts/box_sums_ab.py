"""Diagnostic: the covariance normals' window sums by four corner gathers (what
``geometry.surface`` does) against static-offset reads, one per window width, picked by
each pixel's width. Checks the two agree on every pixel whose window is used, then prints
alternating medians of warm compiled runs (ms).

    .venv/bin/python scripts/box_sums_ab.py FRAME.pcd [--rounds 3] [--repeats 20]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

PAD = 5  # half the widest window (smoothing size 10)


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

    @jax.jit
    def windows(xyz):
        # As ``surface.normals`` with its defaults (factor 0.02, smoothing size 10).
        z = xyz[..., 2]
        smooth = jnp.minimum(S.depth_change_distance(z, max_depth_change_factor=0.02), 10.0)
        rows, cols = jnp.arange(h)[:, None], jnp.arange(w)[None, :]
        inside = (rows >= 10) & (rows < h - 10) & (cols >= 10) & (cols < w - 10)
        ok = inside & jnp.isfinite(z) & (smooth > 2.0)
        kk = jnp.where(ok, smooth.astype(jnp.int32), 3)
        x0, y0 = jnp.clip(cols - kk // 2, 0, w), jnp.clip(rows - kk // 2, 0, h)
        return ok, kk, y0, x0, jnp.clip(y0 + kk, 0, h), jnp.clip(x0 + kk, 0, w)

    ok, kk, y0, x0, y1, x1 = windows(xyz)
    finite = jnp.isfinite(xyz).all(-1)
    mean = jnp.nanmean(xyz.reshape(-1, 3), 0)
    q = jnp.where(finite[..., None], jnp.round((xyz - mean) / S.QUANTUM), 0.0).astype(jnp.int32)
    pairs = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    chans = jnp.stack([finite.astype(jnp.int32), q[..., 0], q[..., 1], q[..., 2]]
                      + [q[..., i] * q[..., j] for i, j in pairs], 1)  # [H, C, W]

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
        for width in range(2, 11):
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
