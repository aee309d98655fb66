"""Compiled, batched evaluation of the detector over labelled frames.

Frames come in batches, and each batch is split over every device JAX sees (a 1-D
``jax.sharding.Mesh`` over the batch axis, ``jax.shard_map``), so several GPUs or
hosts each take a share. On each device its frames go through ``jax.vmap``
``parallel`` at a time, in a ``lax.map`` over the rest: all at once on an accelerator,
one at a time on a CPU, where the batched forms of the detector's gathers, scatters and
while loops cost more than the frames they batch (``frames_program`` says by how much).
On one CPU device the frames go in turn through the detector's own per-frame programs
(``detect.frame_candidates``), the ones ``detect`` and training compiled."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Iterable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from broccoli_jax.classify.svm import SVMModel
from broccoli_jax.cnn.detector import as_detector, run_detector, run_detector_unchecked
from broccoli_jax.detect.config import DetectorConfig
from broccoli_jax.detect.pipeline import frame_candidates, full_grid_labels, label_boxes
from broccoli_jax.evaluate.metrics import (
    DetectionRecord,
    match_greedy,
    semantic_counts,
)
from broccoli_jax.io.atomic import atomic_write
from broccoli_jax.segment.overlap import InstanceScheme, ground_truth_overlap
from broccoli_jax.types import Cloud

__all__ = ["run_detector", "evaluate_frame", "evaluate_frames", "sharded_batches",
           "frames_program", "CandidateSet", "candidate_set", "score_candidates_set",
           "scores_record", "candidate_scores"]


def evaluate_frame(cloud: Cloud, model, *, config, scheme: InstanceScheme = InstanceScheme(),
                   min_gt_points: int = 1):
    """Detects one labelled frame with either detector (``run_detector``) and matches it
    to its ground truth.

    Returns a dict of arrays: score f32[K], valid bool[K], tp bool[T, K], n_gt i32,
    semantic i32[2, 2], ignored bool[K] (see ``ground_truth_overlap``).
    """
    det = model.detect(cloud) if config is None else run_detector_unchecked(cloud, model, config)
    return _match_frame(det, cloud, scheme=scheme, min_gt_points=min_gt_points)


def _match_frame(det, cloud, *, scheme, min_gt_points):
    k = det.valid.shape[0]
    iou, ignored, n_gt, gt = ground_truth_overlap(det.segments, det.valid, cloud.label,
                                                  capacity=k, scheme=scheme,
                                                  min_gt_points=min_gt_points)
    tp = match_greedy(iou, det.score, det.valid)
    finite = jnp.isfinite(jnp.asarray(cloud.xyz)).all(-1)
    pred_mask = jnp.isin(det.segments, jnp.where(det.positive, jnp.arange(1, k + 1), -1))
    sem = semantic_counts(pred_mask, gt > 0, finite)
    return {"score": det.score, "valid": det.valid, "tp": tp, "n_gt": n_gt, "semantic": sem,
            "ignored": ignored}


_matched = jax.jit(_match_frame, static_argnames=("scheme", "min_gt_points"))


def _in_turn(parallel) -> bool:
    """Whether a batch runs as the frames in turn through the detector's own per-frame
    programs: on one CPU device, one frame at a time. A batch program there would run
    the same frames in the same order, and compile the whole detector again."""
    return parallel in (None, 1) and len(jax.devices()) == 1 and jax.default_backend() == "cpu"


def _progress(frames, progress, total, desc):
    if not progress:
        return frames
    from tqdm.auto import tqdm

    return tqdm(frames, desc=desc, unit="frame", total=total)


def _mesh():
    return Mesh(np.array(jax.devices()), ("frames",))


def frames_program(fn, *, shared: int = 0, parallel: int | None = None):
    """``fn`` (one frame's arrays, then ``shared`` arguments common to every frame ->
    a pytree) compiled over a batch of frames stacked on a leading axis and placed by
    ``sharded_batches``: each device runs its share of the frames, ``parallel`` of them
    at a time under ``jax.vmap`` and the groups in turn (``lax.map``).

    ``parallel=None`` vmaps all of a device's frames at once on an accelerator and takes
    them one at a time on a CPU, where the frames in turn run faster than batched
    (``broccoli-jax bench FRAME --methods oes --batch 4``; docs/performance.md). Batched, its gathers
    carry a batch index per element, its scatters build index pairs in a concatenation
    XLA's CPU backend evaluates element by element, and its while loops run every frame
    until the slowest is done. The results are the frames' own, up to float rounding:
    the same segments, detections and boxes (``tests/evaluate``).
    """
    mesh = _mesh()

    def local(frames, *rest):
        def one(cloud):
            return fn(cloud, *rest)

        n = jax.tree.leaves(frames)[0].shape[0]
        group = parallel or (1 if jax.default_backend() == "cpu" else n)
        if group == 1:
            return jax.lax.map(one, frames)
        return jax.lax.map(one, frames, batch_size=min(group, n))

    specs = (PartitionSpec("frames"),) + (PartitionSpec(),) * shared
    return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=PartitionSpec("frames"),
                                 check_vma=False))


@functools.lru_cache(maxsize=8)
def _batched(scheme: InstanceScheme, min_gt_points: int, parallel: int | None):
    # The model and the config are arguments of the program, not part of its cache
    # key: a new model or an edited value runs the same compiled program.
    def fn(cloud, detector):
        return evaluate_frame(cloud, detector, config=None, scheme=scheme,
                              min_gt_points=min_gt_points)

    return frames_program(fn, shared=1, parallel=parallel)


def sharded_batches(frames: Iterable[Cloud], *, batch: int, progress: bool = False,
                    total: int | None = None, desc: str = "frames"):
    """Yields (stacked Cloud placed across every device along its batch axis, number of
    real frames in it) for ``frames``, ``batch`` at a time (rounded up to a multiple of
    the device count). A short last batch, or one cut where the frame size changes, is
    padded with copies of its last frame; the caller drops their results."""
    mesh = _mesh()
    n_dev = mesh.devices.size
    batch = max(n_dev, -(-batch // n_dev) * n_dev)
    sharding = NamedSharding(mesh, PartitionSpec("frames"))

    def stack(buf):
        buf = buf + [buf[-1]] * (batch - len(buf))
        cloud = Cloud(xyz=np.stack([np.asarray(c.xyz) for c in buf]),
                      rgb=np.stack([np.asarray(c.rgb) for c in buf]),
                      label=np.stack([np.asarray(c.label) for c in buf]))
        return jax.device_put(cloud, sharding)

    it = frames
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(frames, desc=desc, unit="frame", total=total)
    buf: list[Cloud] = []
    for cloud in it:
        if buf and np.shape(cloud.xyz) != np.shape(buf[0].xyz):
            yield stack(buf), len(buf)
            buf = []
        buf.append(cloud)
        if len(buf) == batch:
            yield stack(buf), len(buf)
            buf = []
    if buf:
        yield stack(buf), len(buf)


def evaluate_frames(frames: Iterable[Cloud], model, *,
                    config=None,
                    scheme: InstanceScheme = InstanceScheme(), batch: int = 8,
                    min_gt_points: int = 1, progress: bool = False,
                    total: int | None = None, parallel: int | None = None) -> DetectionRecord:
    """Runs the detector over labelled frames and collects every candidate's score and
    true-positive flags at IoU 0.50:0.05:0.95.

    Args:
      frames: Clouds of one shape (an iterable: they are batched as they come).
      model: a detector (``Detector``, ``CNNDetector``), or a model with its
        ``config`` (None: the one the model records; ``cnn.as_detector``). The
        detector is an argument of the compiled program: another model of the same
        shapes, or an edited value, runs it again without compiling.
      batch: frames per compiled call, rounded up to a multiple of the device count
        (on one CPU device the frames go one at a time through the detector's own
        programs: ``batch`` is unused there).
      min_gt_points: instances with fewer visible points are not counted.
      parallel: frames vmapped together on each device (``frames_program``; None: all
        of them on an accelerator, one at a time on a CPU).
    """
    detector = as_detector(model, config)
    scores, tps, n_gt, sem = [], [], 0, np.zeros((2, 2), np.int64)

    def add(out, i):
        nonlocal n_gt, sem
        keep = out["valid"][i] & ~out["ignored"][i]
        scores.append(out["score"][i][keep])
        tps.append(out["tp"][i][:, keep])
        n_gt += int(out["n_gt"][i])
        sem = sem + out["semantic"][i]

    desc = f"evaluate ({detector.method})"
    if _in_turn(parallel):
        for cloud in _progress(frames, progress, total, desc):
            out = _matched(detector.detect(cloud), cloud, scheme=scheme,
                           min_gt_points=min_gt_points)
            add(jax.tree.map(lambda a: np.asarray(a)[None], jax.device_get(out)), 0)
    else:
        fn = _batched(scheme, min_gt_points, parallel)
        for stacked, real in sharded_batches(frames, batch=batch, progress=progress,
                                             total=total, desc=desc):
            out = jax.device_get(fn(stacked, detector))
            for i in range(real):
                add(out, i)
    if not scores:
        raise ValueError("no frames to evaluate")
    return DetectionRecord(score=np.concatenate(scores),
                           tp=np.concatenate(tps, axis=1), n_gt=n_gt, semantic=sem)


# --- Cached candidates: segment once, score with many models (the thesis's tables) ---


@dataclasses.dataclass
class CandidateSet:
    """Every frame's candidate segments, ready to be scored by any model of one method.

    The segmentation does not depend on the SVM, so experiments that train many models
    (Tables 3.2 and 3.3) segment each frame once and keep this.

    Attributes:
      features: f32[F, K, 263]; valid: bool[F, K] candidate rows.
      iou: f32[F, K, G] IoU with each counted ground-truth instance (0 elsewhere).
      ignored: bool[F, K] candidates on an instance too small to count.
      n_gt: i32[F] counted instances per frame.
      method: the clustering.
      bbox: i32[F, K, 4] image boxes (row0, col0, row1, col1) and centroid: f32[F, K, 3]
        metres, of each candidate; None in sets saved before they were kept. The
        tracker's experiments read them.
      decimate: the grid the segments were found on (``DetectorConfig.decimate``).
    """

    features: np.ndarray
    valid: np.ndarray
    iou: np.ndarray
    ignored: np.ndarray
    n_gt: np.ndarray
    method: str
    bbox: np.ndarray | None = None
    centroid: np.ndarray | None = None
    decimate: int = 1

    _FIELDS = ("features", "valid", "iou", "ignored", "n_gt")
    _OPTIONAL = ("bbox", "centroid")

    def take(self, frames) -> CandidateSet:
        """The subset of frames (indices)."""
        idx = np.asarray(frames)
        opt = {k: None if getattr(self, k) is None else getattr(self, k)[idx]
               for k in self._OPTIONAL}
        return CandidateSet(*(getattr(self, f)[idx] for f in self._FIELDS), self.method, **opt,
                            decimate=self.decimate)

    @staticmethod
    def concat(sets) -> CandidateSet:
        sets = list(sets)
        if len({s.method for s in sets}) != 1:
            raise ValueError("candidate sets of different methods")
        if len({s.decimate for s in sets}) != 1:
            raise ValueError("candidate sets of different grids (decimate)")
        opt = {k: None if any(getattr(s, k) is None for s in sets)
               else np.concatenate([getattr(s, k) for s in sets]) for k in CandidateSet._OPTIONAL}
        return CandidateSet(*(np.concatenate([getattr(s, f) for s in sets])
                              for f in CandidateSet._FIELDS), sets[0].method, **opt,
                            decimate=sets[0].decimate)

    def save(self, path) -> None:
        with atomic_write(path) as f:
            arrays = {k: getattr(self, k) for k in self._FIELDS + self._OPTIONAL
                      if getattr(self, k) is not None}
            np.savez_compressed(f, method=np.array(self.method),
                                decimate=np.array(self.decimate), **arrays)

    @staticmethod
    def load(path) -> CandidateSet:
        with np.load(path, allow_pickle=False) as z:
            opt = {k: z[k] if k in z.files else None for k in CandidateSet._OPTIONAL}
            decimate = int(z["decimate"]) if "decimate" in z.files else 1
            return CandidateSet(*(z[f] for f in CandidateSet._FIELDS), str(z["method"]), **opt,
                                decimate=decimate)


def _frame_candidates(cloud, *, config, scheme, min_gt_points):
    cand = frame_candidates(cloud.xyz, config)
    return (cand.features, cand.segments.valid,
            *_candidate_overlap(cand.segments, cloud, config, scheme=scheme,
                                min_gt_points=min_gt_points),
            cand.segments.centroid)


@functools.partial(jax.jit, static_argnames=("scheme", "min_gt_points"))
def _candidate_overlap(seg, cloud, config, *, scheme, min_gt_points):
    """(iou, ignored, n_gt, full-grid boxes) of one frame's candidate segments."""
    label = full_grid_labels(seg.label, cloud, config=config)
    iou, ignored, n_gt, _ = ground_truth_overlap(label, seg.valid, cloud.label,
                                                 capacity=config.cluster.capacity,
                                                 scheme=scheme, min_gt_points=min_gt_points)
    box = seg.bbox_px if config.decimate == 1 else label_boxes(label, config.cluster.capacity)[1]
    return iou, ignored, n_gt, box


@functools.lru_cache(maxsize=8)
def _batched_candidates(scheme, min_gt_points, parallel):
    def fn(cloud, config):
        return _frame_candidates(cloud, config=config, scheme=scheme,
                                 min_gt_points=min_gt_points)

    return frames_program(fn, shared=1, parallel=parallel)


def candidate_set(frames: Iterable[Cloud], *, config: DetectorConfig = DetectorConfig(),
                  scheme: InstanceScheme = InstanceScheme(), min_gt_points: int = 1,
                  batch: int = 4, progress: bool = False, total: int | None = None,
                  desc: str | None = None, parallel: int | None = None) -> CandidateSet:
    """Segments labelled frames (compiled, in batches sharded over devices; ``batch``
    and ``parallel`` as for ``evaluate_frames``)."""
    parts = []
    desc = desc or f"segment ({config.method})"
    if _in_turn(parallel):
        for cloud in _progress(frames, progress, total, desc):
            out = jax.device_get(_frame_candidates(cloud, config=config, scheme=scheme,
                                                   min_gt_points=min_gt_points))
            parts.append([np.asarray(o)[None] for o in out])
    else:
        fn = _batched_candidates(scheme, min_gt_points, parallel)
        for stacked, real in sharded_batches(frames, batch=batch, progress=progress,
                                             total=total, desc=desc):
            parts.append([o[:real] for o in jax.device_get(fn(stacked, config))])
    if not parts:
        raise ValueError("no frames")
    cols = [np.concatenate([p[i] for p in parts]) for i in range(7)]
    return CandidateSet(*cols[:5], method=config.method, bbox=cols[5], centroid=cols[6],
                        decimate=config.decimate)


@jax.jit
def candidate_scores(model, features):
    """f32[F, K] calibrated scores of a segment classifier on features f32[F, K, D],
    frame by frame, a few at a time: a point classifier's per-sample codes of every
    frame at once would take gigabytes."""
    return jax.lax.map(lambda f: model.calibrated(model.decision(f)), features, batch_size=8)


@jax.jit
def _score_and_match(model, features, valid, iou):
    score = candidate_scores(model, features)
    tp = jax.vmap(match_greedy)(iou, score, valid)
    return score, tp


def scores_record(cset: CandidateSet, score) -> DetectionRecord:
    """Matches any classifier's scores f[F, K] of a CandidateSet's candidates (invalid
    rows are ignored, whatever their score) as ``score_candidates_set`` matches the
    SVM's: a DetectionRecord (no mIoU: its semantic counts are zero)."""
    score = np.asarray(score, np.float32)
    tp = np.asarray(jax.vmap(match_greedy)(cset.iou, score, cset.valid))
    keep = cset.valid & ~cset.ignored
    return DetectionRecord(score=score[keep], tp=np.transpose(tp, (1, 0, 2))[:, keep],
                           n_gt=int(cset.n_gt.sum()), semantic=np.zeros((2, 2), np.int64))


def score_candidates_set(cset: CandidateSet, model: SVMModel) -> DetectionRecord:
    """Scores a CandidateSet with ``model`` (any segment classifier: ``decision`` and
    ``calibrated``) and matches it: a DetectionRecord (no mIoU:
    its semantic counts are zero)."""
    score, tp = jax.device_get(_score_and_match(model, cset.features, cset.valid, cset.iou))
    keep = cset.valid & ~cset.ignored
    return DetectionRecord(score=score[keep], tp=np.transpose(tp, (1, 0, 2))[:, keep],
                           n_gt=int(cset.n_gt.sum()), semantic=np.zeros((2, 2), np.int64))
