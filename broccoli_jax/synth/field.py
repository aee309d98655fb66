"""A synthetic broccoli field: soil, plants, heads and leaves in world coordinates.

World frame: metres, ``x`` across the rows, ``y`` along the direction of travel, ``z``
up from the mean soil surface. A field is a static scene; the sensor moves over it
(see ``render.py``). Objects are kept as small parameter tables (one row per head or
leaf); their surfaces are sampled lazily, only when they come into view.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from broccoli_jax.synth.noise import cell_distance, fbm, rng_from_key
from broccoli_jax.synth.presets import FieldPreset

__all__ = ["Field", "make_field", "SOIL_CELL"]

SOIL_CELL = 0.0025  # soil height/colour grid spacing (m); a pixel covers ~2.5 mm at 0.9 m


@dataclasses.dataclass(frozen=True)
class Field:
    """The static scene. Tables are dicts of equal-length numpy arrays.

    heads: ``id`` (instance label >= 1), ``x``, ``y`` (centre), ``top`` (height of the
      dome's top above the soil), ``radius``, ``dome`` (vertical semi-axis),
      ``florets`` (count), ``immature`` (bool), ``seed``.
    leaves: ``x``, ``y``, ``z`` (base), ``azimuth`` (rad), ``length``, ``width``, ``rise``,
      ``droop``, ``arch``, ``bend``, ``tint``, ``head`` (index into heads it drapes over,
      -1 for none), ``seed``.
    soil_height, soil_rgb: grids over ``[x0, x0 + nx*SOIL_CELL) x [y0, ...)``.
    camera_y: the sensor's y position for each frame.
    """

    preset: FieldPreset
    seed: int
    heads: dict
    leaves: dict
    soil_height: np.ndarray
    soil_rgb: np.ndarray
    soil_origin: tuple[float, float]
    camera_y: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.camera_y.shape[0])

    def soil_at(self, x, y):
        """Bilinear soil height (m) at world ``(x, y)``."""
        gx = (np.asarray(x) - self.soil_origin[0]) / SOIL_CELL
        gy = (np.asarray(y) - self.soil_origin[1]) / SOIL_CELL
        ny, nx = self.soil_height.shape
        gx = np.clip(gx, 0, nx - 1.001)
        gy = np.clip(gy, 0, ny - 1.001)
        ix, iy = gx.astype(np.int64), gy.astype(np.int64)
        fx, fy = gx - ix, gy - iy
        h = self.soil_height
        return ((h[iy, ix] * (1 - fx) + h[iy, ix + 1] * fx) * (1 - fy)
                + (h[iy + 1, ix] * (1 - fx) + h[iy + 1, ix + 1] * fx) * fy)

    def head_table(self) -> list[dict]:
        """One JSON-ready record per head: id, centre, diameter, top height, maturity."""
        h = self.heads
        return [
            {"id": int(h["id"][i]), "x": float(h["x"][i]), "y": float(h["y"][i]),
             "diameter": float(2 * h["radius"][i]), "top": float(h["top"][i]),
             "immature": bool(h["immature"][i])}
            for i in range(len(h["id"]))
        ]


def _soil(rng: np.random.Generator, seed: int, xs: np.ndarray, ys: np.ndarray):
    x, y = np.meshgrid(xs, ys)
    ridge = 0.012 * np.cos(2 * np.pi * x / 0.76 + rng.uniform(0, 2 * np.pi))
    rough = 0.010 * fbm(x, y, 0.25, seed, octaves=3) + 0.0025 * fbm(x, y, 0.012, seed + 5, 2)
    d, ident = cell_distance(x, y, 0.04, seed + 11)
    clod_r = 0.008 + 0.012 * ident
    clods = (0.004 + 0.014 * ident) * np.clip(1 - (d / clod_r) ** 2, 0, None)
    height = (ridge + rough + clods).astype(np.float32)
    tone = 1.0 + 0.16 * fbm(x, y, 0.08, seed + 21, 3) + 0.10 * (ident - 0.5) * (clods > 0)
    wet = 0.5 + 0.5 * fbm(x, y, 0.6, seed + 31, 2)
    base = np.array([118.0, 92.0, 68.0]) * (0.85 + 0.3 * wet[..., None])
    rgb = base * tone[..., None] * (0.9 + 2.0 * height[..., None])
    stones = (fbm(x, y, 0.006, seed + 41, 1) > 0.93)[..., None]
    rgb = np.where(stones, np.array([170.0, 160.0, 145.0]), rgb)
    return height, np.clip(rgb, 0, 255).astype(np.uint8)


def make_field(key, preset: FieldPreset, *, frames: int | None = None) -> Field:
    """Lays out a field long enough for ``frames`` frames of ``preset`` (default: its own).

    Args:
      key: a JAX PRNG key or an int seed; the same key gives the same field.
      preset: the scene and sensor parameters.
      frames: number of frames the sensor will take.
    """
    frames = preset.frames if frames is None else int(frames)
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    rng = rng_from_key(key, 0)
    seed = int(rng.integers(0, 2**31 - 1))
    intr = preset.intrinsics
    half_w = 0.5 * intr.width / intr.fx * preset.soil_depth + 0.1
    half_h = 0.5 * intr.height / intr.fy * preset.soil_depth + 0.2
    camera_y = np.arange(frames) * preset.step
    y_lo, y_hi = camera_y[0] - half_h - 0.5, camera_y[-1] + half_h + 0.5

    xs = np.arange(-half_w, half_w, SOIL_CELL)
    ys = np.arange(y_lo, y_hi, SOIL_CELL)
    soil_height, soil_rgb = _soil(rng, seed, xs, ys)

    heads = {k: [] for k in ("id", "x", "y", "top", "radius", "dome", "florets", "immature",
                             "seed")}
    leaves = {k: [] for k in ("x", "y", "z", "azimuth", "length", "width", "rise", "droop",
                              "arch", "bend", "tint", "head", "over", "seed")}

    def add_leaf(x, y, z, azimuth, length, width, rise, droop, arch, bend, tint, head, over=False):
        for k, v in zip(leaves, (x, y, z, azimuth, length, width, rise, droop, arch, bend, tint,
                                 head, over, int(rng.integers(0, 2**31 - 1))), strict=True):
            leaves[k].append(v)

    for row_x in preset.rows:
        y = y_lo + rng.uniform(0, preset.plant_spacing)
        while y < y_hi:
            px = row_x + rng.normal(0, 0.02)
            py = y
            y += preset.plant_spacing * float(np.clip(rng.normal(1.0, 0.18), 0.6, 1.5))
            head_index = -1
            if rng.random() >= preset.missing_head_fraction:
                immature = bool(rng.random() < preset.immature_fraction)
                lo, hi = preset.immature_diameter if immature else preset.head_diameter
                radius = 0.5 * rng.uniform(lo, hi)
                top = rng.uniform(*preset.head_height) * (0.85 if immature else 1.0)
                head_index = len(heads["id"])
                for k, v in zip(heads, (head_index + 1, px, py, top, radius,
                                        radius * rng.uniform(0.40, 0.62),
                                        int(rng.integers(28, 64)), immature,
                                        int(rng.integers(0, 2**31 - 1))), strict=True):
                    heads[k].append(v)
            else:
                radius, top = 0.05, preset.head_height[0]
            # Leaves emerge from the stem below the head and rise outward; some reach
            # above the head's top, so depth alone cannot tell heads from leaves.
            n = int(rng.integers(preset.leaves_per_plant[0], preset.leaves_per_plant[1] + 1))
            az0 = rng.uniform(0, 2 * np.pi)
            for j in range(n):
                az = az0 + 2 * np.pi * j / n + rng.normal(0, 0.25)
                r0 = radius * rng.uniform(0.5, 0.85)  # from under the head: its rim occludes the leaf
                length = rng.uniform(*preset.leaf_length)
                rise = rng.uniform(*preset.leaf_rise)
                add_leaf(px + r0 * np.cos(az), py + r0 * np.sin(az),
                         top * rng.uniform(0.25, 0.6), az, length,
                         rng.uniform(*preset.leaf_width), rise, rise * rng.uniform(0.7, 1.6),
                         rng.uniform(-0.2, 0.35), rng.normal(0, 0.25), rng.uniform(0, 1),
                         head_index)
            if head_index >= 0:
                # Wrapper leaves arching over the head from its rim (heavier in Spain).
                for _ in range(int(rng.poisson(preset.over_head_leaves))):
                    beta = rng.uniform(0, 2 * np.pi)
                    add_leaf(px + 1.05 * radius * np.cos(beta), py + 1.05 * radius * np.sin(beta),
                             top + 0.01, beta + np.pi + rng.normal(0, 0.45),
                             2 * radius * rng.uniform(0.9, 2.2), rng.uniform(*preset.leaf_width),
                             rng.uniform(0.25, 0.6), rng.uniform(0.3, 0.9),
                             rng.uniform(0.0, 0.8), rng.normal(0, 0.3), rng.uniform(0, 1),
                             head_index, over=True)

    heads_np = {k: np.asarray(v) for k, v in heads.items()}
    leaves_np = {k: np.asarray(v) for k, v in leaves.items()}
    return Field(preset=preset, seed=seed, heads=heads_np, leaves=leaves_np,
                 soil_height=soil_height, soil_rgb=soil_rgb,
                 soil_origin=(float(xs[0]), float(ys[0])), camera_y=camera_y)
