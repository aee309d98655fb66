"""Box overlaps and the gated greedy association."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.evaluate.tracking import box_iou_np
from broccoli_jax.track import box_iou, greedy_assign


def pixel_iou(a, b):
    """IoU of the pixel sets of two inclusive integer boxes (brute force)."""
    def cells(x):
        return {(r, c) for r in range(int(x[0]), int(x[2]) + 1)
                for c in range(int(x[1]), int(x[3]) + 1)}
    sa, sb = cells(a), cells(b)
    return len(sa & sb) / max(len(sa | sb), 1)


boxes = st.tuples(st.integers(0, 30), st.integers(0, 30), st.integers(0, 12),
                  st.integers(0, 12)).map(lambda t: [t[0], t[1], t[0] + t[2], t[1] + t[3]])


@settings(max_examples=80, deadline=None)
@given(boxes, boxes)
def test_box_iou_is_the_pixel_set_iou(a, b):
    ref = pixel_iou(a, b)
    assert abs(float(box_iou(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))) - ref) < 1e-6
    assert abs(float(box_iou_np([a], [b])[0, 0]) - ref) < 1e-12


def greedy_reference(cost, allowed):
    cost = np.where(allowed, cost, np.inf)
    out = np.full(cost.shape[0], -1)
    while np.isfinite(cost).any():
        i, j = np.unravel_index(np.argmin(cost), cost.shape)
        out[i] = j
        cost[i, :] = np.inf
        cost[:, j] = np.inf
    return out


@pytest.mark.slow
@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 6), st.integers(1, 7))
def test_greedy_assign_matches_a_loop(seed, t, k):
    rng = np.random.default_rng(seed)
    cost = rng.random((t, k)).astype(np.float32)
    allowed = rng.random((t, k)) < 0.6
    # Padded to one 6 x 7 shape (one compilation); padding is never allowed.
    pc, pa = np.ones((6, 7), np.float32), np.zeros((6, 7), bool)
    pc[:t, :k], pa[:t, :k] = cost, allowed
    ours = np.asarray(greedy_assign(jnp.asarray(pc), jnp.asarray(pa)))[:t]
    np.testing.assert_array_equal(ours, greedy_reference(cost.copy(), allowed))
    taken = ours[ours >= 0]
    assert len(set(taken.tolist())) == len(taken)  # each detection at most once
    assert all(allowed[i, j] for i, j in enumerate(ours) if j >= 0)  # the gate holds
