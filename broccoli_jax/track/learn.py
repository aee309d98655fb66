"""Fitting the tracker's continuous parameters by gradient descent (past the thesis,
which set them by hand).

The filter is differentiable in its motion noise and likelihood power: the motion
noise enters the particles by reparameterisation (box + sigma * epsilon), the power
enters the weights, and resampling passes gradients by the stop-gradient estimator
(``particles.resampled_weights``; Scibior & Wood 2021), which leaves the forward pass
unchanged. Reading a box's window rounds it to pixels, so the likelihood passes no
gradient to the particles' positions.

The loss scores the filter's prediction (before each frame's detections) against the
ground-truth head boxes: 1 - IoU with the best-overlapping head, 1 where none
overlaps by ``min_iou``, averaged over the tracks alive before the frame.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from broccoli_jax.track.association import box_iou
from broccoli_jax.track.config import TrackerConfig
from broccoli_jax.track.state import Measurements, Observation, TrackerParams
from broccoli_jax.track.tracker import run_sequence, tracker_init

__all__ = ["truth_table", "prediction_loss", "sequence_loss", "FitResult", "fit_tracker"]


def truth_table(truths, *, capacity: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The counted ground-truth head boxes of each frame, padded to ``capacity``.

    Args:
      truths: F per-frame truths with ``boxes`` f32[N, 4] (row0, col0, row1, col1, px)
        and ``counted`` bool[N] (``evaluate.tracking.FrameTruth``).
      capacity: G, box slots per frame.
    Returns:
      (truth_box f32[F, G, 4], truth_valid bool[F, G]) for ``prediction_loss``.
    Raises:
      ValueError: a frame counts more than ``capacity`` heads (none is dropped silently).
    """
    boxes = np.zeros((len(truths), capacity, 4), np.float32)
    valid = np.zeros((len(truths), capacity), bool)
    for f, t in enumerate(truths):
        keep = np.flatnonzero(np.asarray(t.counted))
        if len(keep) > capacity:
            raise ValueError(f"frame {f} counts {len(keep)} heads, more than the truth "
                             f"table's capacity {capacity}")
        boxes[f, :len(keep)], valid[f, :len(keep)] = np.asarray(t.boxes)[keep], True
    return jnp.asarray(boxes), jnp.asarray(valid)


def prediction_loss(predicted, predicted_valid, truth_box, truth_valid, *, min_iou: float = 0.1):
    """Mean over predicted tracks of 1 - IoU(prediction, its best-overlapping head).

    Args:
      predicted: f32[F, T, 4] and predicted_valid bool[F, T] (``TrackFrame.predicted``).
      truth_box: f32[F, G, 4] ground-truth head boxes; truth_valid: bool[F, G].
      min_iou: a prediction overlapping no head by this much scores 1 (a lost track).
    Returns:
      f32[] in [0, 1].
    """
    iou = box_iou(predicted[:, :, None], truth_box[:, None])  # [F, T, G], smooth in corners
    iou = jnp.where(truth_valid[:, None], iou, 0.0)
    best = jnp.argmax(jax.lax.stop_gradient(iou), -1)
    matched = jnp.take_along_axis(iou, best[..., None], -1)[..., 0]
    hit = jax.lax.stop_gradient(matched) >= min_iou
    per_track = jnp.where(hit, 1.0 - matched, 1.0)
    n = predicted_valid.sum()
    return jnp.sum(jnp.where(predicted_valid, per_track, 0.0)) / jnp.maximum(n, 1)


@functools.partial(jax.jit, static_argnames=("remat",))
def sequence_loss(key, params: TrackerParams, obs: Observation, meas: Measurements, truth_box,
                  truth_valid, *, config: TrackerConfig, min_iou: float = 0.1,
                  remat: bool = True):
    """``prediction_loss`` of ``run_sequence`` over one stacked sequence (F frames);
    differentiate with respect to ``params`` with ``jax.grad(sequence_loss, argnums=1)``."""
    _, frames = run_sequence(key, tracker_init(config), obs, meas, config=config,
                             params=params, remat=remat)
    return prediction_loss(frames.predicted, frames.predicted_valid, truth_box, truth_valid,
                           min_iou=min_iou)


_NAMES = ("position_noise", "velocity_noise", "likelihood_power")


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What ``fit_tracker`` learned: the parameters, and per step the mean training
    loss and the parameters before that step's update (``history``)."""

    params: TrackerParams
    losses: np.ndarray
    history: dict

    def config(self, base: TrackerConfig) -> TrackerConfig:
        """``base`` with the fitted values."""
        return base.replace(**self.params.to_dict())


def fit_tracker(key, sequences, *, config: TrackerConfig, steps: int = 30,
                learning_rate: float = 0.1, init: TrackerParams | None = None,
                min_iou: float = 0.1, progress: bool = False) -> FitResult:
    """Adam on the logarithms of the parameters (they stay positive), the gradient of
    the mean ``sequence_loss`` over the training sequences, fresh noise every step.

    Args:
      key: PRNG key.
      sequences: list of (Observation, Measurements, truth_box f32[F, G, 4],
        truth_valid bool[F, G]) of equal shapes.
      config: the static part (capacity, particles, ...) and, without ``init``, the
        starting values.
    """
    if not sequences:
        raise ValueError("fit_tracker needs at least one training sequence")
    params = TrackerParams.from_config(config) if init is None else init
    theta = jax.tree.map(jnp.log, params)
    opt = optax.adam(learning_rate)
    state = opt.init(theta)

    def loss_of(th, k, seq):
        return sequence_loss(k, jax.tree.map(jnp.exp, th), *seq, config=config, min_iou=min_iou)

    grad_fn = jax.jit(jax.value_and_grad(loss_of))
    losses, history = [], {k: [] for k in _NAMES}
    it = range(steps)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc="fit tracker", unit="step")
    for step in it:
        cur = jax.tree.map(jnp.exp, theta)
        for k in _NAMES:
            history[k].append(float(getattr(cur, k)))
        total, grads = 0.0, jax.tree.map(jnp.zeros_like, theta)
        for i, seq in enumerate(sequences):
            val, g = grad_fn(theta, jax.random.fold_in(jax.random.fold_in(key, step), i), seq)
            total += float(val)
            grads = jax.tree.map(jnp.add, grads, g)
        grads = jax.tree.map(lambda g: g / len(sequences), grads)
        if not all(bool(jnp.isfinite(g)) for g in jax.tree.leaves(grads)):
            raise FloatingPointError(f"fit_tracker: non-finite gradient at step {step}")
        losses.append(total / len(sequences))
        updates, state = opt.update(grads, state)
        theta = optax.apply_updates(theta, updates)
    return FitResult(params=jax.tree.map(jnp.exp, theta), losses=np.asarray(losses),
                     history={k: np.asarray(v) for k, v in history.items()})
