"""The sensor: renders organised Kinect-v2-like frames of a Field.

Geometry: the soil is ray-cast per pixel against its height grid; heads and leaves
are dense surface samples projected through the pinhole and z-buffered
(``np.minimum.at``), so leaves occlude heads and each other as they would. Then the
sensor's faults are applied (``sensor_effects``): range-dependent depth noise, mixed
("flying") pixels at depth jumps, no return on steep surfaces and in random holes,
invalid borders outside the preset's field of view, and colourless bands at the top
and bottom, where the RGB image did not cover the depth image.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from broccoli_jax.synth.field import SOIL_CELL, Field
from broccoli_jax.synth.noise import rng_from_key
from broccoli_jax.synth.surfaces import head_samples, leaf_samples
from broccoli_jax.types import Cloud

__all__ = ["Renderer", "camera_pose"]


def camera_pose(field: Field, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """(centre f64[3] in world metres, rotation f64[3, 3] world -> camera) of a frame.

    The camera looks straight down (optionally tilted about its x axis); image x is
    world x and image y is world -y, so the field moves down the image as the
    sensor travels along +y. With ``preset.bounce`` its height oscillates by that
    amplitude every ``bounce_period`` frames (depth, sizes and image speeds change).
    """
    pre = field.preset
    lift = getattr(pre, "bounce", 0.0) * np.sin(2 * np.pi * frame / getattr(pre, "bounce_period",
                                                                             10.0))
    centre = np.array([0.0, field.camera_y[frame], pre.soil_depth + lift])
    r0 = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    t = np.deg2rad(pre.tilt_deg)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(t), -np.sin(t)], [0.0, np.sin(t), np.cos(t)]])
    return centre, rx @ r0


class Renderer:
    """Renders frames of one field, caching the surface samples of objects in view.

    Args:
      field: the scene.
      spacing: surface sample spacing in metres; by default 0.6 of a pixel's footprint
        at the nearest plausible depth, so that samples leave no holes.
    """

    def __init__(self, field: Field, *, spacing: float | None = None):
        self.field = field
        pre, intr = field.preset, field.preset.intrinsics
        self._fx = max(intr.fx, intr.fy)
        self._spacing = spacing
        u = (np.arange(intr.width) - intr.cx) / intr.fx
        v = (np.arange(intr.height) - intr.cy) / intr.fy
        uu, vv = np.meshgrid(u, v)
        self.rays = np.stack([uu, vv, np.ones_like(uu)], axis=-1)  # camera frame, z = 1
        # Only what can land inside the preset's valid field of view is rendered.
        tilt = abs(np.tan(np.deg2rad(pre.tilt_deg)))
        tan_x = min(0.5 * pre.view_width / pre.distance, 0.5 * intr.width / intr.fx)
        tan_y = min(0.5 * pre.view_height / pre.distance, 0.5 * intr.height / intr.fy)
        self._half_x = tan_x * (pre.soil_depth + pre.bounce) + 0.02
        self._half_y = (tan_y + tilt) * (pre.soil_depth + pre.bounce) + 0.02
        h, l = field.heads, field.leaves
        n_h, n_l = len(h["id"]), len(l["x"])
        reach = 1.3 * l["length"]
        peak = l["z"] + l["length"] * np.where(
            l["rise"] < 2 * l["droop"], l["rise"] ** 2 / (4 * l["droop"]), l["rise"] - l["droop"])
        top_of = np.where(l["head"] >= 0, h["top"][np.maximum(l["head"], 0)] + 0.02, 0.0) \
            if n_h else np.zeros(n_l)
        # One row per object: x_lo, x_hi, y_lo, y_hi, highest point above the soil.
        self._kinds = [("h", i) for i in range(n_h)] + [("l", j) for j in range(n_l)]
        self._box = np.concatenate([
            np.stack([h["x"] - h["radius"], h["x"] + h["radius"], h["y"] - h["radius"],
                      h["y"] + h["radius"], h["top"]], -1).reshape(n_h, 5),
            np.stack([l["x"] - reach, l["x"] + reach, l["y"] - reach, l["y"] + reach,
                      np.maximum(peak, top_of) + 0.02], -1).reshape(n_l, 5),
        ])
        self._rot = camera_pose(field, 0)[1]
        self._cache: dict = {}
        self._buffer = np.zeros((0, 3), np.float32)
        self._soil = None

    def spacing(self, height: float) -> float:
        """Sample spacing (m) for an object reaching ``height`` above the soil.

        0.65 of a pixel's footprint at the object's nearest depth: a square grid
        finer than footprint / sqrt(2) puts a sample in every pixel it covers.
        """
        if self._spacing is not None:
            return self._spacing
        pre = self.field.preset
        near = max(pre.soil_depth - pre.bounce - height
                   - abs(np.tan(np.deg2rad(pre.tilt_deg))) * 0.6, 0.15)
        return 0.65 * near / self._fx

    def _samples(self, kind: str, i: int, height: float):
        f = self.field
        if kind == "h":
            pts, rgb = head_samples(f.heads, i, self.spacing(height))
            label = int(f.heads["id"][i])
        else:
            pts, rgb = leaf_samples(f.leaves, i, self.spacing(height), soil_at=f.soil_at,
                                    heads=f.heads)
            label = 0
        # Stored in the camera's orientation: frames differ only by a translation.
        return pts @ self._rot.T.astype(np.float32), rgb, np.full(len(pts), label, np.int32)

    def _in_view(self, frame: int):
        cy = self.field.camera_y[frame]
        b = self._box
        seen = np.flatnonzero((b[:, 1] > -self._half_x) & (b[:, 0] < self._half_x)
                              & (b[:, 3] > cy - self._half_y) & (b[:, 2] < cy + self._half_y))
        cache = {}
        for n in seen:
            key = self._kinds[n]
            cache[key] = self._cache.get(key) or self._samples(*key, b[n, 4])
        self._cache = cache
        return list(cache)

    def geometry(self, frame: int):
        """Noise-free render: (depth f32[H, W], rgb u8[H, W, 3], label i32[H, W])."""
        f, intr = self.field, self.field.preset.intrinsics
        centre, rot = camera_pose(f, frame)
        if self._soil is None:  # the soil grids go to the device once per field
            self._soil = (jnp.asarray(f.soil_height), jnp.asarray(f.soil_rgb),
                          jnp.asarray(self.rays @ rot, jnp.float32))
        t, soil_rgb = _soil_raycast(*self._soil, jnp.asarray(centre, jnp.float32),
                                    jnp.asarray(f.soil_origin, jnp.float32), SOIL_CELL)
        depth = np.array(t).ravel()
        rgb = np.array(soil_rgb).reshape(-1, 3)
        label = np.zeros(depth.shape, np.int32)

        keys = self._in_view(frame)
        if keys:
            counts = [len(self._cache[k][0]) for k in keys]
            n = int(sum(counts))
            size = 1 << max(20, (n - 1).bit_length())  # powers of two: few shapes to compile
            if self._buffer.shape[0] != size:
                self._buffer = np.zeros((size, 3), np.float32)
            np.concatenate([self._cache[k][0] for k in keys], out=self._buffer[:n])
            offset = (rot @ centre).astype(np.float32)
            depth_j, winner = _zbuffer(self._buffer, offset, n, depth, intr.fx, intr.fy,
                                       intr.cx, intr.cy, intr.width, intr.height)
            depth = np.array(depth_j)
            winner = np.asarray(winner)
            got = winner >= 0
            rgb[got] = np.concatenate([self._cache[k][1] for k in keys])[winner[got]]
            label[got] = np.concatenate([self._cache[k][2] for k in keys])[winner[got]]
        shape = (intr.height, intr.width)
        return depth.reshape(shape), rgb.reshape(shape + (3,)), label.reshape(shape)

    def frame(self, key, frame: int) -> Cloud:
        """Frame ``frame`` with sensor faults; noise drawn from ``key`` and the frame index."""
        depth, rgb, label = self.geometry(frame)
        rng = rng_from_key(key, 1, frame)
        depth, rgb, label = sensor_effects(rng, depth, rgb, label, self.field.preset)
        xyz = self.rays.astype(np.float32) * depth[..., None]
        return Cloud.from_xyz(xyz, rgb, label)


@functools.partial(jax.jit, static_argnames=("cell",))
def _soil_raycast(height, rgb, dirs, centre, origin, cell):
    """Depth along each pixel's ray to the soil's height grid, and the soil colour there.

    Fixed-point iteration on ``t = (h(x(t), y(t)) - c_z) / d_z``: the soil's slopes are
    gentle, so two steps from the flat plane converge to well under a millimetre.
    """
    ny, nx = height.shape

    def lookup(x, y):
        gx = jnp.clip((x - origin[0]) / cell, 0, nx - 1.001)
        gy = jnp.clip((y - origin[1]) / cell, 0, ny - 1.001)
        ix, iy = gx.astype(jnp.int32), gy.astype(jnp.int32)
        fx, fy = gx - ix, gy - iy
        return ((height[iy, ix] * (1 - fx) + height[iy, ix + 1] * fx) * (1 - fy)
                + (height[iy + 1, ix] * (1 - fx) + height[iy + 1, ix + 1] * fx) * fy), ix, iy

    t = -centre[2] / dirs[..., 2]
    for _ in range(3):
        h, ix, iy = lookup(centre[0] + t * dirs[..., 0], centre[1] + t * dirs[..., 1])
        t = (h - centre[2]) / dirs[..., 2]
    return t, rgb[iy, ix]


@functools.partial(jax.jit, static_argnames=("fx", "fy", "cx", "cy", "width", "height"))
def _zbuffer(cam, offset, n, depth, fx, fy, cx, cy, width, height):
    """Z-buffers camera-frame samples ``cam - offset`` (first ``n`` rows) over ``depth``.

    Returns (depth f32[H*W], winner i32[H*W]: the sample seen at each pixel, -1 where
    the background in ``depth`` stays nearest).
    """
    cam = cam - offset
    z = cam[:, 2]
    u = jnp.rint(fx * cam[:, 0] / z + cx)
    v = jnp.rint(fy * cam[:, 1] / z + cy)
    idx = jnp.arange(cam.shape[0], dtype=jnp.int32)
    ok = (idx < n) & (z > 0.05) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    dump = width * height  # out-of-range index: dropped by the scatter
    pix = jnp.where(ok, v.astype(jnp.int32) * width + u.astype(jnp.int32), dump)
    depth = jnp.asarray(depth).at[pix].min(z, mode="drop")
    won = ok & (z <= depth[jnp.minimum(pix, dump - 1)])
    winner = jnp.full(depth.shape, -1, jnp.int32).at[jnp.where(won, pix, dump)].max(
        idx, mode="drop")
    return depth, winner


def _neighbour_stack(a):
    """The 4-neighbours of every pixel, [4, H, W], edge-replicated."""
    p = np.pad(a, 1, mode="edge")
    return np.stack([p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]])


def sensor_effects(rng: np.random.Generator, depth, rgb, label, preset):
    """Applies a time-of-flight sensor's faults to a clean render.

    Returns (depth with NaN for no return, rgb, label with 0 where no return).
    """
    intr = preset.intrinsics
    h, w = depth.shape
    depth = depth.astype(np.float32).copy()
    rgb = rgb.copy()
    label = label.copy()

    # Mixed pixels: a time-of-flight pixel straddling a depth jump returns a depth in
    # between the two surfaces, floating in the air ("flying pixels").
    nb = _neighbour_stack(depth)
    jump = nb - depth[None]
    far = np.argmax(np.abs(jump), axis=0)
    biggest = np.take_along_axis(jump, far[None], 0)[0]
    # The straddling pixel is the one on the far side; the sensor's own flying-pixel
    # filter blanks some of them (the NaN rings round objects in real Kinect v2 frames).
    edge = biggest < -0.02 * depth
    u = rng.random((h, w))
    fly = edge & (u < preset.flying_fraction)
    blanked = edge & ~fly & (u < preset.flying_fraction + preset.flying_blanked)
    alpha = rng.uniform(0.15, 0.85, (h, w)).astype(np.float32)
    depth = np.where(fly, depth + alpha * biggest, depth)
    label = np.where(fly, 0, label)

    # Surfaces seen at grazing angles return nothing.
    gy, gx = np.gradient(depth)
    slope = np.hypot(gx, gy) * intr.fx / depth  # tan of the angle to the image plane
    drop = ((slope > 3.5) & ~fly & (rng.random((h, w)) < 0.7)) | blanked
    # Random holes (dark or specular patches) and scattered single-pixel dropouts.
    yy, xx = np.mgrid[0:h, 0:w]
    for _ in range(int(rng.poisson(preset.dropout_blobs))):
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        ry, rx = rng.uniform(2, 10), rng.uniform(2, 14)
        y0, y1 = int(max(cy - ry, 0)), int(min(cy + ry + 1, h))
        x0, x1 = int(max(cx - rx, 0)), int(min(cx + rx + 1, w))
        sub = ((yy[y0:y1, x0:x1] - cy) / ry) ** 2 + ((xx[y0:y1, x0:x1] - cx) / rx) ** 2 < 1
        drop[y0:y1, x0:x1] |= sub
    drop |= rng.random((h, w)) < 0.002

    # Outside the preset's field of view (the casing) and in the lens's dark corners.
    x_at = (xx - intr.cx) / intr.fx * preset.distance
    y_at = (yy - intr.cy) / intr.fy * preset.distance
    outside = (np.abs(x_at) > 0.5 * preset.view_width) | (np.abs(y_at) > 0.5 * preset.view_height)
    corner = ((xx - intr.cx) / (0.5 * w)) ** 2 + ((yy - intr.cy) / (0.5 * h)) ** 2 > 1.7
    drop |= outside | corner

    # Axial noise growing with the square of range (Kinect v2: ~1-2 mm at 0.75 m).
    sigma = preset.depth_noise * (depth / 0.75) ** 2
    depth = depth + sigma * rng.standard_normal((h, w)).astype(np.float32)
    depth = np.where(drop, np.nan, depth).astype(np.float32)
    label = np.where(drop, 0, label).astype(np.int32)

    noisy = rgb.astype(np.int16) + rng.integers(-4, 5, rgb.shape, dtype=np.int16)
    rgb = np.clip(noisy, 0, 255).astype(np.uint8)
    band = preset.band_rows
    if band > 0:
        rgb[:band] = 0
        rgb[h - band:] = 0
    return depth, rgb, label
