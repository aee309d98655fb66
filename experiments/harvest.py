"""Harvest grading and the field map on synthetic sequences (past the thesis): each
tracked head's diameter over its whole track against the ground truth, its grade
(immature < 10 cm, harvestable 10-15 cm, oversized > 15 cm), the yield per grade,
and every head placed along the row.

The shipped OES model (trained on the development fields, seed 1000) detects; the
tracker follows (TrackerConfig defaults, the preset's field velocity). A track is
matched to the head its reported boxes overlap most often (IoU >= 0.5); its size is
the median of the diameters of the detections that confirmed it: their extent along
the sensor's x (default) or, with ``--diameter hull``, Kusumam's convex-hull diameter.
The calibration is a constant offset, or with ``--fit-scale`` a least-squares line.
Variants write ``harvest_hull.md``, ``harvest_line.md`` (...) beside ``harvest.md``.

    python -m experiments.harvest [--frames 150] [--presets uk1 spain]
        [--diameter bbox|hull] [--fit-scale]
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from experiments import protocol, report

DEV_SEED = 1000
SIZE_TEXT = {"bbox": "the extent along the sensor's x",
             "hull": "twice the mean distance to the convex hull's centroid (Kusumam)"}
CAL_TEXT = {False: "the offset b = median(true - measured)",
            True: "the least-squares line true = a measured + b"}


def track_preset(preset: str, frames: int, *, seed: int, progress: bool, size: str = "bbox"):
    """(rows as in tracks.jsonl, per-frame [(TrackFrame, FrameTruth)], field, config)."""
    import jax

    from broccoli_jax.detect import default_model, detector_config_for
    from broccoli_jax.evaluate.tracking import frame_truth
    from broccoli_jax.synth import iter_sequence, make_field
    from broccoli_jax.synth.presets import get_preset
    from broccoli_jax.track import track_frames

    key = jax.random.key(seed)
    field = make_field(key, get_preset(preset), frames=frames)
    clouds = list(iter_sequence(key, preset, field=field, progress=progress))
    model, _ = default_model("oes", features="vfh")
    det_cfg = detector_config_for(preset, method="oes")
    cfg = protocol.tracker_config(preset)
    rows, per_frame = [], []
    for i, (fr, _) in enumerate(track_frames(jax.random.key(0), clouds, model,
                                             detector_config=det_cfg, config=cfg,
                                             size=size)):
        rows.extend(fr.rows(f"{i:06d}"))
        per_frame.append((fr, frame_truth(np.asarray(clouds[i].label),
                                          min_gt_points=protocol.MIN_GT_POINTS)))
    return rows, per_frame, field, cfg


def match_tracks(per_frame) -> dict[int, int]:
    """{track id: head id} by the most frequent IoU >= 0.5 match of its reported boxes."""
    from broccoli_jax.evaluate.tracking import match_boxes

    votes: dict[int, Counter] = {}
    for fr, truth in per_frame:
        rep = np.flatnonzero(np.asarray(fr.reported))
        _, _, _, pairs = match_boxes(np.asarray(fr.box)[rep], truth)
        for p, g in pairs:
            votes.setdefault(int(fr.id[rep[p]]), Counter())[int(truth.ids[g])] += 1
    return {t: c.most_common(1)[0][0] for t, c in votes.items()}


def size_pairs(rows, match, truth):
    """(measured, true) diameters of every confirming detection of a matched track."""
    pairs = [(r["diameter_m"], truth[match[r["track_id"]]]["diameter"]) for r in rows
             if r["diameter_m"] is not None and r["track_id"] in match]
    return np.asarray(pairs, np.float64).reshape(-1, 2)


def calibration(preset: str, frames: int, *, progress: bool, size: str = "bbox",
                fit_scale: bool = False) -> tuple[float, float]:
    """The size line fitted on the preset's development field (seed 1000, the one the
    shipped model was trained on), never on the fields scored."""
    from broccoli_jax.track.harvest import fit_size_calibration

    rows, per_frame, field, _ = track_preset(preset, frames, seed=DEV_SEED, progress=progress,
                                             size=size)
    truth = {h["id"]: h for h in field.head_table()}
    pairs = size_pairs(rows, match_tracks(per_frame), truth)
    return fit_size_calibration(pairs[:, 0], pairs[:, 1], fit_scale=fit_scale)


def run_preset(preset: str, frames: int, *, calib, progress: bool, size: str = "bbox") -> dict:
    from broccoli_jax.track.harvest import GRADES, grade, harvest_table, yield_counts

    rows, per_frame, field, cfg = track_preset(preset, frames, seed=protocol.SEEDS[preset],
                                               progress=progress, size=size)
    names = [f"{i:06d}" for i in range(frames)]
    truth = {h["id"]: h for h in field.head_table()}
    seen = set()
    for _, t in per_frame:
        seen |= {int(i) for i in t.ids[t.counted]}
    match = match_tracks(per_frame)
    true_yield = Counter(grade(truth[g]["diameter"]) for g in seen)
    out = {"tracks": None, "heads_seen": len(seen), "seen": sorted(seen), "truth": truth,
           "true_yield": {g: true_yield.get(g, 0) for g in GRADES}, "calibration": calib}
    frame_pairs = size_pairs(rows, match, truth)
    for name, cal in (("raw", (1.0, 0.0)), ("calibrated", calib)):
        heads = harvest_table(rows, frames=names, travel_m=field.camera_y[:frames],
                              min_frames=cfg.min_hits, calibration=cal,
                              tilt_deg=field.preset.tilt_deg)
        track_err, conf, pos_err = [], np.zeros((3, 3), int), []
        for h in heads:
            g = match.get(h.track_id)
            if g is None or not np.isfinite(h.diameter_m):
                continue
            true_d = truth[g]["diameter"]
            track_err.append(h.diameter_m - true_d)
            conf[GRADES.index(grade(true_d)), GRADES.index(h.grade)] += 1
            pos_err.append(np.hypot(h.field_x_m - truth[g]["x"], h.field_y_m - truth[g]["y"]))
        frame_err = cal[0] * frame_pairs[:, 0] + cal[1] - frame_pairs[:, 1]
        # one frame against the whole track, head by head: the mean over each
        # graded track of its single detections' absolute errors
        per_track = [np.mean(np.abs(cal[0] * np.array(d) + cal[1] - truth[match[h.track_id]][
            "diameter"])) for h in heads if h.track_id in match
            for d in [[r["diameter_m"] for r in rows if r["track_id"] == h.track_id
                       and r["diameter_m"] is not None]] if d]
        track_err = np.asarray(track_err)
        out["tracks"] = len(heads)
        out[name] = {
            "heads": heads, "yield": yield_counts(heads),
            "track_mae_cm": 100 * float(np.mean(np.abs(track_err))),
            "track_bias_cm": 100 * float(np.mean(track_err)),
            "frame_mae_cm": 100 * float(np.mean(per_track)),
            "frame_bias_cm": 100 * float(np.mean(frame_err)),
            "graded": int(conf.sum()), "grade_accuracy": float(np.trace(conf) / max(conf.sum(), 1)),
            "confusion": conf.tolist(), "position_error_cm": 100 * float(np.median(pos_err))}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--presets", nargs="+", default=["uk1", "spain"])
    ap.add_argument("--diameter", choices=["bbox", "hull"], default="bbox",
                    help="a detection's size: x extent (bbox) or convex-hull diameter")
    ap.add_argument("--fit-scale", action="store_true",
                    help="calibrate with a fitted line (scale and offset), not an offset")
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    import matplotlib.pyplot as plt

    from broccoli_jax.plot.harvest import plot_field_map
    from broccoli_jax.track.harvest import GRADES, write_field_map_csv

    progress = not args.quiet
    res = {}
    stem = "harvest" + ("_hull" if args.diameter == "hull" else "") + (
        "_line" if args.fit_scale else "")
    for p in args.presets:
        cal = calibration(p, args.frames, progress=progress, size=args.diameter,
                          fit_scale=args.fit_scale)
        res[p] = run_preset(p, args.frames, calib=cal, progress=progress, size=args.diameter)
    fig, axes = plt.subplots(1, len(args.presets), figsize=(4.2 * len(args.presets), 8),
                             squeeze=False)
    for ax, p in zip(axes[0], args.presets, strict=True):
        r = res[p]
        plot_field_map(r["calibrated"]["heads"], ax=ax, title=f"{p}: {r['tracks']} tracks, "
                       f"{r['heads_seen']} heads")
        tx = [r["truth"][g]["x"] for g in r["seen"]]
        ty = [r["truth"][g]["y"] for g in r["seen"]]
        ax.scatter(tx, ty, s=12, marker="x", color="black", lw=0.8, label="true heads")
        ax.legend(fontsize=7, loc="upper right", markerscale=0.5)
        write_field_map_csv(args.out / f"{stem}_{p}.csv", r["calibrated"]["heads"])
    report.save_figure(fig, args.out, f"{stem}.png", dpi=110)

    text = report.header("Harvest grading and field map")
    text += (f"\nShipped OES model, TrackerConfig defaults (capacity {protocol.CAPACITY}), "
             f"first {args.frames} frames of each preset (seeds {protocol.SEEDS}). Sizes: "
             f"{SIZE_TEXT[args.diameter]} of each confirming detection; a track's size "
             "is their median; single frame: each of those detections on its own (the "
             "absolute error per track, then the mean over tracks, as for the track's size; "
             f"the bias over all detections). Calibrated: {CAL_TEXT[args.fit_scale]} over "
             "the confirming detections on the same preset's development "
             f"field (seed {DEV_SEED}, the first {args.frames} frames), then applied "
             "unchanged. Heads of "
             f">= {protocol.MIN_GT_POINTS} points on some frame are counted as seen.\n\n")
    rows = []
    for p in args.presets:
        r = res[p]
        a, b = r["calibration"]
        fitted = f" (a {a:.2f}, b {100 * b:+.1f} cm)" if args.fit_scale else f" (b {100 * b:+.1f} cm)"
        for name in ("raw", "calibrated"):
            c = r[name]
            rows.append([p, name + ("" if name == "raw" else fitted), f"{r['tracks']} / {r['heads_seen']}",
                         f"{c['track_mae_cm']:.2f} ({c['track_bias_cm']:+.2f})",
                         f"{c['frame_mae_cm']:.2f} ({c['frame_bias_cm']:+.2f})",
                         f"{100 * c['grade_accuracy']:.1f} ({c['graded']})",
                         " / ".join(f"{c['yield'][g]}" for g in GRADES),
                         " / ".join(f"{r['true_yield'][g]}" for g in GRADES),
                         f"{c['position_error_cm']:.1f}"])
    text += report.md_table(["preset", "sizes", "tracks / heads", "size MAE, track (cm; bias)",
                             "size MAE, single frame (cm; bias)", "grade accuracy % (n)",
                             "yield immature / harvestable / oversized",
                             "true (seen heads)", "map position error (cm, median)"], rows)
    for p in args.presets:
        text += (f"\nGrade confusion, {p}, calibrated (rows: true grade; columns: graded):\n\n")
        text += report.md_table(["true \\ graded", *GRADES],
                                [[g, *row] for g, row in
                                 zip(GRADES, res[p]["calibrated"]["confusion"], strict=True)])
    text += (f"\nFigure: {stem}.png (tracked heads by calibrated grade; x: the true heads). "
             f"CSV: {stem}_*.csv.\n")
    out = {p: {"tracks": r["tracks"], "heads_seen": r["heads_seen"],
               "true_yield": r["true_yield"], "calibration": r["calibration"],
               **{n: {k: v for k, v in r[n].items() if k != "heads"}
                  for n in ("raw", "calibrated")}} for p, r in res.items()}
    report.publish(args.out, stem, text, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
