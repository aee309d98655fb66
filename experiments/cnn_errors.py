"""Where a CNN model's instance F1 is lost: head fragments, spurious detections, missed
heads, and what bridging small gaps in the broccoli mask would change.

    python -m experiments.cnn_errors MODEL [PCD ... | --preset spain] [--close 0 2 5]

Frames: the PCDs given, or with ``--preset`` the 75 test frames of Table 4's field of
that preset (``experiments.table_4``), else the model's own held-out test frames
(``train --method cnn`` records them). Matching is ``evaluate``'s own (the thesis's IoU >= 0.5, greedy
by score, heads of >= ``--min-gt-points`` points). Each detection that is not a true positive overlaps a
head (IoU < 0.5, or a head already matched) and is a *fragment* (fewer points than the
head it overlaps most) or *oversize* (more), or overlaps none and is *spurious*; one
on a head too small to count is ignored, as ``evaluate`` does. Each unmatched head is
*partly found* (> 10 % of its points inside detections) or *not found*; the median points
of the heads of each kind are printed. ``--close R``:
components of the mask after a binary closing of R pixels (only to decide
connectivity; the detections keep the mask's own pixels), scored the same way. R = 0
is the detector as it ships. ``--threshold T ...``: score the probability map
thresholded at each T (and detections scored >= T) instead of the model's 0.5.
``--tta``: the network's probabilities averaged
with those of the frame turned 180 degrees (``CNNDetectorConfig.tta``).
``--oracle``: the frames' own broccoli points (probability 1 on every head point, 0
elsewhere) in place of the network's, through the same
instance step: the F1 a network with every pixel right would get, i.e. what the
instance step itself loses (heads that leaves split, heads that touch).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def breakdown(probs, labels, *, radius: int = 0, min_points: int = 200,
              min_gt_points: int = 200, threshold: float = 0.5,
              score_threshold: float = 0.5, scheme=None) -> dict:
    """Counts over frames of broccoli probabilities f32[H, W] (0 where no point) and
    their PCD ``label`` maps i32[H, W], read with ``scheme`` (default InstanceScheme()).
    Matching, and which detections are ignored, are ``evaluate``'s own
    (``ground_truth_overlap``, ``match_greedy``)."""
    import jax.numpy as jnp
    from scipy import ndimage

    from broccoli_jax.evaluate.metrics import match_greedy
    from broccoli_jax.segment.overlap import (
        GT_CAPACITY,
        InstanceScheme,
        ground_truth_overlap,
        iou_matrix,
    )

    scheme = InstanceScheme() if scheme is None else scheme
    c = dict(heads=0, detections=0, tp=0, fragments=0, oversize=0, spurious=0,
             partly_found=0, not_found=0, ignored=0)
    sizes = {"found": [], "partly_found": [], "not_found": []}
    four = ndimage.generate_binary_structure(2, 1)
    for prob, label in zip(probs, labels, strict=True):
        mask = prob >= threshold
        conn = ndimage.binary_closing(mask, four, iterations=radius) | mask if radius else mask
        comp = np.where(mask, ndimage.label(conn, four)[0], 0)
        ids, size = np.unique(comp[comp > 0], return_counts=True)
        score = np.array([prob[comp == i].mean() for i in ids], np.float32)
        det = (size >= min_points) & (score >= score_threshold)
        # The detections as a Detections-style table: segment k is row k - 1.
        row_of = np.zeros(comp.max() + 1, np.int32)
        row_of[ids[det]] = np.arange(1, det.sum() + 1)
        seg = jnp.asarray(row_of[comp])
        k = max(int(det.sum()), 1)
        valid = np.arange(k) < det.sum()
        iou, ignored, n_gt, gt = ground_truth_overlap(seg, jnp.asarray(valid), label,
                                                      capacity=k, scheme=scheme,
                                                      min_gt_points=min_gt_points)
        tp = np.asarray(match_greedy(iou, np.resize(score[det], k), valid))[0]  # IoU 0.5
        iou, ignored = np.asarray(iou), np.asarray(ignored) & valid
        # Overlap with every instance, counted or not: a fragment may be of a small head.
        touch = np.asarray(iou_matrix(seg, gt, pred_capacity=k, gt_capacity=GT_CAPACITY))
        gt_size = np.bincount(np.asarray(gt).ravel(), minlength=GT_CAPACITY + 1)[1:]
        seg_size = np.bincount(np.asarray(seg).ravel(), minlength=k + 1)[1:]
        kept = valid & ~ignored
        for r in np.flatnonzero(kept & ~tp):
            if touch[r].max() > 0:
                big = seg_size[r] >= gt_size[np.argmax(touch[r])]
                c["oversize" if big else "fragments"] += 1
            else:
                c["spurious"] += 1
        matched = {int(np.argmax(iou[r])) for r in np.flatnonzero(tp)}
        sizes["found"] += [int(gt_size[g]) for g in matched]
        found = np.isin(np.asarray(seg), np.flatnonzero(kept) + 1)
        for g in set(np.flatnonzero(gt_size >= max(min_gt_points, 1)).tolist()) - matched:
            gm = np.asarray(gt) == g + 1
            kind = "partly_found" if (gm & found).sum() > 0.1 * gm.sum() else "not_found"
            c[kind] += 1
            sizes[kind].append(int(gt_size[g]))
        c["heads"] += int(n_gt)
        c["tp"] += int(tp.sum())
        c["ignored"] += int(ignored.sum())
        c["detections"] += int(kept.sum())
    p = c["tp"] / max(c["detections"], 1)
    r = c["tp"] / max(c["heads"], 1)
    c.update(precision=p, recall=r, f1=2 * p * r / max(p + r, 1e-12))
    # Median points of the heads found, partly found and not found (0 if none).
    c.update({f"{k}_median_points": int(np.median(v)) if v else 0 for k, v in sizes.items()})
    return c


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("frames", nargs="*", help="PCD files (default: the model's test frames)")
    ap.add_argument("--close", type=int, nargs="+", default=[0], help="closing radii (px)")
    ap.add_argument("--min-gt-points", type=int, default=200)
    ap.add_argument("--threshold", type=float, nargs="+", default=None,
                    help="probability thresholds to score (pixel and detection score alike; "
                         "default: the model's, 0.5)")
    ap.add_argument("--tta", action="store_true",
                    help="the probabilities averaged with those of the frames turned 180 degrees")
    ap.add_argument("--preset", default=None,
                    help="instead of PCDs: the test frames of Table 4's field of this synthetic "
                         "preset (experiments.protocol: its seed, 300 frames, the 75/25 split)")
    ap.add_argument("--oracle", action="store_true",
                    help="score the ground-truth broccoli mask instead of the network's")
    args = ap.parse_args(argv)

    from broccoli_jax.cnn.infer import load_cnn, probabilities
    from broccoli_jax.io import read_pcd
    from broccoli_jax.segment.overlap import instance_map

    model = load_cnn(args.model)
    if args.preset:
        from experiments import protocol

        field = protocol.render(args.preset, 300, progress=False)
        clouds = [field[i] for i in protocol.split(len(field))[1]]
    else:
        names = args.frames or model.meta.get("test_frames") or []
        if not names:
            ap.error(f"{args.model} records no test frames: give PCD files or --preset")
        clouds = (read_pcd(name) for name in names)
    run_as = model.config.replace(tta=args.tta)
    probs, labels = [], []
    for cloud in clouds:
        if args.oracle:
            head = (np.asarray(instance_map(cloud.label)[0]) > 0) & np.asarray(cloud.valid)
            probs.append(head.astype(np.float32))
        else:
            probs.append(np.asarray(probabilities(model, cloud.xyz, config=run_as)))
        labels.append(np.asarray(cloud.label))
    cfg = model.config
    print(f"{len(labels)} frames, {'the ground-truth mask' if args.oracle else args.model}")
    print("close px  threshold  heads  dets  TP  fragments  oversize  spurious  partly found"
          "  not found      P      R     F1")
    settings = [(r, t, t) for r in args.close for t in args.threshold] if args.threshold else \
        [(r, cfg.probability_threshold, cfg.score_threshold) for r in args.close]
    for r, t, st in settings:
        c = breakdown(probs, labels, radius=r, min_points=cfg.min_points,
                      min_gt_points=args.min_gt_points, threshold=t, score_threshold=st)
        print(f"{r:8d}  {t:9.3f}  {c['heads']:5d}  {c['detections']:4d}  {c['tp']:3d}  "
              f"{c['fragments']:9d}  {c['oversize']:8d}  {c['spurious']:8d}  "
              f"{c['partly_found']:12d}  "
              f"{c['not_found']:9d}  {c['precision']:.3f}  {c['recall']:.3f}  {c['f1']:.3f}")
        sizes = [c[f"{k}_median_points"] for k in ("found", "partly_found", "not_found")]
        print("          median points of the heads found / partly found / not found: "
              "{} / {} / {}".format(*sizes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
