"""Where a CNN model's instance F1 is lost: head fragments, spurious detections, missed
heads, and what bridging small gaps in the broccoli mask would change.

    .venv/bin/python scripts/cnn_errors.py MODEL [PCD ...] [--close 0 2 5]

Frames: the PCDs given, else the model's own held-out test frames (``train --method
cnn`` records them). Matching is the thesis's (IoU >= 0.5, greedy by score, heads of
>= ``--min-gt-points`` points). Each detection that is not a true positive overlaps a
head (IoU < 0.5, or a head already matched) and is a *fragment* (fewer points than the
head it overlaps most) or *oversize* (more), or overlaps none and is *spurious*; one
on a head too small to count is ignored, as ``evaluate`` does. Each unmatched head is
*partly found* (> 10 % of its points inside detections) or *not found*. ``--close R``:
components of the mask after a binary closing of R pixels (only to decide
connectivity; the detections keep the mask's own pixels), scored the same way. R = 0
is the detector as it ships.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def breakdown(probs, truths, *, radius: int = 0, min_points: int = 200,
              min_gt_points: int = 200, threshold: float = 0.5,
              score_threshold: float = 0.5) -> dict:
    """Counts over frames of broccoli probabilities f32[H, W] (0 where no point) and
    instance maps i32[H, W] (0 = none)."""
    from scipy import ndimage

    c = dict(heads=0, detections=0, tp=0, fragments=0, oversize=0, spurious=0,
             partly_found=0, not_found=0, ignored=0)
    four = ndimage.generate_binary_structure(2, 1)
    for prob, gt in zip(probs, truths, strict=True):
        mask = prob >= threshold
        conn = ndimage.binary_closing(mask, four, iterations=radius) | mask if radius else mask
        lab = np.where(mask, ndimage.label(conn, four)[0], 0)
        ids, size = np.unique(lab[lab > 0], return_counts=True)
        dets = [(float(prob[lab == k].mean()), k) for k in ids[size >= min_points]]
        dets = sorted(d for d in dets if d[0] >= score_threshold)[::-1]
        gids, gsize = np.unique(gt[gt > 0], return_counts=True)
        heads = set(gids[gsize >= min_gt_points].tolist())
        matched: set = set()
        kept = []
        for _, k in dets:
            m = lab == k
            ious = {g: (m & (gt == g)).sum() / (m | (gt == g)).sum()
                    for g in np.unique(gt[m]) if g > 0}
            top = max(ious, key=ious.get) if ious else None
            if top is not None and top not in heads and ious[top] >= 0.5:
                c["ignored"] += 1  # on a head too small to count, as the evaluation does
                continue
            kept.append(k)
            free = {g: v for g, v in ious.items() if g not in matched}
            best = max(free, key=free.get) if free else None
            if best is not None and free[best] >= 0.5 and best in heads:
                matched.add(best)
                c["tp"] += 1
            elif ious:
                # a piece of the head it overlaps most, or a component spilling past it
                c["fragments" if m.sum() < (gt == top).sum() else "oversize"] += 1
            else:
                c["spurious"] += 1
        found = np.isin(lab, kept)
        for g in heads - matched:
            gm = gt == g
            c["partly_found" if (gm & found).sum() > 0.1 * gm.sum() else "not_found"] += 1
        c["heads"] += len(heads)
        c["detections"] += len(kept)
    p = c["tp"] / max(c["detections"], 1)
    r = c["tp"] / max(c["heads"], 1)
    c.update(precision=p, recall=r, f1=2 * p * r / max(p + r, 1e-12))
    return c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("frames", nargs="*", help="PCD files (default: the model's test frames)")
    ap.add_argument("--close", type=int, nargs="+", default=[0], help="closing radii (px)")
    ap.add_argument("--min-gt-points", type=int, default=200)
    args = ap.parse_args(argv)

    import jax.numpy as jnp

    from broccoli_jax.cnn.infer import load_cnn, probabilities
    from broccoli_jax.io import read_pcd
    from broccoli_jax.segment.overlap import InstanceScheme, instance_map

    model = load_cnn(args.model)
    names = args.frames or model.meta.get("test_frames") or []
    if not names:
        ap.error(f"{args.model} records no test frames: give PCD files")
    probs, truths = [], []
    for name in names:
        cloud = read_pcd(name)
        probs.append(np.asarray(probabilities(model, cloud.xyz)))
        truths.append(np.asarray(instance_map(jnp.asarray(cloud.label),
                                              scheme=InstanceScheme())[0]))
    cfg = model.config
    print(f"{len(names)} frames, {args.model}")
    print("close px  heads  dets  TP  fragments  oversize  spurious  partly found  not found"
          "      P      R     F1")
    for r in args.close:
        c = breakdown(probs, truths, radius=r, min_points=cfg.min_points,
                      min_gt_points=args.min_gt_points,
                      threshold=cfg.probability_threshold,
                      score_threshold=cfg.score_threshold)
        print(f"{r:8d}  {c['heads']:5d}  {c['detections']:4d}  {c['tp']:3d}  "
              f"{c['fragments']:9d}  {c['oversize']:8d}  {c['spurious']:8d}  "
              f"{c['partly_found']:12d}  "
              f"{c['not_found']:9d}  {c['precision']:.3f}  {c['recall']:.3f}  {c['f1']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
