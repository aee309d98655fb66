"""Gradients of the normals and curvature with respect to the points, against central
finite differences of an independent float64 implementation (numpy windows + eigh)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.geometry.surface import _direct_covariance, _window_covariance, normals

SMOOTH = 6  # window width on a smooth surface (no depth changes): k = smoothing_size


def _surface(h=22, w=24, seed=0):
    """A curved sheet with 6 mm between pixels: the windows span about 3 cm and bend
    by a few mm, so the 0.12 mm fixed point of the forward sums is a small error."""
    r, c = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y = (c - w / 2) * 0.006, (r - h / 2) * 0.006
    rng = np.random.default_rng(seed)
    a, b, e = rng.uniform(-6, 6, 3)
    z = 0.8 + 0.5 * a * x ** 2 + 0.5 * b * y ** 2 + 0.3 * e * x * y + 0.004 * np.sin(40 * x)
    return np.stack([x * z / 0.8, y * z / 0.8, z], -1)


def _reference(xyz):
    """float64 normals and curvature of the pixels at least SMOOTH from the border."""
    h, w, _ = xyz.shape
    nrm, curv = np.zeros((h, w, 3)), np.zeros((h, w))
    for r in range(SMOOTH, h - SMOOTH):
        for c in range(SMOOTH, w - SMOOTH):
            p = xyz[r - SMOOTH // 2:r - SMOOTH // 2 + SMOOTH,
                    c - SMOOTH // 2:c - SMOOTH // 2 + SMOOTH].reshape(-1, 3)
            d = p - p.mean(0)
            lam, vec = np.linalg.eigh(d.T @ d)
            n = vec[:, 0] * (-1.0 if xyz[r, c] @ vec[:, 0] > 0 else 1.0)
            nrm[r, c], curv[r, c] = n, lam[0] / lam.sum()
    return nrm, curv


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_normals_and_curvature_jvp_match_finite_differences(seed):
    xyz = _surface(seed=seed)
    d = np.random.default_rng(10 + seed).normal(size=xyz.shape) * 1e-3
    surf = normals(jnp.asarray(xyz, jnp.float32), smoothing_size=float(SMOOTH))
    ok = np.isfinite(np.asarray(surf.normals)).all(-1)
    assert ok.sum() == (xyz.shape[0] - 2 * SMOOTH) * (xyz.shape[1] - 2 * SMOOTH)

    def f(p):
        s = normals(p, smoothing_size=float(SMOOTH))
        return (jnp.where(ok[..., None], s.normals, 0.0), jnp.where(ok, s.curvature, 0.0))

    _, (tn, tc) = jax.jvp(f, (jnp.asarray(xyz, jnp.float32),), (jnp.asarray(d, jnp.float32),))
    eps = 1e-6
    (n1, c1), (n0, c0) = _reference(xyz + eps * d), _reference(xyz - eps * d)
    fn, fc = (n1 - n0) / (2 * eps), (c1 - c0) / (2 * eps)
    assert np.linalg.norm(np.asarray(tn) - fn) < 0.03 * np.linalg.norm(fn)
    assert np.linalg.norm(np.asarray(tc) - fc) < 0.05 * np.linalg.norm(fc)


@pytest.mark.slow
def test_gradient_is_finite_with_missing_points_and_depth_changes():
    xyz = _surface().astype(np.float32)
    xyz[3:6, 4:9] = np.nan                 # no return
    xyz[12:, 15:, 2] += 0.2               # a depth step
    finite = np.isfinite(xyz).all(-1)

    def loss(p):
        s = normals(p, smoothing_size=float(SMOOTH))
        return jnp.nansum(s.normals[..., 2]) + jnp.nansum(s.curvature)

    g = np.asarray(jax.grad(loss)(jnp.asarray(xyz)))
    assert np.isfinite(g[finite]).all()
    assert np.abs(g[finite]).max() > 0   # the gradient does flow


@pytest.mark.slow
def test_direct_covariance_is_the_integer_one():
    """The derivative's function computes the same covariance as the exact sums."""
    xyz = jnp.asarray(_surface(), jnp.float32)
    h, w, _ = xyz.shape
    rows, cols = jnp.arange(h)[:, None], jnp.arange(w)[None, :]
    k = jnp.full((h, w), SMOOTH)
    y0, x0 = jnp.clip(rows - k // 2, 0, h), jnp.clip(cols - k // 2, 0, w)
    y1, x1 = jnp.clip(y0 + k, 0, h), jnp.clip(x0 + k, 0, w)
    finite = jnp.isfinite(xyz).all(-1)
    exact = jnp.stack(_window_covariance(xyz, finite, y0, x0, y1, x1)[0], -1)  # six planes
    direct = _direct_covariance(xyz, finite, y0, x0, y1, x1, max_width=SMOOTH)
    scale = np.abs(np.asarray(exact)).max()
    # They differ by the rounding of the points to QUANTUM (0.12 mm) alone: ~0.1% of
    # the largest entry typically, under 1% at worst over the grid.
    assert np.abs(np.asarray(direct) - np.asarray(exact)).max() < 1e-2 * scale
