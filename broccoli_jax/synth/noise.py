"""Procedural noise on the ground plane (numpy, vectorised): hashes, value noise, cells.

All functions are pure functions of coordinates and an integer ``seed``, so a field
looks the same whichever frame renders it and in whatever order.
"""

from __future__ import annotations

import numpy as np

__all__ = ["hash01", "value_noise", "fbm", "cell_distance", "rng_from_key"]

_M1, _M2, _M3 = np.uint32(0x85EBCA6B), np.uint32(0xC2B2AE35), np.uint32(0x27D4EB2F)


def rng_from_key(key, *extra: int) -> np.random.Generator:
    """A numpy Generator from a JAX PRNG key (or an int seed) plus extra stream ids."""
    if isinstance(key, (int, np.integer)):
        words = [int(key) & 0xFFFFFFFF, int(key) >> 32]
    else:
        import jax

        data = jax.random.key_data(key) if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key) \
            else key
        words = [int(w) for w in np.asarray(data, np.uint32).ravel()]
    return np.random.default_rng(np.random.SeedSequence(words + [int(e) for e in extra]))


def _hash(ix, iy, seed):
    with np.errstate(over="ignore"):
        h = (ix.astype(np.uint32) * _M1) ^ (iy.astype(np.uint32) * _M2) ^ (np.uint32(seed) * _M3)
        h ^= h >> np.uint32(15)
        h *= _M1
        h ^= h >> np.uint32(13)
        h *= _M2
        h ^= h >> np.uint32(16)
    return h


def hash01(ix, iy, seed):
    """Uniform [0, 1) numbers from integer lattice coordinates."""
    return _hash(np.asarray(ix), np.asarray(iy), seed).astype(np.float64) / 4294967296.0


def value_noise(x, y, cell: float, seed: int):
    """Smooth value noise in [-1, 1] with features about ``cell`` metres across."""
    gx, gy = np.asarray(x) / cell, np.asarray(y) / cell
    ix, iy = np.floor(gx), np.floor(gy)
    fx, fy = gx - ix, gy - iy
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    ix, iy = ix.astype(np.int64), iy.astype(np.int64)
    v00, v10 = hash01(ix, iy, seed), hash01(ix + 1, iy, seed)
    v01, v11 = hash01(ix, iy + 1, seed), hash01(ix + 1, iy + 1, seed)
    v = (v00 * (1 - fx) + v10 * fx) * (1 - fy) + (v01 * (1 - fx) + v11 * fx) * fy
    return 2.0 * v - 1.0


def fbm(x, y, cell: float, seed: int, octaves: int = 4, gain: float = 0.5):
    """Fractal sum of value noise: ``octaves`` layers, each half the size."""
    total, amp, norm = 0.0, 1.0, 0.0
    for o in range(octaves):
        total = total + amp * value_noise(x, y, cell / 2**o, seed + 7919 * o)
        norm += amp
        amp *= gain
    return total / norm


def cell_distance(x, y, cell: float, seed: int):
    """Distance (metres) to the nearest of one jittered feature point per ``cell``.

    Returns ``(distance, cell_id)``; ``cell_id`` is a per-cell uniform [0, 1) number,
    handy to vary the height or colour of each clod.
    """
    gx, gy = np.asarray(x) / cell, np.asarray(y) / cell
    ix, iy = np.floor(gx).astype(np.int64), np.floor(gy).astype(np.int64)
    best = np.full(np.shape(gx), np.inf)
    ident = np.zeros(np.shape(gx))
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            cx, cy = ix + dx, iy + dy
            px = cx + hash01(cx, cy, seed)
            py = cy + hash01(cx, cy, seed + 1)
            d = np.hypot(gx - px, gy - py)
            closer = d < best
            best = np.where(closer, d, best)
            ident = np.where(closer, hash01(cx, cy, seed + 2), ident)
    return best * cell, ident
