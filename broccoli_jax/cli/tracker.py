"""``broccoli-jax track``: detect-and-track (thesis chapter 5) over a folder of frames."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import (
    _table,
    nonneg_int,
    nonnegative,
    positive,
    positive_int,
    probability,
)

__all__ = ["add_track_command"]


def cmd_track(args) -> int:
    """The run goes to ``--out`` whole when it finishes (``io.outputs.OutputFolder``): no
    earlier run's field map beside a new run's tracks, nothing on an interrupt."""
    from broccoli_jax.io.outputs import OutputFolder, check_output_folder

    out = Path(args.out)
    check_output_folder(out, overwrite=args.overwrite)
    if args.mot:
        from broccoli_jax.io.outputs import check_output_file

        check_output_file(args.mot, flag="--mot", example="tracks.txt")  # before the work
    folder = OutputFolder(out, overwrite=args.overwrite)
    with folder as work:
        code, mot = _track_run(args, work, out)
    if mot is not None:  # after the run's folder: an interrupted run writes neither
        from broccoli_jax.io.atomic import atomic_write

        with atomic_write(args.mot, "w") as f:
            f.write("".join(line + "\n" for line in mot))
        print(f"wrote {args.mot} (MOTChallenge: {len(mot)} lines, frames from 1 in the "
              "order tracked)")
    if folder.replaced:
        print(f"replaced the {len(folder.replaced)} files of an earlier run in {out}")
    return code


def _track_run(args, work: Path, out: Path) -> int:
    """``cmd_track``'s body: it writes into ``work`` and names files by ``out``; returns
    (exit status, the MOTChallenge lines when ``--mot`` asks for them)."""
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.cli.detector import _detector, _Frames
    from broccoli_jax.evaluate.tracking import (
        box_counts,
        counted_tracks,
        frame_truth,
        tracking_summary,
    )
    from broccoli_jax.plot.tracks import save_track_map_png
    from broccoli_jax.track import TrackerConfig, stack_frames, track_frames

    if args.merge_radius is not None and not args.merge_radius >= 0:
        raise ValueError(f"--merge-radius must be >= 0 metres, got {args.merge_radius}")
    detector, source = _detector(args)
    det_config = detector.config
    config = TrackerConfig(capacity=args.capacity, particles=args.particles,
                           velocity=tuple(args.velocity),
                           **({} if args.report_score is None else {"report_score": args.report_score}))
    frames = _Frames(args.input, args.topic)
    stems, refs, clouds_meta, truths, det_boxes = [], [], [], [], []
    shape = None

    def clouds():
        nonlocal shape
        for path, cloud in frames:
            if shape is None:
                shape = cloud.shape
            elif cloud.shape != shape:
                frames._skip(f"{path}: {cloud.shape[1]}x{cloud.shape[0]} frame in a "
                             f"{shape[1]}x{shape[0]} sequence")
                continue
            stems.append(path.stem)
            refs.append(path)
            label = np.asarray(cloud.label)
            clouds_meta.append(bool((label > 0).any()))
            truths.append(frame_truth(label, min_gt_points=args.min_gt_points))
            yield cloud

    rows, outs = [], []
    t0 = time.perf_counter()
    stream = track_frames(jax.random.key(args.seed), clouds(), detector, config=config,
                          detect_every=args.detect_every)
    for frame, meas in tqdm(stream, total=frames.total, desc="track", unit="frame",
                            disable=args.quiet):
        rows.extend(frames.row(refs[len(outs)], r) for r in frame.rows(stems[len(outs)]))
        outs.append(frame)
        det_boxes.append(meas.box[meas.valid])
    seconds = time.perf_counter() - t0
    if not outs:
        raise ValueError(f"{args.input}: no readable frames ({frames.summary()})")
    (work / "tracks.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    stacked = stack_frames(outs, device=False)
    from broccoli_jax.evaluate.tracking import mot_lines

    mot = mot_lines(stacked) if args.mot else None
    counted = {int(k) for k in counted_tracks(stacked, min_hits=config.min_hits)}
    from broccoli_jax.track.harvest import ReportedTracks

    reported = ReportedTracks.from_frames(stacked, track_ids=counted)  # the counted tracks
    png = save_track_map_png(reported, work / "tracks.png",
                             frames=stems, title=f"{len(counted)} heads tracked "
                             f"({len(stems)} frames)")
    print(f"tracked {len(stems)} frames ({frames.summary()}) with {source} "
          f"({det_config.method}), {config.particles} particles per track, detector every "
          f"{args.detect_every} frame(s): {1e3 * seconds / len(stems):.0f} ms per frame "
          f"including compilation")
    print(f"{len(counted)} heads counted (tracks reported on at least {config.min_hits} "
          "frames)")
    print(f"wrote {out / 'tracks.jsonl'} ({len(rows)} lines) and {out / Path(png).name}")
    travel = _travel(args, frames, stems)
    if travel is None:
        print("no field map: give --travel M (metres per frame), or a scene.json with "
              "camera_y_m beside the frames")
    else:
        from broccoli_jax.plot.harvest import save_field_map_png
        from broccoli_jax.track.harvest import (
            MERGE_RADIUS,
            harvest_table,
            merge_heads,
            write_field_map_csv,
            yield_counts,
        )

        travel, tilt = travel
        radius = MERGE_RADIUS if args.merge_radius is None else args.merge_radius
        stamps = [r.stamp_ns for r in refs] if frames.bag is not None else None
        heads = merge_heads(harvest_table(reported, frames=stems, travel_m=travel, min_frames=1,
                                          tilt_deg=tilt, stamps_ns=stamps), radius=radius)
        csv_path = write_field_map_csv(work / "field_map.csv", heads)
        y = yield_counts(heads)
        map_png = save_field_map_png(heads, work / "field_map.png",
                                     title=f"{len(heads)} heads along the row")
        print(f"{len(heads)} heads in the field map ({len(counted)} tracks; tracks within "
              f"{radius:g} m of each other along the row are one head)")
        print("yield per grade: " + ", ".join(f"{k} {v}" for k, v in y.items()))
        print(f"wrote {out / Path(csv_path).name} and {out / Path(map_png).name}")
    if not any(clouds_meta):
        print("the frames carry no instance labels: the tracks are not scored")
    else:
        s = tracking_summary(stacked, truths, min_hits=config.min_hits)
        d = box_counts(det_boxes, truths)
        every = f" (on the {len(range(0, len(stems), args.detect_every))} frames it ran)" \
            if args.detect_every > 1 else ""
        print(f"\nagainst the frames' labels (heads of >= {args.min_gt_points} points; a track "
              "matches a head when their image boxes overlap by IoU >= 0.5, where "
              "`evaluate` matches point masks):")
        print(_table([
            {"": f"detector alone{every}", "P": d.precision, "R": d.recall, "F1": d.f1,
             "MOTA": "", "IDF1": "", "ID switches": ""},
            {"": "with the filter", "P": s["precision"], "R": s["recall"], "F1": s["f1"],
             "MOTA": s["mota"], "IDF1": s["idf1"], "ID switches": int(s["num_switches"])}]))
        c = s["count"]
        print(f"count: {c['tracks']} tracks for {c['heads']} heads ({100 * c['error']:+.1f}%)")
        if travel is not None:
            n_map = len(heads)
            print(f"field map: {n_map} heads for {c['heads']} "
                  f"({100 * (n_map - c['heads']) / max(c['heads'], 1):+.1f}%)")
    return 0, mot


def _travel(args, frames, stems):
    """(the sensor's travel at each kept frame in metres, its tilt in degrees): from
    --travel per frame (no tilt), else the folder's scene.json (synthetic sequences),
    else None."""
    if args.travel is not None:
        return float(args.travel) * np.arange(len(stems)), 0.0
    scene = Path(args.input) / "scene.json"
    if not scene.is_file():
        return None
    try:
        meta = json.loads(scene.read_text())
        by_name = dict(zip((Path(f).stem for f in meta["frame_files"]), meta["camera_y_m"],
                           strict=True))
        return (np.array([by_name[s] for s in stems], np.float64),
                float(meta["preset"].get("tilt_deg", 0.0)))
    except (KeyError, ValueError, TypeError) as e:
        print(f"{scene}: no camera travel read ({type(e).__name__}: {e}); no field map")
        return None


def add_track_command(sub: argparse._SubParsersAction) -> None:
    from broccoli_jax.cli.detector import _common

    s = sub.add_parser("track", help="detect and track heads along a folder of frames")
    s.add_argument("input", help="a folder of organised PCD frames (time = name order), or a "
                   "ROS bag (time = message order)")
    s.add_argument("--out", required=True, help="output folder (tracks.jsonl, tracks.png, "
                   "field_map.csv, field_map.png), written whole when the run finishes; an "
                   "earlier run's files there are replaced")
    s.add_argument("--overwrite", action="store_true", help="write into an --out that holds "
                   "files this tool did not write (they are kept)")
    s.add_argument("--particles", type=positive_int, default=100, help="per track (thesis: 100)")
    s.add_argument("--detect-every", type=positive_int, default=1,
                   help="run the detector every K-th frame; the filter predicts between")
    s.add_argument("--capacity", type=positive_int, default=32, help="most tracks at once")
    s.add_argument("--report-score", type=probability, default=None, metavar="S",
                   help="a track is reported once a detection scoring at least S has "
                   "confirmed it (default: TrackerConfig's; 0 reports every track, the "
                   "thesis's rule)")
    s.add_argument("--velocity", type=float, nargs=2, default=(0.0, 0.0),
                   metavar=("ROWS", "COLS"),
                   help="px/frame the field moves before it is learned (default 0 0)")
    s.add_argument("--min-gt-points", type=nonneg_int, default=200,
                   help="labelled heads smaller than this are not scored")
    s.add_argument("--travel", type=positive, default=None, metavar="M",
                   help="the sensor's travel per frame in metres, for the field map "
                   "(default: scene.json's camera track when the folder has one)")
    s.add_argument("--merge-radius", type=nonnegative, default=None, metavar="M",
                   help="counted tracks whose places along the row lie within M metres "
                   "are one head of the field map (default: track.harvest.MERGE_RADIUS, "
                   "0.1; 0 keeps one head per track)")
    s.add_argument("--mot", default=None, metavar="FILE",
                   help="also write the reported tracks as MOTChallenge text (frame, id, box, "
                   "score), which TrackEval and py-motmetrics read")
    s.add_argument("--seed", type=int, default=0)
    _common(s, model=True)
    s.set_defaults(func=cmd_track)
