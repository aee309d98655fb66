"""Timing of compiled stages: medians of warm runs, with ``block_until_ready``."""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp

__all__ = ["median_ms", "batch_fps", "kernel_stages", "stage_times", "populated_tracks",
           "step_program", "tracker_times", "rss_mb", "stream_times"]


def median_ms(fn, *args, repeats: int = 7, warmup: int = 2) -> float:
    """Median wall time of ``fn(*args)`` in milliseconds, after ``warmup`` calls."""
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def batch_fps(one, batch, *, repeats: int = 3) -> dict:
    """Frames per second of ``one`` (a frame -> pytree) over the frames stacked in
    ``batch``: {"vmap": under ``jax.vmap``, "map": the frames in turn through ``one``'s
    own per-frame programs, the batch evaluation's form on one CPU device
    (``evaluate.evaluate_frames``)}."""
    n = jax.tree.leaves(batch)[0].shape[0]
    frames = [jax.tree.map(lambda a, i=i: a[i], batch) for i in range(n)]

    def in_turn(_):
        return [one(f) for f in frames]

    return {name: 1e3 * n / median_ms(fn, batch, repeats=repeats)
            for name, fn in (("vmap", jax.jit(jax.vmap(one))), ("map", in_turn))}


def kernel_stages(*, radius: float = 1.5, capacity: int = 32):
    """The chapter-3 stages as jitted functions of one frame's xyz, keyed by PCL's names.

    ``chain`` runs filter -> normals -> edges -> OES -> VFH as one compiled program.
    ``support_plane`` (fit and removal of the dominant plane, 1 cm) is not in PCL's set
    nor in the chain: it is the option tabletop scenes need (``geometry.plane``).
    """
    from broccoli_jax.describe import vfh
    from broccoli_jax.geometry import normals, remove_support_plane, sphere_filter
    from broccoli_jax.segment import (
        ClusterConfig,
        cluster_labels,
        label_components,
        organized_edges,
        segment_table,
    )
    from broccoli_jax.segment.rules import edge_bounded_connectivity, euclidean_connectivity

    # PCL's own OES parameters, as the PCL reference runs use them (the comparison is of
    # the kernels, not of the detector's tuned settings, ``detect.METHOD_DEFAULTS``).
    oes_cfg = ClusterConfig(method="oes", capacity=capacity)

    def chain(xyz):
        xyz = sphere_filter(xyz, radius)
        surf = normals(xyz)
        edges = organized_edges(xyz, surf.normals)
        label = cluster_labels(xyz, surf.normals, edges=edges, config=oes_cfg)
        seg = segment_table(label, xyz, capacity=capacity, min_size=200)
        return vfh(xyz, surf.normals, seg.label, capacity=capacity)

    def oes_given(xyz, edges):
        return label_components(*edge_bounded_connectivity(xyz, edges, threshold=0.05))[0]

    return {
        "filter": jax.jit(lambda x: sphere_filter(x, radius)),
        "support_plane": jax.jit(lambda x: remove_support_plane(x, margin=0.01)[0]),
        "normals_covariance": jax.jit(lambda x: normals(x).normals),
        "normals_average_3d_gradient": jax.jit(
            lambda x: normals(x, method="average_3d_gradient").normals),
        "edges": jax.jit(organized_edges),
        "fec_clusters": jax.jit(lambda x: label_components(
            *euclidean_connectivity(x, threshold=0.01))[0]),
        "oes_clusters": jax.jit(oes_given),
        "vfh_all_clusters": jax.jit(lambda x, n, la: vfh(x, n, la, capacity=capacity)),
        "chain": jax.jit(chain),
    }


def stage_times(xyz, *, repeats: int = 7, capacity: int = 32) -> dict:
    """Median ms of every chapter-3 stage on one frame ``xyz`` f32[H, W, 3]."""
    from broccoli_jax.geometry import normals
    from broccoli_jax.segment import ClusterConfig, cluster_labels, organized_edges

    xyz = jnp.asarray(xyz, jnp.float32)
    st = kernel_stages(capacity=capacity)
    surf = normals(xyz)
    edges = organized_edges(xyz, surf.normals)
    label = cluster_labels(xyz, surf.normals, edges=edges, config=ClusterConfig(method="oes"))
    out = {}
    for name, fn in st.items():
        if name == "edges":
            args = (xyz, surf.normals)
        elif name == "oes_clusters":
            args = (xyz, edges)
        elif name == "vfh_all_clusters":
            args = (xyz, surf.normals, label)
        else:
            args = (xyz,)
        out[name] = median_ms(fn, *args, repeats=repeats)
    return out


def populated_tracks(key, obs, *, config, box: float = 60.0):
    """A track table with every slot alive, boxes of ``box`` px spread over the frame and
    references read from the frame: a frame's worth of tracks to time the step on."""
    from broccoli_jax.track import tracker_init, window_features

    t, p = config.capacity, config.particles
    h, w = obs.xyz.shape[:2]
    k1, k2 = jax.random.split(key)
    corner = jax.random.uniform(k1, (t, 2)) * jnp.asarray([h - box, w - box])
    boxes = jnp.concatenate([corner, corner + box - 1], -1)
    ref, _ = window_features(obs.xyz, obs.normals, boxes, samples=config.samples,
                             viewpoint=config.viewpoint)
    parts = jnp.concatenate([jnp.broadcast_to(boxes[:, None], (t, p, 4)),
                             jnp.broadcast_to(jnp.asarray(config.velocity), (t, p, 2))], -1)
    parts = parts + jax.random.normal(k2, parts.shape) * jnp.asarray([2.0] * 4 + [0.5] * 2)
    tr = tracker_init(config)
    return tr.replace(particles=parts, estimate=boxes, reference=ref,
                      alive=jnp.ones(t, bool), hits=jnp.full(t, 5, jnp.int32),
                      id=jnp.arange(t, dtype=jnp.int32), next_id=jnp.asarray(t, jnp.int32))


def step_program(obs, meas, *, config):
    """(compiled ``tracker_step``, its arguments): one step of a table with every slot of
    ``config`` alive (``populated_tracks``) on this frame's observation and detections,
    as ``tracker_times`` and ``scripts/profile_ops.py --program tracker`` run it."""
    import functools

    from broccoli_jax.track import tracker_step

    tracks = populated_tracks(jax.random.key(0), obs, config=config)
    return (jax.jit(functools.partial(tracker_step, config=config)),
            (jax.random.key(1), tracks, obs, meas))


def tracker_times(obs, meas, *, config, repeats: int = 5, warmup: int = 2,
                  loop: bool = True) -> dict:
    """Median ms of one compiled ``tracker_step`` with every slot of ``config`` alive
    (VFH likelihood, association, births and deletions included) and, with ``loop``, of
    the same filter part (motion, weights, best particle, resampling) written as a
    Python loop over tracks, each track one compiled call: {"step", "filter",
    "filter_loop", "loop_ratio"}."""
    from broccoli_jax.track.tracker import _predict

    step, args = step_program(obs, meas, config=config)
    tracks = args[1]
    out = {"step": median_ms(step, *args, repeats=repeats, warmup=warmup)}
    one = config.replace(capacity=1)
    pred_all = jax.jit(lambda k, tr, o: _predict(k, tr, o, config))
    out["filter"] = median_ms(pred_all, jax.random.key(1), tracks, obs, repeats=repeats,
                              warmup=warmup)
    if loop:
        pred_one = jax.jit(lambda k, tr, o: _predict(k, tr, o, one))
        singles = [jax.tree.map(lambda x, j=j: x[j:j + 1] if jnp.ndim(x) else x, tracks)
                   for j in range(config.capacity)]

        def looped(key, o):
            return [pred_one(jax.random.fold_in(key, j), s, o) for j, s in enumerate(singles)]

        out["filter_loop"] = median_ms(looped, jax.random.key(1), obs, repeats=repeats,
                                       warmup=warmup)
        out["loop_ratio"] = out["filter_loop"] / out["filter"]
    return out


def compile_times(xyz, *, method: str = "oes") -> dict:
    """Seconds of one ``detect`` call on frame ``xyz`` with the shipped model: the
    first (tracing and compiling), a warm one, one with an edited score threshold, one
    with an edited filter radius and one with another model of the same shapes,
    each with the traces JAX counted (``count_compiles``). Edits of traced values and
    new models should cost a warm call and trace nothing."""
    import dataclasses
    import json

    from broccoli_jax.detect import default_model, detect
    from broccoli_jax.evaluate.compiles import count_compiles

    model, config = default_model(method, features="vfh")
    # Another model of the same shapes: other values, other metadata (as a refit on
    # the same number of support vectors gives).
    other = dataclasses.replace(model, dual=model.dual[::-1], info=json.dumps(
        {**model.meta, "trained_on": "another field"}))
    calls = {"first": (model, config), "warm": (model, config),
             "edited_threshold": (model, dataclasses.replace(config, score_threshold=0.6)),
             "edited_radius": (model, dataclasses.replace(config, filter_radius=0.8)),
             "new_model": (other, config)}
    out = {}
    for name, (m, c) in calls.items():
        with count_compiles() as n:
            t0 = time.perf_counter()
            jax.block_until_ready(detect(xyz, m, c))
            out[f"{name}_s"] = time.perf_counter() - t0
        out[f"{name}_traces"] = n.traces
    return out


def rss_mb() -> float:
    """This process's resident memory now, MB (/proc/self/statm; NaN where absent)."""
    import os

    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError, IndexError):
        return float("nan")


def stream_times(online, clouds, *, warmup: int = 2, every: int = 10) -> dict:
    """Per-frame latency of an ``OnlineTracker`` fed ``clouds`` one at a time (an
    iterable: frames are made as they are needed): median and p95 ms of ``step``
    after ``warmup`` frames (the first detecting and the first predicting frame
    compile), also apart for the frames that detect and those that only predict, and
    the resident memory every ``every`` frames (MB). Memory drift is given over the
    whole run after the warm-up and over its second half: allocator pools fill over the
    first frames and then stay, where a leak keeps growing in the second half too."""
    import numpy as np

    ms, rss, detecting = [], [], []
    period = getattr(online, "detect_every", 1)
    for i, cloud in enumerate(clouds):
        t0 = time.perf_counter()
        jax.block_until_ready(online.step(cloud))
        if i >= warmup:
            ms.append(1e3 * (time.perf_counter() - t0))
            detecting.append(i % period == 0)
        if i % every == 0 or i == warmup:
            rss.append((i, rss_mb()))
    if not ms:
        raise ValueError(f"stream_times needs more than {warmup} frames")
    ms, detecting = np.asarray(ms), np.asarray(detecting)
    after = [(i, m) for i, m in rss if i >= warmup]
    half = [m for i, m in after if i >= (warmup + len(ms)) // 2] or [after[-1][1]]

    def med(x):
        return float(np.median(x)) if len(x) else float("nan")

    return {"frames": len(ms) + warmup, "median_ms": med(ms),
            "p95_ms": float(np.percentile(ms, 95)), "detect_median_ms": med(ms[detecting]),
            "predict_median_ms": med(ms[~detecting]),
            "rss_mb_after_warmup": after[0][1], "rss_mb_end": after[-1][1],
            "rss_mb_drift": after[-1][1] - after[0][1],
            "rss_mb_drift_second_half": half[-1] - half[0], "rss_mb": rss}
