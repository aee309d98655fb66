"""Augmentation keeps grid and geometry consistent (thesis §4.3.3)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.cnn.augment import augment, rotate, translate
from broccoli_jax.geometry import normals
from broccoli_jax.synth import get_preset, iter_sequence
from broccoli_jax.types import KINECT_V2


@pytest.fixture(scope="module")
def frame():
    cloud = next(iter_sequence(3, get_preset("uk1"), frames=1))
    xyz = jnp.asarray(cloud.xyz)
    return xyz, normals(xyz).normals, jnp.asarray(cloud.label)


def _project(xyz):
    k = KINECT_V2
    return k.fx * xyz[..., 0] / xyz[..., 2] + k.cx, k.fy * xyz[..., 1] / xyz[..., 2] + k.cy


@pytest.mark.slow
@pytest.mark.parametrize("angle", [0.0, 0.7, -2.5, np.pi])
def test_rotated_points_project_onto_their_new_pixels(frame, angle):
    xyz, nrm, label = frame
    x2, n2, l2 = (np.asarray(a) for a in rotate(xyz, nrm, label, jnp.float32(angle)))
    fin = np.isfinite(x2).all(-1)
    assert fin.mean() > 0.3
    rows, cols = np.nonzero(fin)
    u, v = _project(x2[fin])
    # Nearest-neighbour resampling: within half a pixel's diagonal.
    assert np.max(np.hypot(u - cols, v - rows)) <= np.sqrt(0.5) + 1e-3
    # No point, no normal, no label.
    assert np.all(l2[~fin] == 0)


def test_rotation_carries_labels_normals_and_points_together(frame):
    xyz, nrm, label = (np.asarray(a) for a in frame)
    angle = 1.1
    x2, n2, l2 = (np.asarray(a) for a in rotate(*frame, jnp.float32(angle)))
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
    fin = np.isfinite(x2).all(-1) & np.isfinite(n2).all(-1)
    # Each output point is R times some input point with the same label and normal R n:
    # find it by projecting R^-1 p' back into the input grid.
    back = x2[fin] @ rot  # R^T p' = R^-1 p'
    u, v = _project(back)
    r, col = np.round(v).astype(int), np.round(u).astype(int)
    np.testing.assert_allclose(xyz[r, col], back, atol=1e-5)
    np.testing.assert_array_equal(label[r, col], l2[fin])
    np.testing.assert_allclose(nrm[r, col] @ rot.T, n2[fin], atol=1e-5)
    assert (l2 > 0).sum() > 0.5 * (label > 0).sum()


def test_translation_moves_every_point_by_one_offset_within_range(frame):
    xyz = frame[0]
    frac = jnp.array([0.5, -0.5, 0.25])
    moved = np.asarray(translate(xyz, frac))
    x = np.asarray(xyz)
    fin = np.isfinite(x).all(-1)
    np.testing.assert_array_equal(np.isfinite(moved).all(-1), fin)
    delta = moved[fin] - x[fin]
    span = x[fin].max(0) - x[fin].min(0)
    np.testing.assert_allclose(delta, np.broadcast_to(np.asarray(frac) * span, delta.shape),
                               atol=1e-5)


def test_augment_is_a_function_of_its_key(frame):
    fn = jax.jit(jax.vmap(augment, in_axes=(0, None, None, None)))
    keys = jax.random.split(jax.random.key(0), 2)
    a = fn(keys, *frame)
    b = fn(keys, *frame)
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    assert not np.array_equal(np.asarray(a[2][0]), np.asarray(a[2][1]))
