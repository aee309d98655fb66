"""The differentiable filter: stop-gradient resampling, jax.grad of a whole
run_sequence, and the fit of its parameters."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.evaluate.tracking import frame_truth
from broccoli_jax.track import TrackerConfig, run_sequence, tracker_init
from broccoli_jax.track.association import box_iou
from broccoli_jax.track.learn import fit_tracker, prediction_loss, sequence_loss, truth_table
from broccoli_jax.track.particles import resampled_weights, systematic_resample
from broccoli_jax.track.state import TrackerParams
from tests.track.conftest import domes_sequence

CONFIG = TrackerConfig(capacity=4, particles=16, velocity=(8.0, 0.0), samples=8,
                       min_window_points=10)


def _truth(labels, g=4):
    return truth_table([frame_truth(lab, min_gt_points=20) for lab in labels], capacity=g)


@pytest.fixture(scope="module")
def twenty_frames():
    obs, meas, labels, _ = domes_sequence(20)
    return obs, meas, *_truth(labels)


@pytest.mark.slow
def test_resampled_weights_are_uniform_but_carry_the_score():
    """Forward: 1/P. Gradient: the score-function estimate, unbiased for d/dtheta of
    E[f(x_a)] with a ~ w(theta); checked against the exact derivative of the mean."""
    x = jnp.linspace(-1.0, 1.0, 8)

    def weights(theta):
        return jax.nn.softmax(theta * x)

    def estimate(theta, key):
        w = weights(theta)
        idx = systematic_resample(key, jax.lax.stop_gradient(w))
        wr = resampled_weights(w, idx)
        return jnp.sum(wr * x[idx] ** 2)   # the resampled particles' weighted mean of f

    theta = 0.7
    idx = systematic_resample(jax.random.key(0), weights(theta))
    np.testing.assert_allclose(np.asarray(resampled_weights(weights(theta), idx)), 1 / 8)
    keys = jax.random.split(jax.random.key(1), 4000)
    g = jax.vmap(jax.grad(estimate), in_axes=(None, 0))(theta, keys)
    exact = jax.grad(lambda th: jnp.sum(weights(th) * x ** 2))(theta)
    assert abs(float(g.mean()) - float(exact)) < 0.05 * abs(float(exact)) + 3 * float(
        g.std()) / np.sqrt(len(keys))
    # and without the carried weights there is no gradient at all
    plain = jax.grad(lambda th, k: jnp.mean(x[systematic_resample(k, weights(th))] ** 2))(
        theta, keys[0])
    assert float(plain) == 0.0


@pytest.mark.slow
def test_forward_pass_is_unchanged_by_params(twenty_frames):
    obs, meas, *_ = twenty_frames
    a = run_sequence(jax.random.key(3), tracker_init(CONFIG), obs, meas, config=CONFIG)[1]
    b = run_sequence(jax.random.key(3), tracker_init(CONFIG), obs, meas, config=CONFIG,
                     params=TrackerParams.from_config(CONFIG), remat=True)[1]
    np.testing.assert_array_equal(np.asarray(a.box), np.asarray(b.box))
    np.testing.assert_array_equal(np.asarray(a.id), np.asarray(b.id))


@pytest.mark.slow
def test_grad_of_a_whole_20_frame_sequence(twenty_frames):
    obs, meas, tb, tv = twenty_frames
    params = TrackerParams.from_config(CONFIG)
    loss, g = jax.value_and_grad(sequence_loss, argnums=1)(jax.random.key(0), params, obs, meas,
                                                           tb, tv, config=CONFIG)
    assert 0.0 < float(loss) < 1.0
    leaves = {k: float(getattr(g, k)) for k in ("position_noise", "velocity_noise",
                                                  "likelihood_power")}
    assert all(np.isfinite(v) for v in leaves.values()), leaves
    assert leaves["position_noise"] != 0.0 and leaves["likelihood_power"] != 0.0, leaves


def test_box_iou_gradient_and_prediction_loss():
    a = jnp.array([[0.0, 0.0, 9.0, 9.0]])
    b = jnp.array([[0.0, 5.0, 9.0, 14.0]])
    assert float(box_iou(a, b)[0]) == pytest.approx(50 / 150)
    g = jax.grad(lambda x: box_iou(x, b).sum())(a)
    assert float(g[0, 3]) > 0   # widening toward b raises the IoU
    pred = jnp.stack([a, a + 100])[:, :1]           # [F=2, T=1, 4]
    truth = jnp.stack([b, b])                      # [F=2, G=1, 4]
    loss = prediction_loss(pred, jnp.ones((2, 1), bool), truth, jnp.ones((2, 1), bool))
    assert float(loss) == pytest.approx(((1 - 1 / 3) + 1.0) / 2)   # the lost one scores 1


@pytest.mark.slow
def test_fit_lowers_the_training_loss(twenty_frames):
    obs, meas, tb, tv = twenty_frames
    start = CONFIG.replace(position_noise=8.0, likelihood_power=1.0)
    res = fit_tracker(jax.random.key(0), [(obs, meas, tb, tv)], config=start, steps=6,
                      learning_rate=0.2)
    assert res.losses.shape == (6,) and np.isfinite(res.losses).all()
    assert res.history["position_noise"][0] == pytest.approx(8.0)
    assert res.history["position_noise"][-1] != pytest.approx(8.0)
    assert res.losses[-1] < res.losses[0]
    assert res.config(start).position_noise == pytest.approx(float(res.params.position_noise))


def test_truth_table_pads_counted_heads_and_refuses_overflow():
    from types import SimpleNamespace

    t = SimpleNamespace(boxes=np.arange(12, dtype=np.float32).reshape(3, 4),
                        counted=np.array([True, False, True]))
    box, valid = truth_table([t, SimpleNamespace(boxes=np.zeros((0, 4)), counted=np.zeros(0, bool))],
                             capacity=3)
    np.testing.assert_array_equal(valid, [[True, True, False], [False] * 3])
    np.testing.assert_array_equal(box[0, :2], t.boxes[[0, 2]])
    with pytest.raises(ValueError, match="counts 2 heads"):
        truth_table([t], capacity=1)
