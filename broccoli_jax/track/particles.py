"""Particle-filter primitives, vectorised over tracks: the motion model (thesis eqs.
5.6-5.9) and systematic (SIR) resampling. Each works on one track's particles and is
``vmap``-ed over the table by the tracker."""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["propagate", "systematic_resample", "resampled_weights", "normalise",
           "effective_sample_size"]


def propagate(key, particles, *, position_noise: float, velocity_noise: float,
              min_box: float):
    """One motion step of every particle (eqs. 5.6-5.9, Delta = 1 row or column).

    v_i = v_{i-1} + xi, xi ~ N(0, velocity_noise^2) per particle and axis; each box
    corner then moves by v_i plus its own epsilon ~ N(0, position_noise^2).

    Args:
      key: PRNG key.
      particles: f32[..., P, 6] box (row0, col0, row1, col1) and velocity, px.

    Returns:
      f32[..., P, 6]; boxes keep sides of at least ``min_box`` px.
    """
    kv, kp = jax.random.split(key)
    box, vel = particles[..., :4], particles[..., 4:]
    vel = vel + velocity_noise * jax.random.normal(kv, vel.shape, vel.dtype)
    box = box + jnp.concatenate([vel, vel], -1) + position_noise * jax.random.normal(
        kp, box.shape, box.dtype)
    r1 = jnp.maximum(box[..., 2], box[..., 0] + min_box)
    c1 = jnp.maximum(box[..., 3], box[..., 1] + min_box)
    box = jnp.stack([box[..., 0], box[..., 1], r1, c1], -1)
    return jnp.concatenate([box, vel], -1)


def normalise(weights):
    """f32[..., P] -> weights summing to 1 along the last axis; uniform where all are 0."""
    total = weights.sum(-1, keepdims=True)
    uniform = jnp.full_like(weights, 1.0 / weights.shape[-1])
    return jnp.where(total > 0, weights / jnp.where(total > 0, total, 1.0), uniform)


def effective_sample_size(weights):
    """1 / sum w^2 of normalised weights f32[..., P] -> f32[...]."""
    w = normalise(weights)
    return 1.0 / jnp.sum(w * w, -1)


def systematic_resample(key, weights):
    """Systematic resampling (Doucet & Johansen 2009): indices i32[P] drawn with
    probabilities ``weights`` f32[P] (normalised here), one uniform offset for all."""
    p = weights.shape[-1]
    cdf = jnp.cumsum(normalise(weights))
    u = (jax.random.uniform(key, ()) + jnp.arange(p, dtype=cdf.dtype)) / p
    return jnp.clip(jnp.searchsorted(cdf, u, side="right"), 0, p - 1).astype(jnp.int32)


def resampled_weights(weights, index):
    """The weights after resampling: f32[..., P], 1/P each, but carrying the gradient of
    the resampled particles' weights (stop-gradient resampling, Scibior & Wood 2021):
    ``w[a] / stop_gradient(w[a]) / P`` for the drawn indices a.

    The forward pass is the ordinary filter's, so parameters fitted through it mean
    the same in the plain filter; the gradient is the score-function (REINFORCE)
    estimate of how the parameters change which particles survive, which the index
    draw itself cannot pass.

    Args:
      weights: f32[..., P] normalised weights before resampling.
      index: i32[..., P] the drawn particles (``systematic_resample``).
    """
    w = jnp.take_along_axis(weights, index, -1)
    sg = jax.lax.stop_gradient(w)
    return jnp.where(sg > 0, w / jnp.where(sg > 0, sg, 1.0), 1.0) / weights.shape[-1]
