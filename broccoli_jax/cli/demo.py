"""``broccoli-jax demo``: the quick start on the embedded synthetic data, every stage once."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import _table, positive_int
from broccoli_jax.cli.data import _frame_stats


def cmd_demo(args) -> int:
    """Renders a short field, writes and re-reads it, summarises it, draws a frame. The
    outputs go to ``--out`` as one run (``io.outputs.OutputFolder``): an earlier demo's
    files there are replaced, a user's own files kept, and an interrupt leaves none."""
    from broccoli_jax.io.outputs import OutputFolder
    from broccoli_jax.synth import get_preset

    out = Path(args.out)
    preset = get_preset(args.preset)
    print(f"broccoli-jax demo: {args.frames} frames of the synthetic '{preset.name}' field "
          f"({preset.variety}, {preset.fps} fps, {preset.overlap:.0%} overlap), seed {args.seed}")
    folder = OutputFolder(out, flag=None)
    with folder as work:
        _demo_run(args, preset, work, out)
    if folder.replaced:
        print(f"replaced the {len(folder.replaced)} outputs of an earlier demo in {out}")
    return 0


def _demo_run(args, preset, work: Path, out: Path) -> None:
    """The demo's body: it writes into ``work`` and names the files by ``out``, where
    they will be once it finishes."""
    from broccoli_jax.io import iter_frames
    from broccoli_jax.plot import save_frame_png
    from broccoli_jax.synth import write_sequence

    t0 = time.perf_counter()
    seq = write_sequence(work / "frames", args.seed, preset, frames=args.frames,
                         progress=not args.quiet)
    t_render = time.perf_counter() - t0
    rows, clouds = [], []
    t0 = time.perf_counter()
    for path, cloud in iter_frames(seq):
        clouds.append(cloud)
        rows.append({"frame": path.stem, **_frame_stats(cloud)})
    t_read = time.perf_counter() - t0
    features = "points" if args.classifier == "points" else "vfh"
    t_detect, dets, scores = _demo_detect(clouds, rows, preset.name, realtime=args.realtime,
                                          features=features)
    print()
    step = max(1, len(rows) // 8)
    print(_table(rows[::step], title=f"one frame in {step}, read back from {out / 'frames'}"))
    meta = json.loads((seq / "scene.json").read_text())
    seen = sorted({int(i) for c in clouds for i in np.unique(np.asarray(c.label)) if i > 0})
    print()
    print(_table([
        {"stage": "synth + write PCD", "total s": t_render, "per frame ms":
         1e3 * t_render / len(rows)},
        {"stage": "read PCD", "total s": t_read, "per frame ms": 1e3 * t_read / len(rows)},
        {"stage": "detect (OES + " + ("point classifier" if features == "points" else "SVM")
         + (", real-time)" if args.realtime else ")"),
         "total s": t_detect,
         "per frame ms": 1e3 * t_detect / len(rows)},
    ], title="stages (the first frame includes JIT compilation)"))
    print(f"\n{len(seen)} distinct heads seen (ids {seen[:12]}{' ...' if len(seen) > 12 else ''}) "
          f"of {len(meta['heads'])} in the field")
    best = int(np.argmax([r["head px"] for r in rows]))
    png = save_frame_png(clouds[best], work / "frame.png",
                         title=f"synthetic {preset.name}, {rows[best]['frame']}")
    print(f"picture of the frame with most head pixels: {out / Path(png).name}")
    from broccoli_jax.plot import save_stages_png

    png = save_stages_png(clouds[best], work / "stages.png",
                          title=f"chapter-3 stages, synthetic {preset.name}, {rows[best]['frame']}")
    print(f"its normals, curvature, edges and four clusterings: {out / Path(png).name}")
    from broccoli_jax.plot import save_detections_png

    png = save_detections_png(clouds[best], dets[best], work / "detections.png",
                              label=clouds[best].label,
                              title=f"default OES detector, {rows[best]['frame']} (green: on a "
                                    "head, red: off, yellow: missed head points)")
    print(f"its detections: {out / Path(png).name}")
    kind = ("OES real-time" if args.realtime else "OES") + \
        (" point classifier" if features == "points" else "")
    print(f"\ndefault {kind} model on these {len(rows)} frames (heads of >= 200 points, IoU 0.5, "
          f"score 0.5): precision {scores['precision']:.3f}, recall {scores['recall']:.3f}, "
          f"F1 {scores['f1']:.3f}, AP@0.5 {scores['ap50']:.3f} over {scores['n_gt']} heads")
    _demo_track(clouds, preset, work, out, seed=args.seed, realtime=args.realtime,
                features=features, travel_m=np.asarray(meta["camera_y_m"][:len(clouds)], np.float64))


def _demo_detector(preset, *, realtime: bool, features: str):
    """The shipped OES detector (``realtime``, ``features`` as ``default_model``'s): the
    SVM with its sphere filter set for ``preset`` (``detector_config_for``), the point
    classifier with the config it was trained with (the soil filter: nothing to set)."""
    from broccoli_jax.cnn.detector import default_detector
    from broccoli_jax.detect import detector_config_for

    detector = default_detector("oes", realtime=realtime, features=features)
    if features == "points":
        return detector
    config = detector_config_for(preset, method="oes")
    return dataclasses.replace(detector, config=config.realtime() if realtime else config)


def demo_tracking(clouds, preset, *, seed: int, realtime: bool = False, features: str = "vfh"):
    """The demo's tracking of ``clouds`` (frames of the synth Preset ``preset``): the
    default OES detector (``realtime``: the real-time one; ``features="points"``: the
    point classifier), its filter set for the preset, on every frame, then the
    particle filter in one compiled scan keyed by ``seed`` (``track.track_sequence``).
    Returns (TrackFrame [F, T, ...] on the host, the detector's measurements [F, ...],
    the TrackerConfig, seconds the run took with its compilation)."""
    import jax

    from broccoli_jax.track import TrackerConfig, field_velocity_px, track_sequence

    detector = _demo_detector(preset, realtime=realtime, features=features)
    tc = TrackerConfig(capacity=16, velocity=field_velocity_px(preset))
    t0 = time.perf_counter()
    frames, meas = track_sequence(jax.random.key(seed), clouds, detector, tc)
    return frames, meas, tc, time.perf_counter() - t0


def _demo_track(clouds, preset, work: Path, out: Path, *, seed: int, travel_m,
                realtime: bool = False, features: str = "vfh") -> None:
    """Tracks the demo's frames (``demo_tracking``) and prints detector-alone against
    tracked figures, MOTA/IDF1, the head count of the tracks and that of the field map
    (tracks merged by place along the row; ``travel_m`` f[F] is the sensor's travel,
    metres)."""
    from broccoli_jax.evaluate.tracking import detector_counts, frame_truth, tracking_summary
    from broccoli_jax.plot.tracks import save_track_map_png

    frames, meas, tc, seconds = demo_tracking(clouds, preset, seed=seed, realtime=realtime,
                                              features=features)
    truths = [frame_truth(np.asarray(c.label), min_gt_points=200) for c in clouds]
    det = detector_counts(meas, truths)
    s = tracking_summary(frames, truths, min_hits=tc.min_hits, travel_m=travel_m,
                         tilt_deg=preset.tilt_deg)
    print(f"\nparticle filter ({tc.particles} particles per track, one compiled scan over "
          f"{len(clouds)} frames in {seconds:.1f} s including compilation), boxes at IoU 0.5:")
    print(_table([
        {"": "detector alone", "P": det.precision, "R": det.recall, "F1": det.f1, "MOTA": "",
         "IDF1": "", "ID switches": ""},
        {"": "with the filter", "P": s["precision"], "R": s["recall"], "F1": s["f1"],
         "MOTA": s["mota"], "IDF1": s["idf1"], "ID switches": int(s["num_switches"])}]))
    c = s["count"]
    fc = s["field_count"]
    print(f"count: {c['tracks']} tracks for {c['heads']} heads ({100 * c['error']:+.1f}%); "
          f"field map: {fc['heads_in_map']} heads ({100 * fc['error']:+.1f}%)")
    png = save_track_map_png(frames, work / "tracks.png", frames=[str(f) for f in range(len(clouds))],
                             min_frames=tc.min_hits, title=f"{c['tracks']} heads tracked, "
                             f"{c['heads']} in the frames")
    print(f"map of the tracked heads along the row: {out / Path(png).name}")


def _demo_detect(clouds, rows, preset, *, realtime: bool = False, features: str = "vfh"):
    """Runs the default OES detector (``_demo_detector``) on every frame; adds per-frame
    counts to ``rows``.

    Returns (seconds, the detections of each frame, the evaluation summary).
    """
    import jax

    from broccoli_jax.evaluate import evaluate_frames, summary

    detector = _demo_detector(preset, realtime=realtime, features=features)
    model, config = detector.model, detector.config
    dets = []
    t0 = time.perf_counter()
    for cloud, row in zip(clouds, rows, strict=True):
        det = jax.device_get(detector.detect(cloud))
        dets.append(det)
        head = np.asarray(cloud.label) > 0
        pos = np.flatnonzero(det.positive)
        row["segments"] = int(det.valid.sum())
        row["detections"] = len(pos)
        row["on a head"] = sum(int(head[det.segments == k + 1].mean() > 0.5) for k in pos)
    seconds = time.perf_counter() - t0
    rec = evaluate_frames(clouds, model, config=config, min_gt_points=200)
    return seconds, dets, summary(rec, score_threshold=config.score_threshold)


def add_commands(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("demo", help="the quick-start demo on the embedded synthetic data")
    s.add_argument("--out", default="results/demo")
    s.add_argument("--preset", default="uk1")
    s.add_argument("--frames", type=positive_int, default=24)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--realtime", action="store_true",
                   help="the real-time detector (every 2nd row and column)")
    s.add_argument("--classifier", choices=("svm", "points"), default="points",
                   help="the shipped point classifier (the default) or the SVM on VFH "
                   "with the sphere filter set for the preset (the thesis's)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_demo)
