"""The soft-binned VFH: its limit is the hard histogram, and its gradient with respect
to the points and normals is that of central finite differences."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.describe.vfh import soft_bins, vfh, vfh_points


def _sets(seed, n=60):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(3, n, 3)) * 0.03 + np.array([0.05, -0.02, 0.8])
    nr = rng.normal(size=(3, n, 3)) + np.array([0.0, 0.0, -3.0])
    nr /= np.linalg.norm(nr, axis=-1, keepdims=True)
    mask = rng.uniform(size=(3, n)) < 0.8
    return p.astype(np.float32), nr.astype(np.float32), mask


def test_soft_bins_rows_sum_to_one_and_harden():
    x = jnp.linspace(-0.2, 1.2, 301)
    w = soft_bins(x, 45, 0.3)
    assert np.allclose(np.asarray(w).sum(-1), 1.0, atol=1e-5)
    hard = np.clip(np.floor(np.asarray(x) * 45), 0, 44).astype(int)
    # away from bin edges a cold kernel is the one-hot of the hard bin
    centre = np.abs(np.asarray(x) * 45 - np.round(np.asarray(x) * 45)) > 0.05
    cold = np.asarray(soft_bins(x, 45, 0.01)).argmax(-1)
    assert (cold[centre] == hard[centre]).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_soft_vfh_tends_to_the_hard_one(seed):
    p, nr, mask = _sets(seed)
    hard = np.asarray(vfh_points(p, nr, mask))
    errs = [np.abs(np.asarray(vfh_points(p, nr, mask, temperature=t)) - hard).sum()
            for t in (0.3, 0.1, 0.001)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 1e-3 * hard.sum()


def test_soft_vfh_of_segments_matches_soft_vfh_of_point_sets():
    p, nr, mask = _sets(3)
    h, w = 6, 30   # the three sets laid out as rows of one organised grid
    xyz = np.full((h, w, 3), np.nan, np.float32)
    nrm = np.full((h, w, 3), np.nan, np.float32)
    label = np.zeros((h, w), np.int32)
    for k in range(3):
        xyz[2 * k:2 * k + 2] = p[k].reshape(2, 30, 3)
        nrm[2 * k:2 * k + 2] = nr[k].reshape(2, 30, 3)
        label[2 * k:2 * k + 2] = np.where(mask[k].reshape(2, 30), k + 1, 0)
    a = vfh(xyz, nrm, label, capacity=3, temperature=0.4)
    b = vfh_points(p, nr, mask, temperature=0.4)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=2e-3)


@pytest.mark.parametrize("seed", [0, 1])
def test_soft_vfh_jvp_matches_finite_differences(seed):
    p, nr, mask = _sets(seed)
    rng = np.random.default_rng(100 + seed)
    dp, dn = (rng.normal(size=p.shape).astype(np.float32) for _ in range(2))

    def f(q, m):
        return vfh_points(q, m, mask, temperature=0.5)

    _, tan = jax.jvp(f, (jnp.asarray(p), jnp.asarray(nr)), (jnp.asarray(dp), jnp.asarray(dn)))
    eps = 1e-5  # the features turn fast on 3 cm sets: larger steps leave the linear range
    fd = (np.asarray(f(p + eps * dp, nr + eps * dn), np.float64)
          - np.asarray(f(p - eps * dp, nr - eps * dn), np.float64)) / (2 * eps)
    assert np.linalg.norm(np.asarray(tan) - fd) < 0.02 * np.linalg.norm(fd)


def test_soft_vfh_gradient_is_finite_with_masked_and_missing_points():
    p, nr, mask = _sets(4)
    p[0, :5] = np.nan
    g = jax.grad(lambda q: jnp.sum(vfh_points(q, nr, mask, temperature=0.5) ** 2))(
        jnp.asarray(p))
    g = np.asarray(g)
    ok = mask & np.isfinite(p).all(-1)
    assert np.isfinite(g[ok]).all() and np.abs(g[ok]).max() > 0
    assert np.all(g[~mask & np.isfinite(p).all(-1)] == 0)  # points not in a set add nothing
