"""Detection metrics as the thesis defines them (§3.2.2).

A candidate is a true positive at IoU threshold t when, taking candidates in order of
decreasing score, it overlaps a ground-truth head not yet matched by IoU >= t
(eq. 3.8; greedy by score). At a confidence threshold s, the candidates scoring >= s
are the detections: Pr = TP / (TP + FP), Rc = TP / (TP + FN), F1 their harmonic mean
(eqs. 3.9-3.11). The precision-recall curve sweeps s; AP = sum_n (R_n - R_{n-1}) P_n
over the distinct scores; mAP averages AP over IoU 0.50:0.05:0.95 (Lin et al. 2014).
Semantic mIoU averages the point IoU of the classes background and broccoli.

Per-frame matching is JAX (vmap-able); the summaries over frames are numpy.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["IOU_THRESHOLDS", "match_greedy", "semantic_counts", "DetectionRecord",
           "precision_recall_f1", "pr_curve", "average_precision", "average_precisions", "mean_iou",
           "summary"]

IOU_THRESHOLDS = tuple(round(0.5 + 0.05 * i, 2) for i in range(10))


def match_greedy(iou, score, valid, *, thresholds=IOU_THRESHOLDS):
    """Greedy-by-score matching of one frame's candidates to its ground truth.

    Args:
      iou: f32[K, G] candidate x instance IoU (0 for empty slots).
      score: f32[K]; valid: bool[K] real candidates.
      thresholds: static IoU thresholds T.
    Returns:
      bool[T, K]: candidate k is a true positive at threshold t.
    """
    iou = jnp.asarray(iou, jnp.float32)
    score, valid = jnp.asarray(score, jnp.float32), jnp.asarray(valid, bool)
    k = iou.shape[0]
    order = jnp.argsort(-jnp.where(valid, score, -jnp.inf))
    thr = jnp.asarray(thresholds, jnp.float32)

    def one(t):
        def body(i, state):
            taken, tp = state
            c = order[i]
            cand = jnp.where(taken, -1.0, iou[c])
            g = jnp.argmax(cand)
            hit = valid[c] & (cand[g] >= t)
            return taken.at[g].set(taken[g] | hit), tp.at[c].set(hit)

        init = (jnp.zeros(iou.shape[1], bool), jnp.zeros(k, bool))
        return jax.lax.fori_loop(0, k, body, init)[1]

    return jax.vmap(one)(thr)


def semantic_counts(pred_mask, gt_mask, valid=None):
    """Point counts for semantic IoU over the ``valid`` points (default all): i32[2, 2] =
    [[inter_bg, union_bg], [inter_broccoli, union_broccoli]] of one frame."""
    p, g = jnp.asarray(pred_mask, bool), jnp.asarray(gt_mask, bool)
    v = jnp.ones_like(p) if valid is None else jnp.asarray(valid, bool)
    return jnp.array([[jnp.sum(~p & ~g & v), jnp.sum((~p | ~g) & v)],
                      [jnp.sum(p & g & v), jnp.sum((p | g) & v)]], jnp.int32)


@dataclasses.dataclass
class DetectionRecord:
    """Every candidate of an evaluated set of frames, flattened over frames.

    Attributes:
      score: f[N] candidate scores.
      tp: bool[T, N] true positive at each IoU threshold.
      n_gt: number of ground-truth instances.
      semantic: i[2, 2] summed semantic counts (see ``semantic_counts``).
      thresholds: the IoU thresholds T.
    """

    score: np.ndarray
    tp: np.ndarray
    n_gt: int
    semantic: np.ndarray
    thresholds: tuple = IOU_THRESHOLDS

    def tp_at(self, iou: float) -> np.ndarray:
        """bool[N]: the true-positive flags at IoU threshold ``iou``."""
        for i, t in enumerate(self.thresholds):
            if abs(t - iou) < 1e-9:
                return self.tp[i]
        raise ValueError(f"IoU {iou} not among {self.thresholds}")


def precision_recall_f1(score, tp, n_gt: int, *, score_threshold: float = 0.5):
    """(P, R, F1) of the candidates scoring >= ``score_threshold`` (eqs. 3.9-3.11).

    P is 1 when nothing is detected and R is 1 when there is no ground truth (nothing
    was missed); F1 is 0 when P + R is 0.
    """
    score, tp = np.asarray(score), np.asarray(tp, bool)
    det = score >= score_threshold
    n_tp = int(np.sum(tp & det))
    n_det = int(np.sum(det))
    p = n_tp / n_det if n_det else 1.0
    r = n_tp / n_gt if n_gt else 1.0
    f1 = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return p, r, f1


def pr_curve(score, tp, n_gt: int):
    """Precision and recall at each distinct score, from the highest down.

    Returns:
      (precision f64[M], recall f64[M], thresholds f64[M]).
    """
    score, tp = np.asarray(score, np.float64), np.asarray(tp, bool)
    if score.size == 0:  # no candidates: no point on the curve
        return np.zeros(0), np.zeros(0), np.zeros(0)
    order = np.argsort(-score, kind="stable")
    s, t = score[order], tp[order]
    ctp = np.cumsum(t)
    last = np.r_[np.flatnonzero(s[1:] != s[:-1]), len(s) - 1]  # last index of each score
    ctp, cdet = ctp[last], last + 1
    precision = ctp / cdet
    recall = ctp / n_gt if n_gt else np.ones_like(precision)
    return precision, recall, s[last]


def average_precision(score, tp, n_gt: int) -> float:
    """AP = sum_n (R_n - R_{n-1}) P_n over the distinct scores (thesis §3.2.2.2)."""
    if len(np.asarray(score)) == 0:
        return 0.0 if n_gt else 1.0
    p, r, _ = pr_curve(score, tp, n_gt)
    return float(np.sum(np.diff(np.r_[0.0, r]) * p))


def average_precisions(rec: DetectionRecord) -> list[float]:
    """AP at each of the record's IoU thresholds (their mean is mAP)."""
    return [average_precision(rec.score, tp, rec.n_gt) for tp in rec.tp]


def mean_iou(semantic) -> float:
    """Mean over {background, broccoli} of the summed point IoU."""
    sem = np.asarray(semantic, np.float64)
    ious = np.where(sem[:, 1] > 0, sem[:, 0] / np.maximum(sem[:, 1], 1), 1.0)
    return float(np.mean(ious))


def summary(rec: DetectionRecord, *, score_threshold: float = 0.5, iou: float = 0.5) -> dict:
    """P, R, F1 (at ``iou`` and ``score_threshold``), AP@``iou``, mAP@[.5:.95], mIoU."""
    p, r, f1 = precision_recall_f1(rec.score, rec.tp_at(iou), rec.n_gt,
                                   score_threshold=score_threshold)
    aps = average_precisions(rec)
    return {"precision": p, "recall": r, "f1": f1,
            "ap50": average_precision(rec.score, rec.tp_at(iou), rec.n_gt),
            "map": float(np.mean(aps)), "miou": mean_iou(rec.semantic),
            "n_gt": rec.n_gt, "n_candidates": int(len(rec.score)),
            "n_detections": int(np.sum(np.asarray(rec.score) >= score_threshold))}
