"""Stage: evaluation (the thesis's detection metrics, compiled batch evaluation) and
timing."""

from broccoli_jax.evaluate.detection import (
    CandidateSet,
    candidate_set,
    evaluate_frame,
    evaluate_frames,
    frames_program,
    score_candidates_set,
)
from broccoli_jax.evaluate.metrics import (
    IOU_THRESHOLDS,
    DetectionRecord,
    average_precision,
    average_precisions,
    match_greedy,
    mean_iou,
    pr_curve,
    precision_recall_f1,
    semantic_counts,
    summary,
)

__all__ = [
    "IOU_THRESHOLDS", "CandidateSet", "DetectionRecord", "average_precision",
    "average_precisions", "candidate_set",
    "evaluate_frame", "evaluate_frames", "frames_program", "match_greedy", "mean_iou", "pr_curve",
    "precision_recall_f1", "score_candidates_set", "semantic_counts", "summary",
]
