"""Quadratic XYZ filter (eq. 3.1)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.geometry import quadratic_filter, sphere_filter


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_general_quadric_against_numpy(seed):
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0, 1, (7, 9, 3)).astype(np.float32)
    xyz[rng.random((7, 9)) < 0.2] = np.nan
    a = rng.normal(size=(3, 3)).astype(np.float32)
    v = rng.normal(size=3).astype(np.float32)
    c = float(rng.normal())
    q = np.einsum("hwi,ij,hwj->hw", xyz.astype(np.float64), a, xyz) + 2 * xyz @ v + c
    out = np.asarray(quadratic_filter(xyz, a, v, c))
    keep = q < -1e-4
    reject = ~(q < 1e-4)  # NaN or clearly outside
    np.testing.assert_array_equal(out[keep], xyz[keep])
    assert np.isnan(out[reject]).all()
    assert out.shape == xyz.shape


def test_thesis_sphere():
    xyz = np.array([[[0.0, 0.0, 0.5], [0.0, 0.6, 0.6], [np.nan, np.nan, np.nan]]], np.float32)
    out = np.asarray(sphere_filter(xyz, 0.8))
    np.testing.assert_array_equal(out[0, 0], xyz[0, 0])
    assert np.isnan(out[0, 1:]).all()  # |p| = 0.85 > 0.8, and NaN stays NaN


def test_compiles_once_and_vmaps():
    import chex
    import jax

    rng = np.random.default_rng(0)
    batch = rng.normal(0, 1, (3, 12, 16, 3)).astype(np.float32)
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(x):
        return sphere_filter(x, 1.2)

    one = [np.asarray(run(x)) for x in batch]
    both = np.asarray(jax.vmap(run)(batch))
    for a, b in zip(one, both, strict=True):
        np.testing.assert_array_equal(a, b)
