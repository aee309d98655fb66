"""Tracking metrics: the thesis's per-frame box metric (§5.6.2), CLEAR-MOT and
identity metrics (py-motmetrics), and the head count.

On every frame, an output box is a true positive when it overlaps a ground-truth
head's box by IoU >= 0.5 (one-to-one, by the Hungarian assignment on IoU); Pr, Rc and
F1 are summed over frames. Heads smaller than ``min_gt_points`` are not counted:
boxes on them are neither true nor false positives (as in the detection metrics).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from broccoli_jax.track.association import box_iou

__all__ = ["FrameTruth", "frame_truth", "box_iou_np", "match_boxes", "TrackingCounts",
           "box_counts", "detector_counts", "mot_metrics", "mot_lines", "mot_truth_lines",
           "count_heads", "counted_tracks", "field_heads", "tracking_summary"]


@dataclasses.dataclass(frozen=True)
class FrameTruth:
    """One frame's ground-truth heads: ids i64[G], boxes f32[G, 4] (row0, col0, row1,
    col1 inclusive px), counted bool[G] (at least ``min_gt_points`` points)."""

    ids: np.ndarray
    boxes: np.ndarray
    counted: np.ndarray


def frame_truth(label, *, min_gt_points: int = 1) -> FrameTruth:
    """Boxes of the instances of a label map i32[H, W] (0 = background)."""
    label = np.asarray(label)
    h, w = label.shape
    flat = label.ravel()
    keep = flat > 0
    ids, inv, counts = np.unique(flat[keep], return_inverse=True, return_counts=True)
    rows, cols = np.divmod(np.nonzero(keep)[0], w)
    g = len(ids)
    r0 = np.full(g, h, np.int64)
    c0 = np.full(g, w, np.int64)
    r1 = np.full(g, -1, np.int64)
    c1 = np.full(g, -1, np.int64)
    np.minimum.at(r0, inv, rows)
    np.minimum.at(c0, inv, cols)
    np.maximum.at(r1, inv, rows)
    np.maximum.at(c1, inv, cols)
    boxes = np.stack([r0, c0, r1, c1], -1).astype(np.float32).reshape(g, 4)
    return FrameTruth(ids=ids.astype(np.int64), boxes=boxes, counted=counts >= min_gt_points)


def box_iou_np(a, b):
    """f[N, 4] x f[M, 4] -> f64[N, M] IoU of inclusive pixel boxes: ``track.box_iou``
    in float64 numpy, for matching."""
    a = np.asarray(a, np.float64).reshape(-1, 4)[:, None]
    b = np.asarray(b, np.float64).reshape(-1, 4)[None]
    return box_iou(a, b, xp=np)


def match_boxes(pred, truth: FrameTruth, *, iou: float = 0.5):
    """One frame: (tp, fp, fn, pairs) with pairs i64[M, 2] (pred index, truth index).

    Pairs come from the assignment maximising total IoU among pairs with IoU >= ``iou``;
    predictions unmatched to a counted head but overlapping an uncounted one by
    >= ``iou`` are ignored.
    """
    pred = np.asarray(pred, np.float32).reshape(-1, 4)
    m = box_iou_np(pred, truth.boxes)
    ok = m >= iou
    score = np.where(ok & truth.counted[None], m, 0.0)
    pairs = np.zeros((0, 2), np.int64)
    if score.size:
        r, c = linear_sum_assignment(-score)
        good = score[r, c] > 0
        pairs = np.stack([r[good], c[good]], -1)
    matched = np.zeros(len(pred), bool)
    matched[pairs[:, 0]] = True
    ignored = ~matched & (ok & ~truth.counted[None]).any(1)
    tp = int(matched.sum())
    fp = int((~matched & ~ignored).sum())
    fn = int(truth.counted.sum()) - tp
    return tp, fp, fn, pairs


@dataclasses.dataclass(frozen=True)
class TrackingCounts:
    tp: int
    fp: int
    fn: int

    @property
    def precision(self) -> float:
        return self.tp / max(self.tp + self.fp, 1)

    @property
    def recall(self) -> float:
        return self.tp / max(self.tp + self.fn, 1)

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def to_dict(self) -> dict:
        return {"tp": self.tp, "fp": self.fp, "fn": self.fn, "precision": self.precision,
                "recall": self.recall, "f1": self.f1}


def box_counts(preds: Iterable, truths: Sequence[FrameTruth], *, iou: float = 0.5) -> TrackingCounts:
    """Summed per-frame TP/FP/FN of box lists (f32[N_f, 4] per frame) against the truth."""
    tp = fp = fn = 0
    for p, t in zip(preds, truths, strict=True):
        a, b, c, _ = match_boxes(p, t, iou=iou)
        tp, fp, fn = tp + a, fp + b, fn + c
    return TrackingCounts(tp, fp, fn)


def detector_counts(meas, truths: Sequence[FrameTruth], *, iou: float = 0.5) -> TrackingCounts:
    """``box_counts`` of the detector alone: the valid boxes of stacked Measurements
    ([F, K] leaves) against the F frames' truth."""
    boxes, valid = np.asarray(meas.box), np.asarray(meas.valid)
    return box_counts([boxes[f][valid[f]] for f in range(len(truths))], truths, iou=iou)


def mot_metrics(track_ids: Iterable, track_boxes: Iterable, truths: Sequence[FrameTruth], *,
                iou: float = 0.5) -> dict:
    """MOTA, MOTP, IDF1, identity switches and fragmentations (py-motmetrics), with
    distance 1 - IoU and pairs below ``iou`` not allowed. Uncounted heads, and outputs
    that overlap only them, are left out of every frame."""
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=True)
    for ids, boxes, t in zip(track_ids, track_boxes, truths, strict=True):
        boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
        ids = np.asarray(ids).reshape(-1)
        _, _, _, pairs = match_boxes(boxes, t, iou=iou)
        m = box_iou_np(boxes, t.boxes)
        on_ignored = (m >= iou) & ~t.counted[None]
        drop = on_ignored.any(1)
        drop[pairs[:, 0]] = False
        keep_h = ~drop
        # motmetrics' own iou_matrix needs numpy < 2; this is its rule on pixel boxes.
        d = 1.0 - box_iou_np(t.boxes[t.counted], boxes[keep_h])
        dist = np.where(d <= 1.0 - iou, d, np.nan)
        acc.update(t.ids[t.counted].tolist(), ids[keep_h].tolist(), dist)
    mh = mm.metrics.create()
    names = ["mota", "motp", "idf1", "num_switches", "num_fragmentations", "mostly_tracked",
             "num_unique_objects"]
    s = mh.compute(acc, metrics=names, name="seq")
    out = {k: float(s[k].iloc[0]) for k in names}
    out["motp_iou"] = 1.0 - out.pop("motp") if np.isfinite(out["motp"]) else float("nan")
    return out


def mot_lines(frames) -> list[str]:
    """The reported tracks of a tracker's output ``frames`` (TrackFrame, [F, T, ...]
    leaves) as MOTChallenge lines, ``frame,id,bb_left,bb_top,bb_width,bb_height,conf,
    -1,-1,-1`` (frames from 1; pixels, the inclusive box's columns and rows), which
    TrackEval and py-motmetrics (``motmetrics.io.loadtxt``) read."""
    reported = np.asarray(frames.reported)
    boxes, ids, score = (np.asarray(frames.box, np.float64), np.asarray(frames.id),
                         np.asarray(frames.score, np.float64))
    lines = []
    for f in range(reported.shape[0]):
        for k in np.flatnonzero(reported[f]):
            r0, c0, r1, c1 = boxes[f, k]
            lines.append(f"{f + 1},{int(ids[f, k])},{c0:.2f},{r0:.2f},{c1 - c0 + 1:.2f},"
                         f"{r1 - r0 + 1:.2f},{score[f, k]:.4f},-1,-1,-1")
    return lines


def mot_truth_lines(truths: Sequence[FrameTruth]) -> list[str]:
    """The counted heads of F FrameTruths as MOTChallenge ground-truth lines
    (``frame,id,bb_left,bb_top,bb_width,bb_height,1,-1,-1,-1``)."""
    lines = []
    for f, t in enumerate(truths):
        for i, (r0, c0, r1, c1) in zip(t.ids[t.counted], t.boxes[t.counted], strict=True):
            lines.append(f"{f + 1},{int(i)},{c0:.2f},{r0:.2f},{c1 - c0 + 1:.2f},"
                         f"{r1 - r0 + 1:.2f},1,-1,-1,-1")
    return lines


def count_heads(track_ids: Iterable, truths: Sequence[FrameTruth]) -> dict:
    """Distinct output track ids against distinct counted heads of the sequence (the
    yield count); ``error`` is (tracks - heads) / heads."""
    tracks = set()
    for ids in track_ids:
        tracks.update(int(i) for i in np.asarray(ids).reshape(-1))
    heads = set()
    for t in truths:
        heads.update(int(i) for i in t.ids[t.counted])
    n_t, n_h = len(tracks), len(heads)
    return {"tracks": n_t, "heads": n_h, "error": (n_t - n_h) / n_h if n_h else float("nan")}


def counted_tracks(frames, *, min_hits: int = 1) -> np.ndarray:
    """The ids (i64[N], ascending) of the tracks a tracker's output ``frames``
    (TrackFrame, [F, T, ...] leaves) counts as heads: those reported on at least
    ``min_hits`` frames. The one definition the summary, the ``track`` command and the
    demo share, so the counts they print agree."""
    reported, ids = np.asarray(frames.reported), np.asarray(frames.id)
    seen, n = np.unique(ids[reported].astype(np.int64), return_counts=True)
    return seen[n >= min_hits]


def field_heads(frames, track_ids, *, travel_m, tilt_deg: float = 0.0,
                merge_radius: float | None = None) -> list:
    """The field map's heads (``track.harvest``) of the tracks ``track_ids`` of a
    tracker's output ``frames`` (TrackFrame, [F, T, ...] leaves): each track placed
    along the row from its reported frames' centroids and the sensor's travel
    ``travel_m`` (metres, f[F]), then tracks within ``merge_radius`` merged
    (``merge_heads``; None: its default)."""
    from broccoli_jax.track.harvest import (
        MERGE_RADIUS,
        ReportedTracks,
        harvest_table,
        merge_heads,
    )

    tracks = ReportedTracks.from_frames(frames, track_ids=track_ids)
    records = harvest_table(tracks, frames=list(range(np.asarray(frames.reported).shape[0])),
                            travel_m=travel_m, min_frames=1, tilt_deg=tilt_deg)
    return merge_heads(records, radius=MERGE_RADIUS if merge_radius is None else merge_radius)


def tracking_summary(frames, truths: Sequence[FrameTruth], *, min_hits: int = 1,
                     iou: float = 0.5, travel_m=None, tilt_deg: float = 0.0,
                     merge_radius: float | None = None) -> dict:
    """Everything above for a tracker's output.

    Args:
      frames: a TrackFrame with [F, T, ...] numpy-convertible leaves (``run_sequence``).
      truths: F FrameTruth.
      min_hits: tracks counted as heads are those reported at least this many frames.
      travel_m: the sensor's travel at each frame (metres, f[F]); when given, the
        result's ``field_count`` is the count of the field map's heads
        (``field_heads``: the counted tracks within ``merge_radius`` merged) against
        the heads, as ``count`` is of the tracks.
    """
    reported = np.asarray(frames.reported)
    boxes = np.asarray(frames.box)
    ids = np.asarray(frames.id)
    per_boxes = [boxes[f][reported[f]] for f in range(len(truths))]
    per_ids = [ids[f][reported[f]] for f in range(len(truths))]
    counts = box_counts(per_boxes, truths, iou=iou)
    out = counts.to_dict()
    out.update(mot_metrics(per_ids, per_boxes, truths, iou=iou))
    counted = counted_tracks(frames, min_hits=min_hits)
    out["count"] = count_heads([counted], truths)
    if travel_m is not None:
        heads = field_heads(frames, counted, travel_m=travel_m, tilt_deg=tilt_deg,
                            merge_radius=merge_radius)
        c = out["count"]["heads"]
        out["field_count"] = {"heads_in_map": len(heads), "heads": c,
                              "error": (len(heads) - c) / c if c else float("nan")}
    return out
