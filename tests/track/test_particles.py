"""Particle primitives: systematic resampling and the motion model (eqs. 5.6-5.9)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.track import effective_sample_size, propagate, systematic_resample
from broccoli_jax.track.particles import normalise


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([1, 2, 7, 64]))  # few shapes: few compiles
def test_systematic_counts_are_floor_or_ceil_of_expected(seed, p):
    """Systematic resampling draws particle i either floor(P w_i) or ceil(P w_i) times
    (its defining property), never a zero-weight particle, in sorted order."""
    rng = np.random.default_rng(seed)
    w = rng.random(p) * (rng.random(p) < 0.7)
    if w.sum() == 0:
        w[0] = 1.0
    idx = np.asarray(systematic_resample(jax.random.key(seed), jnp.asarray(w, jnp.float32)))
    assert idx.shape == (p,) and (np.diff(idx) >= 0).all()
    counts = np.bincount(idx, minlength=p)
    expected = p * w / w.sum()
    assert (counts >= np.floor(expected - 1e-4)).all() and (counts <= np.ceil(expected + 1e-4)).all()
    assert not counts[w == 0].any()


def test_normalise_and_ess():
    w = jnp.asarray([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 2.0, 0.0]])
    n = np.asarray(normalise(w))
    np.testing.assert_allclose(n[0], 0.25)  # all zero -> uniform
    np.testing.assert_allclose(n[1], [0.25, 0.25, 0.5, 0.0])
    np.testing.assert_allclose(np.asarray(effective_sample_size(w)), [4.0, 1 / 0.375], rtol=1e-6)


def test_motion_model_moves_by_velocity_with_the_configured_noise():
    p = 20000
    parts = jnp.tile(jnp.asarray([[100.0, 50.0, 160.0, 110.0, 7.0, -2.0]]), (p, 1))
    out = np.asarray(propagate(jax.random.key(0), parts, position_noise=3.0,
                               velocity_noise=1.0, min_box=8.0))
    # v' = v + xi; each corner moves by v' + eps: mean shift v, std sqrt(1 + 9).
    np.testing.assert_allclose(out[:, 4:].mean(0), [7.0, -2.0], atol=0.05)
    np.testing.assert_allclose(out[:, 4:].std(0), 1.0, rtol=0.03)
    shift = out[:, :4] - np.asarray(parts[:, :4])
    np.testing.assert_allclose(shift.mean(0), [7.0, -2.0, 7.0, -2.0], atol=0.1)
    np.testing.assert_allclose(shift.std(0), np.sqrt(10.0), rtol=0.03)
    # Both corners of a box share the velocity noise: their shifts correlate by 1/10.
    assert abs(np.corrcoef(shift[:, 0], shift[:, 2])[0, 1] - 0.1) < 0.03
    tiny = jnp.asarray([[10.0, 10.0, 11.0, 11.0, 0.0, 0.0]])
    t = np.asarray(propagate(jax.random.key(1), tiny, position_noise=0.0, velocity_noise=0.0,
                             min_box=8.0))[0]
    assert t[2] - t[0] >= 8.0 and t[3] - t[1] >= 8.0
