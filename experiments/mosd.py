"""The one real-sensor check: the same pipeline trained on the mOSD learn frames and
tested on the mOSD test frames (../shared/data/mosd; objects as instances, label // 10
for labels >= 20), reported beside the synthetic results.

    python -m experiments.mosd [--data ../shared/data/mosd] [--methods ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import protocol, report

DATA = protocol.ROOT.parent / "shared" / "data" / "mosd"
FILTER_RADIUS = 1.2  # m: keeps the table and the objects (0.6-0.9 m), drops the room


def mosd_config(method: str, *, support_plane: float | None = None):
    """The detector with PCL's reference clustering distances (FEC 1 cm, OES 5 cm), the
    ones the kernels are checked with on these frames: the 7 mm tuned for the synthetic
    Kinect v2 fields splits objects at Kinect v1's coarser depth steps. With
    ``support_plane`` (metres), the table plane is removed first (past the thesis)."""
    from broccoli_jax.detect import DetectorConfig
    from broccoli_jax.segment import ClusterConfig

    base = DetectorConfig().with_method(method).cluster
    cluster = ClusterConfig(method=method, angle_deg=base.angle_deg, curvature=base.curvature,
                            capacity=base.capacity)
    return DetectorConfig.thesis(FILTER_RADIUS, support_plane=support_plane, cluster=cluster)


def cnn_result(sets, *, minutes: float, width: int = 8, out: Path, progress: bool = True,
               support_plane: float | None = None):
    """The chapter-4 CNN trained on the learn frames (25 % of them for validation) for
    ``minutes``, tested on the test frames: (CNNModel, DetectionRecord). With 15
    training frames an epoch is 4 steps, so early stopping waits 200 epochs: the time
    budget decides."""
    import jax

    from broccoli_jax.cnn import (
        CNNConfig,
        CNNDetectorConfig,
        TrainConfig,
        load_cnn,
        prepare,
        save_cnn,
        split_indices,
        train_cnn,
    )
    from broccoli_jax.evaluate import evaluate_frames
    from broccoli_jax.segment.overlap import MOSD

    config = CNNDetectorConfig(cnn=CNNConfig(width=width), filter_radius=FILTER_RADIUS,
                               support_plane=support_plane)
    tc = TrainConfig(learning_rate=1e-3, crop=256, minutes=minutes, patience=200)
    # Named, as table_4's models are, by every setting that changes the model.
    digest = protocol.cnn_cache_digest(config, tc, sets["learn"], frames=len(sets["learn"]))
    path = protocol.cache_dir(out) / f"cnn_mosd_{len(sets['learn'])}_w{width}_{digest}.npz"
    if path.is_file():
        model = load_cnn(path)
    else:
        data = prepare(sets["learn"], config=config, scheme=MOSD)
        fit, val, _ = split_indices(len(data), seed=protocol.SPLIT_SEED, test=0.0)
        model, _ = train_cnn(jax.random.key(0), data.take(fit), data.take(val), config=config,
                             tc=tc, checkpoint_dir=path.with_suffix(".ckpt"), progress=progress,
                             source="mOSD learn")
        save_cnn(path, model)
    rec = evaluate_frames(sets["test"], model, config=config, scheme=MOSD, batch=2,
                          min_gt_points=protocol.MIN_GT_POINTS)
    return model, rec


def run(data: Path, methods, out: Path, *, learn: int | None = None, test: int | None = None,
        progress: bool = True, cnn_minutes: float = 0.0,
        support_plane: float | None = None) -> dict:
    from broccoli_jax.evaluate import average_precisions, precision_recall_f1, score_candidates_set
    from broccoli_jax.io import iter_frames
    from broccoli_jax.segment.overlap import MOSD

    if not (data / "learn").is_dir() or not (data / "test").is_dir():
        raise SystemExit(f"{data}: no learn/ and test/ folders of mOSD frames (they are in "
                         "../shared/data/mosd on the project's machines)")
    sets = {}
    for part, n in (("learn", learn), ("test", test)):
        frames = [c for _, c in iter_frames(data / part)]
        sets[part] = frames[:n] if n else frames
    results, rows = {}, []
    for method in methods:
        C, gamma = protocol.hyperparameters(method)
        config = mosd_config(method, support_plane=support_plane)
        cs = {p: protocol.candidates_for(f"mosd-{p}", f, config, scheme=MOSD, cache=None,
                                       progress=progress) for p, f in sets.items()}
        model = protocol.fit(cs["learn"], C=C, gamma=gamma)
        rec = score_candidates_set(cs["test"], model)
        p, r, f1 = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
        aps = average_precisions(rec)
        test = cs["test"]
        # The recall a perfect classifier would reach: objects some candidate covers.
        reach = float((test.iou >= 0.5).any(1).sum() / max(int(test.n_gt.sum()), 1))
        results[method] = {"precision": p, "recall": r, "f1": f1, "ap50": aps[0],
                           "map": sum(aps) / 10, "n_gt": rec.n_gt, "reachable_recall": reach,
                           "candidates_per_frame": float((test.valid & ~test.ignored).sum()
                                                         / len(test.n_gt)),
                           "n_train_segments": model.meta["n_train"],
                           "n_train_positive": model.meta["n_positive"]}
        rows.append([method.upper(), report.pct(p), report.pct(r), report.pct(f1),
                     report.pct(aps[0]), report.pct(sum(aps) / 10), rec.n_gt,
                     report.pct(reach)])
        report.log(f"mosd {method}: P {p:.3f} R {r:.3f} F1 {f1:.3f} AP50 {aps[0]:.3f}")
    if cnn_minutes > 0:
        model, rec = cnn_result(sets, minutes=cnn_minutes, out=out, progress=progress,
                                support_plane=support_plane)
        p, r, f1 = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
        aps = average_precisions(rec)
        sem = rec.semantic
        iou = float(sem[1, 0] / max(sem[1, 1], 1))
        m = model.meta
        results["cnn"] = {"precision": p, "recall": r, "f1": f1, "ap50": aps[0],
                          "map": sum(aps) / 10, "n_gt": rec.n_gt, "object_iou": iou,
                          "epochs": m["epochs_run"], "seconds": m["seconds"]}
        rows.append([f"CNN (width {m['detector_config']['cnn']['width']}, {m['epochs_run']} "
                     f"epochs, {m['seconds'] / 60:.0f} min)", report.pct(p), report.pct(r),
                     report.pct(f1), report.pct(aps[0]), report.pct(sum(aps) / 10), rec.n_gt,
                     ""])
        report.log(f"mosd cnn: P {p:.3f} R {r:.3f} F1 {f1:.3f} AP50 {aps[0]:.3f} "
                   f"object IoU {iou:.3f}")
    plane = "" if support_plane is None else (
        f"; the table plane removed (points within {support_plane * 100:g} cm above the "
        "frame's dominant plane and all beyond it: `DetectorConfig(support_plane=...)`, "
        "past the thesis)")
    text = report.header("Real Kinect frames: mOSD learn -> test"
                         + ("" if support_plane is None else ", table plane removed"))
    text += (f"\nTrained on {len(sets['learn'])} mOSD learn frames, tested on "
             f"{len(sets['test'])} test frames (640x480, Kinect v1); objects (label // 10 for "
             f"labels >= 20) are the instances, the table is background; sphere filter "
             f"{FILTER_RADIUS} m{plane}; PCL's clustering distances (FEC 1 cm, OES 5 cm); objects "
             f"of >= {protocol.MIN_GT_POINTS} points; C and gamma as for the synthetic "
             "fields.\n\n")
    text += report.md_table(["method", "P", "R", "F1", "AP@0.5", "mAP@[.5:.95]", "objects",
                             "reachable R"], rows)
    text += ("\nReachable R: the share of the test objects that some candidate segment "
             "overlaps by IoU >= 0.5, the recall a perfect classifier would reach.\n")
    if "cnn" in results:
        text += (f"\nCNN: the chapter-4 network trained on the learn frames (25 % of them "
                 f"for validation; same sphere filter; Adam 1e-3, 256 px crops, augmented; "
                 f"early stopping after 200 epochs without progress) "
                 f"for {cnn_minutes:g} min on this CPU; object-class point IoU "
                 f"{report.pct(results['cnn']['object_iou'])} %.\n")
    report.publish(out, "mosd" if support_plane is None else "mosd_plane", text, results)
    return results


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--methods", nargs="+", default=list(protocol.METHODS))
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--learn", type=int, default=None, help="use the first N learn frames")
    ap.add_argument("--test", type=int, default=None, help="use the first N test frames")
    ap.add_argument("--cnn-minutes", type=float, default=0.0,
                    help="also train the chapter-4 CNN on the learn frames for this long")
    ap.add_argument("--support-plane", type=float, default=None, metavar="MARGIN",
                    help="remove the table plane first (points within MARGIN metres above "
                    "it and all beyond it; past the thesis): writes mosd_plane.*")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    run(args.data, args.methods, args.out, learn=args.learn, test=args.test,
        progress=not args.quiet, cnn_minutes=args.cnn_minutes, support_plane=args.support_plane)
    return 0


if __name__ == "__main__":
    sys.exit(main())
