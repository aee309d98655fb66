"""The detect-and-track filter of thesis Algorithm 5.1 as one compiled step over every
track and particle at once, and a ``lax.scan`` of it over a sequence."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from broccoli_jax.describe.vfh import chi_square
from broccoli_jax.detect.pipeline import FEATURES
from broccoli_jax.track.association import box_centre, box_iou, greedy_assign
from broccoli_jax.track.config import TrackerConfig
from broccoli_jax.track.likelihood import particle_weights, window_centroid, window_features
from broccoli_jax.track.particles import normalise, propagate, resampled_weights, systematic_resample
from broccoli_jax.track.state import (
    STATE,
    LostTracks,
    Measurements,
    Observation,
    TrackerParams,
    TrackFrame,
    Tracks,
)

__all__ = ["tracker_init", "tracker_step", "run_sequence", "data_region"]


def tracker_init(config: TrackerConfig = TrackerConfig()) -> Tracks:
    """An empty track table of ``config.capacity`` slots."""
    t, p = config.capacity, config.particles
    return Tracks(
        particles=jnp.zeros((t, p, STATE), jnp.float32),
        weights=jnp.full((t, p), 1.0 / p, jnp.float32),
        estimate=jnp.zeros((t, 4), jnp.float32),
        reference=jnp.zeros((t, FEATURES), jnp.float32),
        misses=jnp.zeros(t, jnp.int32), hits=jnp.zeros(t, jnp.int32),
        score=jnp.zeros(t, jnp.float32), age=jnp.zeros(t, jnp.int32),
        id=jnp.full(t, -1, jnp.int32),
        alive=jnp.zeros(t, bool), next_id=jnp.asarray(0, jnp.int32),
        field_velocity=jnp.asarray(config.velocity, jnp.float32), lost=_no_lost(config),
        depth=jnp.full(t, jnp.nan, jnp.float32), depth_rate=jnp.zeros(t, jnp.float32))


def _no_lost(config: TrackerConfig) -> LostTracks:
    n = config.capacity if config.reid_frames > 0 else 1  # a stub slot when it is off
    return LostTracks(box=jnp.zeros((n, 4), jnp.float32), reference=jnp.zeros((n, FEATURES), jnp.float32),
                      id=jnp.full(n, -1, jnp.int32), hits=jnp.zeros(n, jnp.int32),
                      score=jnp.zeros(n, jnp.float32), age=jnp.zeros(n, jnp.int32),
                      valid=jnp.zeros(n, bool))


def _slots(want, free):
    """Scatter plan: the i-th True of ``want`` [N] goes to the i-th True slot of
    ``free`` [S] while there are some. Returns (src i32[S], -1 where none; placed bool[N])."""
    n, size = want.shape[0], free.shape[0]
    order = jnp.argsort(~free, stable=True)  # free slots first, in slot order
    rank = jnp.cumsum(want) - 1
    fits = want & (rank < free.sum())
    slot = jnp.where(fits, order[jnp.clip(rank, 0, size - 1)], size)
    src = jnp.full(size + 1, -1, jnp.int32).at[slot].set(jnp.arange(n, dtype=jnp.int32))[:size]
    return src, fits


def data_region(xyz):
    """f32[4] (row0, col0, row1, col1): the bounding box of the pixels with a return
    (the whole frame if there are none)."""
    ok = jnp.isfinite(xyz).all(-1)
    h, w = ok.shape

    def span(any_, n):
        idx = jnp.arange(n)
        lo = jnp.min(jnp.where(any_, idx, n))
        hi = jnp.max(jnp.where(any_, idx, -1))
        return jnp.where(any_.any(), lo, 0), jnp.where(any_.any(), hi, n - 1)

    r0, r1 = span(ok.any(1), h)
    c0, c1 = span(ok.any(0), w)
    return jnp.stack([r0, c0, r1, c1]).astype(jnp.float32)


def _clip(box, region):
    return jnp.clip(box, jnp.tile(region[:2], 2), jnp.tile(region[2:], 2))


def _area(box):
    return jnp.clip(box[..., 2] - box[..., 0] + 1, 0) * jnp.clip(box[..., 3] - box[..., 1] + 1, 0)


def _perspective(parts, tracks: Tracks, shape):
    """The 3D motion model's depth step: boxes scaled about the image centre, and
    velocities scaled, by depth / predicted depth (a pinhole image scales as 1 / z)."""
    z = tracks.depth
    zp = z + tracks.depth_rate
    ok = jnp.isfinite(z) & jnp.isfinite(zp) & (zp > 0.05)
    ratio = jnp.where(ok, z / jnp.where(ok, zp, 1.0), 1.0)[:, None, None]
    centre = (jnp.asarray(shape, jnp.float32) - 1.0) / 2.0
    c4 = jnp.tile(centre, 2)
    return jnp.concatenate([(parts[..., :4] - c4) * ratio + c4, parts[..., 4:] * ratio], -1)


def _predict(key, tracks: Tracks, obs: Observation, config: TrackerConfig,
             params: TrackerParams | None = None):
    """Step 6a: motion model, observation model, estimate, SIR resampling.

    Returns (resampled particles, their weights, the estimate)."""
    if params is None:
        params = TrackerParams.from_config(config)
    k_move, k_res = jax.random.split(key)
    t, p = config.capacity, config.particles
    parts = tracks.particles
    if config.motion == "3d":
        parts = _perspective(parts, tracks, obs.xyz.shape[:2])
    parts = jax.vmap(functools.partial(
        propagate, position_noise=params.position_noise, velocity_noise=params.velocity_noise,
        min_box=config.min_box))(jax.random.split(k_move, t), parts)
    # Materialise the moved particles: fused into the windows' gathers, XLA recomputed
    # their random draws for every sample of every window (the step was ~1.5x slower on
    # CPU without this). The compiled CPU program holds no barrier, so it acts in a pass
    # before fusion; which one was not pinned down (``fastmath.computed_once`` is the
    # mechanism known to survive fusion).
    parts = jax.lax.optimization_barrier(parts)
    lik = particle_weights(obs.xyz, obs.normals, parts[..., :4], tracks.reference,
                           samples=config.samples, min_points=config.min_window_points,
                           power=params.likelihood_power, viewpoint=config.viewpoint,
                           window_batch=config.window_batch)
    # The carried weights are 1 / P in value: they only pass gradients on.
    w = jnp.where(tracks.alive[:, None], lik * (p * tracks.weights), 0.0)
    wn = normalise(w)
    best = jnp.argmax(w, -1)
    estimate = jnp.take_along_axis(parts[..., :4], best[:, None, None], 1)[:, 0]
    # With no valid window at all, the weighted mean (the motion model alone) stands.
    mean = jnp.sum(wn[..., None] * parts[..., :4], 1)
    if config.estimate == "mean":
        estimate = mean
    estimate = jnp.where((w.max(-1) > 0)[:, None], estimate, mean)
    idx = jax.vmap(systematic_resample)(jax.random.split(k_res, t), jax.lax.stop_gradient(wn))
    parts = jnp.take_along_axis(parts, idx[..., None], 1)
    return parts, resampled_weights(wn, idx), estimate


def _confirm(tracks: Tracks, obs: Observation, meas: Measurements, parts, estimate, config):
    """Step 6b-ii: each track confirmed by the detection nearest to its estimate
    (gated by ``config.gate``), its particles moved onto the detection's box.

    Returns a dict of the step's values (``tracker_step`` reads them)."""
    alive = tracks.alive
    det_ok = meas.valid & meas.detected
    det_score = (jnp.ones(meas.box.shape[0], jnp.float32) if meas.score is None
                 else jnp.where(det_ok, meas.score, 0.0))
    det_c = box_centre(meas.box)
    dist = jnp.linalg.norm(box_centre(estimate)[:, None] - det_c[None], axis=-1)
    scale = jnp.sqrt(jnp.clip(meas.box[:, 2] - meas.box[:, 0] + 1, 1)
                     * jnp.clip(meas.box[:, 3] - meas.box[:, 1] + 1, 1))
    allowed = alive[:, None] & det_ok[None] & (dist <= config.gate * scale[None])
    assign = greedy_assign(dist, allowed)
    assoc = assign >= 0
    j = jnp.maximum(assign, 0)
    det_box = meas.box[j]
    det_feat, _ = window_features(obs.xyz, obs.normals, meas.box, samples=config.samples,
                                  viewpoint=config.viewpoint)
    innovation = box_centre(det_box) - box_centre(estimate)
    moved = parts.at[..., :4].add((det_box - estimate)[:, None])
    moved = moved.at[..., 4:].add(config.velocity_gain * innovation[:, None])
    return dict(
        det_ok=det_ok, det_score=det_score, det_c=det_c, scale=scale, assign=assign,
        assoc=assoc, j=j, det_feat=det_feat,
        parts=jnp.where(assoc[:, None, None], moved, parts),
        estimate=jnp.where(assoc[:, None], det_box, estimate),
        reference=jnp.where(assoc[:, None], det_feat[j], tracks.reference),
        misses=jnp.where(assoc, 0, tracks.misses + (alive & meas.detected).astype(jnp.int32)),
        hits=tracks.hits + assoc.astype(jnp.int32),
        score=jnp.where(assoc, jnp.maximum(tracks.score, det_score[j]), tracks.score))


def _field_velocity(tracks: Tracks, parts, assoc, config):
    """The field's motion, learned from the tracks just confirmed, for new tracks."""
    vel = parts[..., 4:].mean(1)
    n_assoc = assoc.sum()
    mean_vel = jnp.sum(jnp.where(assoc[:, None], vel, 0.0), 0) / jnp.maximum(n_assoc, 1)
    return jnp.where(n_assoc > 0, tracks.field_velocity
                     + config.field_gain * (mean_vel - tracks.field_velocity),
                     tracks.field_velocity)


def _survivors(tracks: Tracks, estimate, assoc, misses, hits, region, config):
    """Step 6b-iv: (keep, inside): tracks lost for more than O_top detection frames,
    tentative tracks at their first miss, and tracks near or beyond the border of the
    frame's data are deleted. A track the detector did not confirm is deleted as soon
    as its box crosses that border: off the data, the window sees less of the head
    than the reference did and the weights would hold the particles back inside."""
    visible = _area(_clip(estimate, region)) / jnp.maximum(_area(estimate), 1.0)
    inside = (visible >= config.min_visible) & (assoc | (visible >= 1.0))
    keep = (tracks.alive & inside & (misses <= config.max_misses)
            & ~((hits < config.min_hits) & (misses > 0)))
    return keep, inside


def _births(meas: Measurements, estimate, keep, c: dict, config):
    """Step 6b-iii: (birth bool[K], src i32[T]): a new track for each detection no
    track took that overlaps no surviving track, and the slot it goes to."""
    taken = jnp.zeros(meas.box.shape[0] + 1, bool).at[jnp.where(c["assoc"], c["assign"], -1)
                                                      ].set(True)[:-1]
    overlap = jnp.where(keep[:, None], box_iou(estimate[:, None], meas.box[None]), 0.0)
    birth = c["det_ok"] & ~taken & (overlap.max(0) < config.birth_iou)
    src, _ = _slots(birth, ~keep)
    return birth, src


def _revivals(tracks: Tracks, birth, born, s, c: dict, region, config):
    """Re-identification (past the thesis): a birth near a lost track's predicted box
    that looks like it revives that track (its id and hits) instead of starting a new
    one. Returns (revived bool[T], lost slot r i32[T], l_box, l_age, l_ok)."""
    lost = tracks.lost
    t = config.capacity
    if config.reid_frames <= 0:
        return jnp.zeros(t, bool), jnp.zeros(t, jnp.int32), None, None, None
    l_box = lost.box + jnp.tile(tracks.field_velocity, 2)
    l_age = lost.age + 1
    l_vis = _area(_clip(l_box, region)) / jnp.maximum(_area(l_box), 1.0)
    l_ok = lost.valid & (l_age <= config.reid_frames) & (l_vis >= config.min_visible)
    d_l = jnp.linalg.norm(c["det_c"][:, None] - box_centre(l_box)[None], axis=-1)  # [K, L]
    chi = chi_square(c["det_feat"][:, None], lost.reference[None])
    ok_l = (birth[:, None] & l_ok[None] & (d_l <= config.reid_gate * c["scale"][:, None])
            & (chi <= config.reid_max_chi2))
    match = greedy_assign(d_l, ok_l)  # [K] lost slot per detection, -1 none
    m = jnp.where(born, match[s], -1)  # [T] per new slot
    revived = m >= 0
    r = jnp.maximum(m, 0)
    used = jnp.zeros(l_ok.shape[0] + 1, bool).at[jnp.where(revived, m, -1)].set(True)[:-1]
    return revived, r, l_box, l_age, l_ok & ~used


def _lose(tracks: Tracks, keep, inside, estimate_old, reference_old, l_box, l_age, l_ok,
          config) -> LostTracks:
    """Confirmed tracks deleted for their misses (not at the border) become lost."""
    lost = tracks.lost
    gone = tracks.alive & ~keep & inside & (tracks.hits >= config.min_hits)
    lsrc, _ = _slots(gone, ~l_ok)
    into = lsrc >= 0
    g = jnp.maximum(lsrc, 0)
    pick = functools.partial(jnp.where, into[:, None])
    return LostTracks(box=pick(estimate_old[g], l_box),
                      reference=pick(reference_old[g], lost.reference),
                      id=jnp.where(into, tracks.id[g], lost.id),
                      hits=jnp.where(into, tracks.hits[g], lost.hits),
                      score=jnp.where(into, tracks.score[g], lost.score),
                      age=jnp.where(into, 0, l_age), valid=l_ok | into)


def _depth(tracks: Tracks, centroid, born, alive_new, config):
    """The 3D model's depth and depth rate: measured where the track's points are, the
    rate smoothed like the velocity; the prediction stands where nothing was measured."""
    z_pred = tracks.depth + tracks.depth_rate
    z_meas = centroid[:, 2]
    seen = jnp.isfinite(z_meas)
    step = jnp.where(seen & jnp.isfinite(tracks.depth), z_meas - tracks.depth, tracks.depth_rate)
    depth_rate = jnp.where(born, 0.0, tracks.depth_rate
                           + config.velocity_gain * (step - tracks.depth_rate))
    depth = jnp.where(seen, z_meas, jnp.where(born, jnp.nan, z_pred))  # not a slot's past
    depth_rate = jnp.where(alive_new, depth_rate, 0.0)
    return jnp.where(alive_new, depth, jnp.nan), depth_rate


def tracker_step(key, tracks: Tracks, obs: Observation, meas: Measurements, *,
                 config: TrackerConfig = TrackerConfig(),
                 params: TrackerParams | None = None) -> tuple[Tracks, TrackFrame]:
    """One frame of Algorithm 5.1 for every track at once (pure; jit it, the config an
    ordinary argument whose values are traced, or use ``run_sequence``). The steps, in
    the thesis's order: predict (6a: motion, observation, estimate, resampling),
    confirm (6b-ii), delete (6b-iv), give birth (6b-iii) or revive (past the thesis).

    Args:
      key: PRNG key, the only randomness.
      tracks: the table from the previous frame (``tracker_init`` at the start).
      obs: the frame's points and normals (the observation model reads them).
      meas: the frame's detections (``Measurements.empty`` between detections).
      params: the continuous parameters as arrays (to differentiate with respect to
        them); None takes ``config``'s values.

    Returns:
      (tracks, TrackFrame) after prediction, confirmation, births and deletions.
    """
    if params is None:
        params = TrackerParams.from_config(config)
    region = data_region(obs.xyz)
    t, p = config.capacity, config.particles
    alive = tracks.alive
    parts, wn, estimate = _predict(key, tracks, obs, config, params)
    predicted = estimate

    c = _confirm(tracks, obs, meas, parts, estimate, config)
    assoc, j = c["assoc"], c["j"]
    parts, estimate, reference = c["parts"], c["estimate"], c["reference"]
    misses, hits, score = c["misses"], c["hits"], c["score"]
    field = _field_velocity(tracks, parts, assoc, config)
    keep, inside = _survivors(tracks, estimate, assoc, misses, hits, region, config)
    estimate_old, reference_old = estimate, reference

    birth, src = _births(meas, estimate, keep, c, config)
    born = src >= 0
    s = jnp.maximum(src, 0)
    revived, r, l_box, l_age, l_ok = _revivals(tracks, birth, born, s, c, region, config)
    lost = tracks.lost
    new_parts = jnp.concatenate(
        [jnp.broadcast_to(meas.box[s][:, None], (t, p, 4)),
         jnp.broadcast_to(field, (t, p, 2))], -1)
    fresh = born & ~revived
    new_id = jnp.where(revived, lost.id[r], tracks.next_id + jnp.cumsum(fresh) - 1)

    det_feat, det_score = c["det_feat"], c["det_score"]
    parts = jnp.where(born[:, None, None], new_parts, parts)
    wn = jnp.where(born[:, None], 1.0 / p, wn)
    estimate = jnp.where(born[:, None], meas.box[s], estimate)
    reference = jnp.where(born[:, None], det_feat[s], reference)
    misses = jnp.where(born, 0, misses)
    hits = jnp.where(born, jnp.where(revived, lost.hits[r] + 1, 1), hits)
    score = jnp.where(born, jnp.where(revived, jnp.maximum(lost.score[r], det_score[s]),
                                      det_score[s]), score)
    alive_new = keep | born
    age = jnp.where(born, 0, jnp.where(keep, tracks.age + 1, 0))
    ids = jnp.where(born, new_id, jnp.where(keep, tracks.id, -1))
    hits = jnp.where(alive_new, hits, 0)
    score = jnp.where(alive_new, score, 0.0)

    if config.reid_frames > 0:
        lost = _lose(tracks, keep, inside, estimate_old, reference_old, l_box, l_age, l_ok,
                     config)
    confirmed = alive_new & (born | (assoc & keep))
    centroid = jnp.where(assoc[:, None] & keep[:, None], meas.centroid[j],
                         window_centroid(obs.xyz, estimate, samples=config.samples))
    centroid = jnp.where(born[:, None], meas.centroid[s], centroid)
    depth, depth_rate = _depth(tracks, centroid, born, alive_new, config)
    new = Tracks(particles=parts, weights=wn, estimate=estimate, reference=reference,
                 misses=misses, hits=hits, score=score, age=age, id=ids, alive=alive_new,
                 next_id=tracks.next_id + fresh.sum().astype(jnp.int32), field_velocity=field,
                 lost=lost, depth=depth, depth_rate=depth_rate)
    det_d = (jnp.full(meas.box.shape[0], jnp.nan, jnp.float32) if meas.diameter is None
             else meas.diameter)
    diameter = jnp.where(born, det_d[s], jnp.where(assoc & keep, det_d[j], jnp.nan))
    frame = TrackFrame(box=_clip(estimate, region), centroid=centroid, velocity=new.velocity,
                       id=ids, alive=alive_new, confirmed=confirmed,
                       reported=(alive_new & (confirmed | (hits >= config.min_hits))
                                 & (score >= config.report_score)),
                       predicted=jnp.where(alive[:, None], predicted, 0.0), predicted_valid=alive,
                       diameter=diameter, score=score)
    return new, frame


@functools.partial(jax.jit, static_argnames=("remat",))
def run_sequence(key, tracks: Tracks, obs: Observation, meas: Measurements, *,
                 config: TrackerConfig = TrackerConfig(), params: TrackerParams | None = None,
                 remat: bool = False) -> tuple[Tracks, TrackFrame]:
    """``tracker_step`` over frames stacked on a leading axis F: one compiled program.

    Args:
      key: PRNG key (split once per frame).
      tracks: the starting table (``tracker_init(config)``).
      obs: Observation with f32[F, H, W, 3] leaves; meas: Measurements with [F, K, ...]
        leaves and ``detected`` bool[F].
      params: as for ``tracker_step`` (None: config's values).
      remat: recompute each frame's step in the backward pass instead of storing its
        intermediates (``jax.checkpoint``): less memory for ``jax.grad`` over long
        sequences, for about one more forward pass.

    Returns:
      (final tracks, TrackFrame with [F, T, ...] leaves).
    """
    keys = jax.random.split(key, obs.xyz.shape[0])

    def body(tr, x):
        k, o, m = x
        return tracker_step(k, tr, o, m, config=config, params=params)

    if remat:
        body = jax.checkpoint(body)

    return jax.lax.scan(body, tracks, (keys, obs, meas))
