"""Point-set overlap between two labellings of one grid (thesis eq. 3.8), and the
ground-truth instance maps it is measured against.

Both labellings are fixed-capacity: predicted segments 1..K (as a Segments table
numbers them) and ground-truth instances compacted to 1..G.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

__all__ = ["InstanceScheme", "MOSD", "GT_CAPACITY", "instance_map", "overlap_counts", "iou_matrix",
           "ground_truth_overlap"]


@dataclasses.dataclass(frozen=True)
class InstanceScheme:
    """Which values of a PCD ``label`` field are instances, and of what.

    A point belongs to instance ``label // divisor`` when ``label >= first``, else to
    the background. Synthetic fields: ``first=1, divisor=1`` (label k = head k).
    mOSD: ``first=20, divisor=10`` (20-29 are parts of object 1, 1-9 the table).
    """

    first: int = 1
    divisor: int = 1

    def __post_init__(self):
        if self.first < 1 or self.divisor < 1:
            raise ValueError(f"first and divisor must be >= 1, got {self.first}, {self.divisor}")


MOSD = InstanceScheme(first=20, divisor=10)
GT_CAPACITY = 64  # ground-truth instances per frame the detector stages compare against


def instance_map(label, *, scheme: InstanceScheme = InstanceScheme(),
                 capacity: int = GT_CAPACITY):
    """Compacts ground-truth instances to 1..G in increasing id order.

    Args:
      label: i32[H, W] raw label field.
      scheme: which values are instances.
      capacity: static G; instances beyond it are dropped (counted in the result).

    Returns:
      (gt i32[H, W] with 0 = background and 1..G, ids i32[G] raw instance id per
      slot (-1 unused), dropped i32).
    """
    label = jnp.asarray(label, jnp.int32)
    none = jnp.iinfo(jnp.int32).max  # background sorts after every instance id
    inst = jnp.where(label >= scheme.first, label // scheme.divisor, none)
    ids = jnp.unique(inst.ravel(), size=capacity, fill_value=none)
    slot = jnp.clip(jnp.searchsorted(ids, inst), 0, capacity - 1)
    hit = (inst != none) & (ids[slot] == inst)
    gt = jnp.where(hit, slot + 1, 0).astype(jnp.int32)
    srt = jnp.sort(inst.ravel())
    total = jnp.sum((srt != none) & jnp.concatenate([jnp.ones(1, bool), srt[1:] != srt[:-1]]))
    return gt, jnp.where(ids == none, -1, ids), jnp.maximum(total - capacity, 0).astype(jnp.int32)


def overlap_counts(pred, gt, *, pred_capacity: int, gt_capacity: int):
    """Points shared by every (segment, instance) pair, and the size of each.

    Args:
      pred: i32[H, W] segments 0 (none), 1..K.
      gt: i32[H, W] instances 0 (background), 1..G.

    Returns:
      (inter i32[K, G], pred_size i32[K], gt_size i32[G]).
    """
    k1, g1 = pred_capacity + 1, gt_capacity + 1
    p = jnp.clip(jnp.asarray(pred, jnp.int32).ravel(), 0, pred_capacity)
    g = jnp.clip(jnp.asarray(gt, jnp.int32).ravel(), 0, gt_capacity)
    joint = jnp.zeros(k1 * g1, jnp.int32).at[p * g1 + g].add(1).reshape(k1, g1)
    return joint[1:, 1:], joint[1:].sum(1), joint[:, 1:].sum(0)


def iou_matrix(pred, gt, *, pred_capacity: int, gt_capacity: int):
    """IoU = |P n G| / |P u G| (thesis eq. 3.8) for every pair: f32[K, G] (0 for empty)."""
    inter, ps, gs = overlap_counts(pred, gt, pred_capacity=pred_capacity,
                                   gt_capacity=gt_capacity)
    union = ps[:, None] + gs[None, :] - inter
    return jnp.where(union > 0, inter / jnp.maximum(union, 1), 0.0).astype(jnp.float32)


def ground_truth_overlap(segments, valid, label, *, capacity: int,
                         scheme: InstanceScheme = InstanceScheme(), min_gt_points: int = 1):
    """IoU of one frame's candidate segments with its counted ground-truth instances.

    Instances with fewer than ``min_gt_points`` visible points are not counted, and a
    candidate that best overlaps one of them (IoU >= 0.5) is ignored: neither a true
    nor a false positive.

    Returns:
      (iou f32[K, G] zero for uncounted instances, ignored bool[K], n_gt i32,
      gt i32[H, W] compact instance map).
    """
    gt, _, _ = instance_map(label, scheme=scheme, capacity=GT_CAPACITY)
    gt_size = jnp.zeros(GT_CAPACITY + 1, jnp.int32).at[gt.ravel()].add(1)[1:]
    counted = gt_size >= min_gt_points
    iou = iou_matrix(segments, gt, pred_capacity=capacity, gt_capacity=GT_CAPACITY)
    best = jnp.argmax(iou, axis=1)
    ignored = valid & ~counted[best] & (jnp.max(iou, axis=1) >= 0.5)
    n_gt = jnp.sum(counted & (gt_size > 0)).astype(jnp.int32)
    return jnp.where(counted[None], iou, 0.0), ignored, n_gt, gt
