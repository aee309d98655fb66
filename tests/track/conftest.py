"""A small synthetic scene for the tracker: domes ("heads") on a plane moving down the
image at a known speed, with exact boxes as detections."""

from __future__ import annotations

import numpy as np
import pytest

from broccoli_jax.geometry import normals

H, W, FX = 120, 96, 365.0


def dome_scene(centres, *, radius=12.0, h=H, w=W):
    """xyz f32[h, w, 3] of a plane at 0.8 m with spherical-cap domes at pixel centres
    (row, col); label i32[h, w] (k+1 on dome k); boxes f32[N, 4] of each visible dome."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    z = np.full((h, w), 0.8)
    label = np.zeros((h, w), np.int32)
    for k, (r, c) in enumerate(centres):
        d2 = (v - r) ** 2 + (u - c) ** 2
        inside = d2 < radius ** 2
        z = np.where(inside, 0.8 - 0.03 * np.sqrt(np.clip(1 - d2 / radius ** 2, 0, 1)), z)
        label[inside] = k + 1
    xyz = np.stack([(u - w / 2) * z / FX, (v - h / 2) * z / FX, z], -1).astype(np.float32)
    boxes = []
    for k in range(len(centres)):
        rr, cc = np.nonzero(label == k + 1)
        boxes.append([rr.min(), cc.min(), rr.max(), cc.max()] if len(rr) else [0, 0, -1, -1])
    return xyz, label, np.asarray(boxes, np.float32).reshape(-1, 4)


@pytest.fixture(scope="module")
def moving_domes():
    """16 frames: two domes moving down 8 px/frame; dome 2 enters at the top at frame 4,
    dome 1 leaves at the bottom near the end. The detector misses dome 1 on frames 7
    and 8 and reports one false positive on the bare plane at frame 9.

    Returns (Observation [F], Measurements [F, K=4], labels [F, H, W], speed)."""
    return domes_sequence(16)


def domes_sequence(n: int, *, speed: float = 8.0):
    """``moving_domes`` with n frames (domes past the bottom leave the image)."""
    import jax.numpy as jnp

    from broccoli_jax.track import Measurements, Observation

    k = 4
    xyzs, nrms, labels, boxes, valid = [], [], [], [], []
    for f in range(n):
        centres = [(20 + speed * f, 30), (-4 + speed * max(f - 4, 0) if f >= 4 else -40, 66)]
        centres = [c for c in centres if c[0] > -radius_margin()]
        xyz, lab, bx = dome_scene(centres)
        xyzs.append(xyz)
        nrms.append(np.asarray(normals(xyz).normals))
        labels.append(lab)
        b = np.zeros((k, 4), np.float32)
        ok = np.zeros(k, bool)
        for i, box in enumerate(bx):
            if box[2] >= box[0] and (box[2] - box[0]) >= 8:
                b[i], ok[i] = box, True
        if f in (7, 8):
            ok[0] = False
        if f == 9:
            b[3], ok[3] = (60, 78, 76, 94), True
        boxes.append(b)
        valid.append(ok)
    obs = Observation(xyz=jnp.asarray(np.stack(xyzs)), normals=jnp.asarray(np.stack(nrms)))
    meas = Measurements(box=jnp.asarray(np.stack(boxes)),
                        centroid=jnp.zeros((n, k, 3), jnp.float32),
                        valid=jnp.asarray(np.stack(valid)), detected=jnp.ones(n, bool))
    return obs, meas, np.stack(labels), speed


def radius_margin():
    return 12.0
