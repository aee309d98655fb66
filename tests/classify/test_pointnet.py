"""The point classifier: learns domes from flat patches on lattice samples, keeps its
decisions through a save and load, refuses foreign files, and its augmentation keeps
what it must (unit normals, the samples it drops stay zero, identity when off)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.classify import ModelError
from broccoli_jax.classify.pointnet import (
    Augment,
    augment,
    fit_pointnet,
    load_pointnet,
    save_pointnet,
)
from broccoli_jax.describe.lattice import LATTICE_CHANNELS, XYZ_SCALE

SIDE = 6
OFF = Augment(roll=0.0, tilt=0.0, scale=0.0, noise=0.0, normal_noise=0.0, dropout=0.0)


def _segments(n, seed):
    """n lattices of domes (label 1) and flat tilted patches (0) of random size, with the
    6 shape numbers; features as ``DetectorConfig(features="points")`` lays them out."""
    rng = np.random.default_rng(seed)
    v, u = (np.mgrid[0:SIDE, 0:SIDE].reshape(2, -1) + 0.5) / SIDE * 2 - 1
    rows, ys = [], []
    for i in range(n):
        dome = i % 2
        r = rng.uniform(0.03, 0.06)
        slope = rng.uniform(-0.5, 0.5, 2) * (1 - dome)
        z = -dome * 0.4 * r * (1 - u**2 - v**2) + slope[0] * r * u + slope[1] * r * v
        p = np.stack([r * u, r * v, z], -1)
        g = np.stack([-dome * 0.8 * u + slope[0], -dome * 0.8 * v + slope[1], -np.ones_like(u)], -1)
        nrm = g / np.linalg.norm(g, axis=-1, keepdims=True)
        inside = (u**2 + v**2 < 1.0).astype(float)
        samples = np.concatenate([(p - p.mean(0)) / XYZ_SCALE, nrm,
                                  np.full((len(u), 1), 0.3 * dome), inside[:, None]], -1)
        samples *= inside[:, None]
        shape = [np.log(200 + 400 * r / 0.06) / 10, r / 0.1, r / 0.1, 0.01, 1.0, 0.1]
        rows.append(np.concatenate([samples.ravel(), shape]))
        ys.append(dome)
    return np.asarray(rows, np.float32), np.asarray(ys)


@pytest.fixture(scope="module")
def fitted():
    x, y = _segments(200, 0)
    return fit_pointnet(jax.random.key(0), x, y, widths=(16, 32), head=(16,), steps=300,
                        batch=64, meta={"method": "oes"})


def test_learns_domes_from_flat_patches(fitted):
    xt, yt = _segments(100, 1)
    score = np.asarray(fitted.calibrated(fitted.decision(jnp.asarray(xt))))
    assert np.mean((score >= 0.5) == yt) > 0.95
    assert fitted.n_features == xt.shape[1] and fitted.samples == SIDE * SIDE


def test_save_load_roundtrip_and_errors(fitted, tmp_path):
    x, _ = _segments(20, 2)
    back = load_pointnet(save_pointnet(tmp_path / "pn.npz", fitted))
    np.testing.assert_allclose(np.asarray(back.decision(x)), np.asarray(fitted.decision(x)),
                               rtol=1e-6, atol=1e-6)
    assert back.widths == (16, 32) and back.head == (16,) and back.meta["method"] == "oes"
    (tmp_path / "junk.npz").write_bytes(b"nope")
    with pytest.raises(ModelError, match="junk.npz"):
        load_pointnet(tmp_path / "junk.npz")
    with pytest.raises(ValueError, match="lattice"):
        fit_pointnet(jax.random.key(0), x[:, :-1], np.arange(20) % 2)
    with pytest.raises(ValueError, match="both classes"):
        fit_pointnet(jax.random.key(0), x, np.zeros(20, int))


def _augmented(pts, shape, aug):
    keys = jax.random.split(jax.random.key(1), len(pts))
    out, sh = jax.vmap(augment, in_axes=(0, 0, 0, None))(keys, pts, shape, aug)
    return np.asarray(out), np.asarray(sh)


def test_augmentation_keeps_normals_unit_and_dropped_samples_zero():
    x, _ = _segments(4, 3)
    n = SIDE * SIDE
    pts = jnp.asarray(x[:, :n * LATTICE_CHANNELS].reshape(4, n, LATTICE_CHANNELS))
    shape = jnp.asarray(x[:, n * LATTICE_CHANNELS:])
    before = np.asarray(pts)[..., 7] > 0
    out, _ = _augmented(pts, shape, Augment(dropout=0.5))
    inside = out[..., 7] > 0
    assert (inside <= before).all() and inside.sum() < before.sum()
    np.testing.assert_allclose(np.linalg.norm(out[..., 3:6], axis=-1)[inside], 1.0, atol=1e-5)
    assert (out[~inside] == 0).all()

    # Rotations keep the offsets' lengths; the size change scales them and the shape
    # numbers' spreads alike, so their ratio stays.
    def ratio(p, s):
        return np.linalg.norm(p[..., :3], axis=-1).sum(-1) / (p[..., 7].sum(-1) * s[:, 1])

    out, sh = _augmented(pts, shape, Augment(dropout=0.0, noise=0.0))
    assert not np.allclose(sh[:, 1], np.asarray(shape)[:, 1])
    np.testing.assert_allclose(ratio(out, sh), ratio(np.asarray(pts), np.asarray(shape)),
                               rtol=1e-4)
    same, same_shape = _augmented(pts, shape, OFF)
    np.testing.assert_allclose(same, np.asarray(pts), atol=1e-6)
    np.testing.assert_allclose(same_shape, np.asarray(shape), atol=1e-6)
