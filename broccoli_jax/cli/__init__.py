"""The ``broccoli-jax`` command: synth, show, demo, bench, train, detect, evaluate, track."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import (  # noqa: F401
    _fmt,
    _machine,
    _table,
    nonnegative,
    positive_int,
)
from broccoli_jax.io.atomic import atomic_write

__all__ = ["main", "demo_tracking"]


def _frame_stats(cloud) -> dict:
    z = np.asarray(cloud.xyz)[..., 2]
    label = np.asarray(cloud.label)
    return {"valid %": 100.0 * float(np.isfinite(z).mean()),
            "mean depth m": float(np.nanmean(z)) if np.isfinite(z).any() else float("nan"),
            "heads": int(len(np.unique(label[label > 0]))),
            "head px": int((label > 0).sum())}


def cmd_synth(args) -> int:
    from broccoli_jax.io.outputs import check_output_folder
    from broccoli_jax.synth import get_preset, write_sequence

    preset = get_preset(args.preset)
    check_output_folder(args.out, overwrite=args.overwrite, replace_own=False)
    t0 = time.perf_counter()
    out = write_sequence(args.out, args.seed, preset, frames=args.frames, data=args.data,
                         overwrite=args.overwrite, progress=not args.quiet)
    dt = time.perf_counter() - t0
    meta = json.loads((out / "scene.json").read_text())
    print(f"wrote {meta['frames']} frames of {preset.name} ({len(meta['heads'])} heads in the "
          f"field) to {out} in {dt:.1f} s")
    return 0


def cmd_show(args) -> int:
    import os

    from broccoli_jax.io import read_pcd
    from broccoli_jax.plot import save_frame_png

    cloud = read_pcd(args.frame, require_organized=True)
    # Default: the current folder, not beside the data (which may be read-only, or a
    # recording the user keeps clean).
    out = Path(args.out) if args.out else Path(Path(args.frame).stem + ".png")
    if out.suffix.lower() != ".png":
        out = out.with_name(out.name + ".png")
    if out.is_dir():
        raise IsADirectoryError(f"{out}: a folder; --out names the PNG file")
    folder = out.parent if str(out.parent) else Path(".")
    if folder.is_dir() and not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"{folder}: not writable; give --out another PNG path")
    if args.filter_radius or args.support_plane:
        from broccoli_jax.geometry import remove_support_plane, sphere_filter

        xyz = cloud.xyz
        if args.filter_radius:
            xyz = sphere_filter(xyz, args.filter_radius)
        if args.support_plane:
            xyz, plane = remove_support_plane(xyz, margin=args.support_plane)
            print(f"plane {np.round(np.asarray(plane.normal, np.float64), 3).tolist()} . p + "
                  f"{float(plane.offset):.3f} = 0 holds {100 * float(plane.inliers):.1f}% of "
                  "the points; removed with everything beyond it")
        cloud = cloud.replace(xyz=np.asarray(xyz))
    if args.stages:
        from broccoli_jax.plot import save_stages_png

        print("computing the normals, edges and four clusterings (the first run compiles "
              "them: a minute or two on a CPU)...", file=sys.stderr)
        save_stages_png(cloud, out, title=args.title or Path(args.frame).name)
    else:
        save_frame_png(cloud, out, title=args.title or Path(args.frame).name)
    stats = _frame_stats(cloud)
    print(f"{args.frame}: {cloud.shape[1]}x{cloud.shape[0]}, {stats['valid %']:.1f}% valid, "
          f"{len(np.unique(np.asarray(cloud.label)))} distinct labels -> {out}")
    return 0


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
    t_detect, dets, scores = _demo_detect(clouds, rows, preset.name)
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
        {"stage": "detect (OES + SVM)", "total s": t_detect,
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
    print(f"\ndefault OES model on these {len(rows)} frames (heads of >= 200 points, IoU 0.5, "
          f"score 0.5): precision {scores['precision']:.3f}, recall {scores['recall']:.3f}, "
          f"F1 {scores['f1']:.3f}, AP@0.5 {scores['ap50']:.3f} over {scores['n_gt']} heads")
    _demo_track(clouds, preset, work, out, seed=args.seed,
                travel_m=np.asarray(meta["camera_y_m"][:len(clouds)], np.float64))


def demo_tracking(clouds, preset, *, seed: int):
    """The demo's tracking of ``clouds`` (frames of the synth Preset ``preset``): the
    default OES detector, its filter set for the preset, on every frame, then the
    particle filter in one compiled scan keyed by ``seed`` (``track.track_sequence``).
    Returns (TrackFrame [F, T, ...] on the host, the detector's measurements [F, ...],
    the TrackerConfig, seconds the run took with its compilation)."""
    import jax

    from broccoli_jax.cnn.detector import default_detector
    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.track import TrackerConfig, field_velocity_px, track_sequence

    detector = dataclasses.replace(default_detector("oes"),
                                   config=detector_config_for(preset, method="oes"))
    tc = TrackerConfig(capacity=16, velocity=field_velocity_px(preset))
    t0 = time.perf_counter()
    frames, meas = track_sequence(jax.random.key(seed), clouds, detector, tc)
    return frames, meas, tc, time.perf_counter() - t0


def _demo_track(clouds, preset, work: Path, out: Path, *, seed: int, travel_m) -> None:
    """Tracks the demo's frames (``demo_tracking``) and prints detector-alone against
    tracked figures, MOTA/IDF1, the head count of the tracks and that of the field map
    (tracks merged by place along the row; ``travel_m`` f[F] is the sensor's travel,
    metres)."""
    from broccoli_jax.evaluate.tracking import detector_counts, frame_truth, tracking_summary
    from broccoli_jax.plot.tracks import save_track_map_png

    frames, meas, tc, seconds = demo_tracking(clouds, preset, seed=seed)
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
    rows = [{"frame": str(f), "track_id": int(frames.id[f, k]), "bbox": frames.box[f, k].tolist(),
             "velocity": frames.velocity[f, k].tolist()}
            for f in range(len(clouds)) for k in np.flatnonzero(frames.reported[f])]
    png = save_track_map_png(rows, work / "tracks.png", frames=[str(f) for f in range(len(clouds))],
                             min_frames=tc.min_hits, title=f"{c['tracks']} heads tracked, "
                             f"{c['heads']} in the frames")
    print(f"map of the tracked heads along the row: {out / Path(png).name}")


def _demo_detect(clouds, rows, preset):
    """Runs the default OES detector on every frame; adds per-frame counts to ``rows``.

    Returns (seconds, the detections of each frame, the evaluation summary).
    """
    import jax

    from broccoli_jax.detect import default_model, detect, detector_config_for
    from broccoli_jax.evaluate import evaluate_frames, summary

    model, _ = default_model("oes")
    config = detector_config_for(preset, method="oes")
    dets = []
    t0 = time.perf_counter()
    for cloud, row in zip(clouds, rows, strict=True):
        det = jax.device_get(detect(cloud, model, config))
        dets.append(det)
        head = np.asarray(cloud.label) > 0
        pos = np.flatnonzero(det.positive)
        row["segments"] = int(det.valid.sum())
        row["detections"] = len(pos)
        row["on a head"] = sum(int(head[det.segments == k + 1].mean() > 0.5) for k in pos)
    seconds = time.perf_counter() - t0
    rec = evaluate_frames(clouds, model, config=config, min_gt_points=200)
    return seconds, dets, summary(rec, score_threshold=config.score_threshold)


def _bench_render(args) -> list[dict]:
    from broccoli_jax.synth import get_preset, iter_sequence, make_field

    rows = []
    for name in args.presets:
        preset = get_preset(name)
        list(iter_sequence(args.seed + 1, preset, frames=3))  # warm up (JIT compile)
        times = []
        for r in range(args.render_repeats):
            t0 = time.perf_counter()
            field = make_field(args.seed + r, preset, frames=args.render_frames)
            for _ in iter_sequence(args.seed + r, preset, field=field, progress=not args.quiet):
                pass
            times.append(time.perf_counter() - t0)
        rows.append({"preset": name, "frames": args.render_frames,
                     "render median s": statistics.median(times),
                     "per frame ms": 1e3 * statistics.median(times) / args.render_frames,
                     "repeats": args.render_repeats})
    return rows


def _bench_io(args) -> list[dict]:
    import tempfile

    from broccoli_jax.io import read_pcd, write_pcd
    from broccoli_jax.synth import get_preset, iter_sequence

    cloud = next(iter_sequence(args.seed, get_preset("uk1"), frames=1))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for data in ("binary_compressed", "binary", "ascii"):
            path = Path(tmp) / f"f_{data}.pcd"
            tw, tr = [], []
            for _ in range(5):
                t0 = time.perf_counter()
                write_pcd(path, cloud, data=data)
                tw.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                read_pcd(path)
                tr.append(time.perf_counter() - t0)
            rows.append({"DATA": data, "write ms": 1e3 * statistics.median(tw),
                         "read ms": 1e3 * statistics.median(tr),
                         "file MB": path.stat().st_size / 1e6})
    return rows


def _bench_frames(args) -> list[tuple[str, object]]:
    """(name, xyz) of the frames to time: the given files, else a synthetic 512x424
    uk1 frame."""
    from broccoli_jax.io import read_pcd
    from broccoli_jax.synth import get_preset, iter_sequence

    if args.frames:
        names = [Path(f).name for f in args.frames]
        return [(n if names.count(n) == 1 else str(f), read_pcd(f).xyz)
                for n, f in zip(names, args.frames, strict=True)]
    out = [("synthetic uk1 512x424", next(iter_sequence(args.seed, get_preset("uk1"),
                                                         frames=1)).xyz)]
    return out


def cmd_bench(args) -> int:
    """Medians of warm, compiled runs of every stage; optional rendering and PCD I/O."""
    print("compiling and timing every stage (several minutes on a CPU)...", file=sys.stderr)
    if args.compile:
        return _bench_compile(args)
    import jax
    import jax.numpy as jnp

    from broccoli_jax.evaluate.timing import kernel_stages, median_ms, stage_times

    when = f"{_machine()}, {time.strftime('%Y-%m-%d')}"
    by_size: dict[str, dict[str, dict]] = {}
    rows = []
    for name, xyz in _bench_frames(args):
        times = stage_times(xyz, repeats=args.repeats)
        h, w = np.asarray(xyz).shape[:2]
        batch = jnp.stack([jnp.asarray(xyz)] * args.batch)
        chain = jax.jit(jax.vmap(kernel_stages()["chain"]))
        ms = median_ms(chain, batch, repeats=max(3, args.repeats // 2))
        times["chain_vmap_fps"] = 1e3 * args.batch / ms
        times.update(_bench_detector(xyz, batch, repeats=args.repeats, methods=args.methods))
        by_size.setdefault(f"{w}x{h}", {})[name] = {k: round(v, 3) for k, v in times.items()}
        rows.append({"frame": name, **{k: v for k, v in times.items()}})
    # Frames of one size are summarised by their median, each kept under "frames": an
    # earlier version let the last frame of a size overwrite the others.
    report = {size: {k: round(statistics.median(f[k] for f in frames.values()), 3)
                     for k in next(iter(frames.values()))} | {"frames": frames}
              for size, frames in by_size.items()}
    stages = [k for k in rows[0] if k != "frame"]
    print(f"chapter-3 stages, median ms of {args.repeats} warm compiled runs ({when}); "
          f"chain = filter+normals+edges+OES+VFH, support_plane = fit and removal of the "
          f"dominant plane (1 cm; not in the chain), chain_vmap_fps = frames/s of "
          f"vmap(chain) over {args.batch} frames; detect_* = the whole detector with the "
          f"default models (filter 0.84 m), detect_oes_vmap_fps and detect_oes_map_fps = "
          f"frames/s of vmap(detect) and of the frames in turn (the batch evaluation's "
          f"CPU form) over {args.batch} frames; "
          f"cnn_w8_* = the width-8 CNN (random weights), its _fps likewise; track_* = one "
          f"tracker step with 8 tracks x 100 particles alive, its filter part, that part as "
          f"a loop over tracks, and their ratio")
    print(_table([{"stage": k, **{r["frame"]: r[k] for r in rows}} for k in stages]))
    if args.json:
        with atomic_write(args.json) as f:
            f.write(json.dumps(report, indent=1).encode())
        print(f"wrote {args.json}")
    if args.render:
        print()
        print(_table(_bench_render(args), title=f"synthetic field rendering ({when})"))
    if args.io:
        print()
        print(_table(_bench_io(args), title="PCD I/O, one 512x424 frame, median of 5"))
    return 0


def _bench_compile(args) -> int:
    """``bench --compile``: what one detect call costs first, warm, after editing a
    traced value and with a newly fitted model (``evaluate.timing.compile_times``), in
    this process, before any other timing has compiled the detector."""
    from broccoli_jax.evaluate.timing import compile_times

    rows = []
    for name, xyz in _bench_frames(args):
        t = compile_times(xyz)
        rows.append({"frame": name, **{k: round(v, 3) if isinstance(v, float) else v
                                       for k, v in t.items()}})
    print(f"detect (oes, shipped model), seconds per call and traces ({_machine()}, "
          f"{time.strftime('%Y-%m-%d')})")
    print(_table([{"call": k, **{r["frame"]: r[k] for r in rows}} for k in rows[0]
                  if k != "frame"]))
    if args.json:
        with atomic_write(args.json) as f:
            f.write(json.dumps({"compile": rows}, indent=1).encode())
        print(f"wrote {args.json}")
    return 0


def _bench_detector(xyz, batch, *, repeats: int, methods) -> dict:
    """The whole detector per frame for each clustering, and OES batched throughput."""
    from broccoli_jax.detect import default_model, detect
    from broccoli_jax.evaluate.timing import batch_fps, median_ms

    out = {}
    if "cnn" in methods:
        out.update(_bench_cnn(xyz, batch, repeats=repeats))
    if "track" in methods:
        out.update(_bench_track(xyz, repeats=repeats))
    if "shape" in methods:
        out.update(_bench_shape(xyz, repeats=repeats))
    for method in (m for m in methods if m not in ("cnn", "track", "shape")):
        model, config = default_model(method)
        one = functools.partial(detect, model=model, config=config)
        out[f"detect_{method}"] = median_ms(one, xyz, repeats=repeats)
        if method == "oes":
            fps = batch_fps(one, batch, repeats=max(3, repeats // 2))
            out["detect_oes_vmap_fps"], out["detect_oes_map_fps"] = fps["vmap"], fps["map"]
    return out


def _bench_shape(xyz, *, repeats: int) -> dict:
    """The OES detector's stages up to its features (filter to VFH), with VFH alone and
    with the size and shape block (``features="vfh+shape"``): the lower of two
    alternating rounds' medians of each."""
    import jax

    from broccoli_jax.detect import candidates, default_model
    from broccoli_jax.evaluate.timing import median_ms

    config = default_model("oes")[1]

    def features_of(c):
        return jax.jit(lambda x: candidates(x, config=c).features)

    runs = {f: features_of(config.replace(features=f)) for f in ("vfh", "vfh+shape")}
    times = {f: [] for f in runs}
    for _ in range(2):  # two alternating rounds: the machine's load drifts
        for f, fn in runs.items():
            times[f].append(median_ms(fn, xyz, repeats=repeats))
    return {f"oes_features_{f}": min(t) for f, t in times.items()}


def _bench_cnn(xyz, batch, *, repeats: int) -> dict:
    """The CNN detector at the CPU width (8): network alone and whole detector (normals,
    network, instances), and the detector's frames/s over ``batch`` under ``vmap`` and
    in turn (``lax.map``). Random weights: the time does not depend on them, except
    through the number of instances (here: whatever a random network finds)."""
    import json as _json

    import jax
    import jax.numpy as jnp

    from broccoli_jax.cnn import CNNConfig, CNNDetectorConfig, CNNModel, SegNet, cnn_detect
    from broccoli_jax.cnn.infer import logits
    from broccoli_jax.evaluate.timing import batch_fps, median_ms

    config = CNNDetectorConfig(cnn=CNNConfig(width=8))
    params = SegNet(config.cnn).init(jax.random.key(0), jnp.zeros((1, 16, 16, 6)))
    model = CNNModel(params=params, info=_json.dumps({"detector_config": config.to_dict()}))
    x = jnp.zeros(np.shape(xyz)[:2] + (6,), jnp.float32)
    net = jax.jit(lambda p, x: logits(p, x, cnn=config.cnn))
    one = functools.partial(cnn_detect, model=model, config=config)
    fps = batch_fps(one, batch, repeats=max(3, repeats // 2))
    return {"cnn_w8_network": median_ms(net, params, x, repeats=repeats),
            "detect_cnn_w8": median_ms(one, xyz, repeats=repeats),
            "detect_cnn_w8_vmap_fps": fps["vmap"], "detect_cnn_w8_map_fps": fps["map"]}


def _bench_track(xyz, *, repeats: int) -> dict:
    """One tracker step with 8 tracks x 100 particles alive (the thesis's typical frame),
    on this frame's default-OES observation and detections; and the filter part (motion,
    VFH weights, resampling) against a Python loop over the 8 tracks."""
    from broccoli_jax.detect import default_model
    from broccoli_jax.evaluate.timing import tracker_times
    from broccoli_jax.track import TrackerConfig, detect_and_observe

    model, config = default_model("oes")
    obs, meas = detect_and_observe(xyz, model, config)
    t = tracker_times(obs, meas, config=TrackerConfig(capacity=8, particles=100),
                      repeats=repeats)
    return {"track_step_8x100": t["step"], "track_filter_8x100": t["filter"],
            "track_filter_loop_8x100": t["filter_loop"], "track_loop_ratio": t["loop_ratio"]}


class _Help(argparse.HelpFormatter):
    """Shows each option's default where its help does not already say it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text.lower() or action.default in (None, False, argparse.SUPPRESS)
                or not action.option_strings):
            return text
        return f"{text} (default: %(default)s)" if text else "default: %(default)s"


def build_parser() -> argparse.ArgumentParser:
    from broccoli_jax._version import __version__

    p = argparse.ArgumentParser(prog="broccoli-jax", description=__doc__)
    p.add_argument("--version", action="version", version=f"broccoli-jax {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render a synthetic field sequence to a folder of PCDs")
    s.add_argument("--preset", default="uk1", help="uk1, uk2 or spain (default uk1)")
    s.add_argument("--frames", type=positive_int, default=None, help="frames (default: the preset's 300)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--data", default="binary_compressed",
                   choices=("ascii", "binary", "binary_compressed"))
    s.add_argument("--overwrite", action="store_true", help="replace an earlier synth run in "
                   "--out (only its own files: others there are kept)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("show", help="draw depth, colour and labels of a PCD frame as a PNG")
    s.add_argument("frame", help="an organised .pcd file")
    s.add_argument("--out", default=None, help="PNG path (default: FRAME.png in the current "
                   "folder; .png is added when missing)")
    s.add_argument("--title", default=None)
    s.add_argument("--stages", action="store_true",
                   help="draw normals, curvature, edges and the four clusterings instead")
    s.add_argument("--filter-radius", type=nonnegative, default=None,
                   help="sphere filter first: drop the points farther than this (metres)")
    s.add_argument("--support-plane", type=nonnegative, default=None, metavar="MARGIN",
                   help="then drop the dominant plane (a table): the points within MARGIN "
                   "metres above it and all beyond it (not in the thesis)")
    s.set_defaults(func=cmd_show)

    s = sub.add_parser("demo", help="the quick-start demo on the embedded synthetic data")
    s.add_argument("--out", default="results/demo")
    s.add_argument("--preset", default="uk1")
    s.add_argument("--frames", type=positive_int, default=24)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("bench", help="time the stages (medians of warm, compiled runs)")
    s.add_argument("frames", nargs="*", help="organised PCD files (default: a synthetic "
                   "512x424 uk1 frame; a checkout's tests/data/mosd/test30.pcd is a real 640x480 one)")
    s.add_argument("--json", default=None, help="write {frame size: {stage: ms (median over the frames of "
                   "that size), 'frames': {frame: {stage: ms}}}} here")
    s.add_argument("--repeats", type=positive_int, default=7)
    s.add_argument("--batch", type=positive_int, default=4, help="frames per vmap batch")
    s.add_argument("--render", action="store_true", help="also time whole synthetic presets")
    s.add_argument("--presets", nargs="+", default=["uk1", "uk2", "spain"])
    s.add_argument("--render-frames", type=positive_int, default=300)
    s.add_argument("--render-repeats", type=positive_int, default=3)
    s.add_argument("--io", action="store_true", help="also time PCD writing and reading")
    s.add_argument("--compile", action="store_true", help="instead: the seconds and traces of "
                   "a first detect call, a warm one, one after editing the score threshold or "
                   "the filter radius, and one with a newly fitted model")
    s.add_argument("--methods", nargs="+", default=["oes", "fec", "eac", "orgs", "cnn", "track"],
                   choices=("oes", "fec", "eac", "orgs", "cnn", "track", "shape"),
                   help="detectors to time (cnn: width 8, random weights), the tracker, and "
                   "shape: OES's features with and without the size and shape block")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_bench)

    from broccoli_jax.cli.detector import add_commands

    add_commands(sub)
    from broccoli_jax.cli.tracker import add_track_command

    add_track_command(sub)
    for command in sub.choices.values():
        command.formatter_class = _Help
    return p


def _interrupt_events():
    """(seen, reported) of the console command's watchdog (``broccoli_jax_launch``),
    or events nobody sets when the command runs from Python."""
    import threading

    launch = sys.modules.get("broccoli_jax_launch")
    if launch is None:
        return threading.Event(), threading.Event()
    return launch.SIGINT_SEEN, launch.REPORTED


def main(argv: list[str] | None = None, *, console: bool = False) -> int:
    """The command line; ``console`` when it runs as the ``broccoli-jax`` command (its
    launcher watches for Ctrl-C), not from Python (tests, notebooks)."""
    args = build_parser().parse_args(argv)
    from broccoli_jax.io import DepthError, PCDError

    seen, _ = _interrupt_events()

    try:
        return args.func(args)
    except (PCDError, DepthError, FileNotFoundError, FileExistsError, NotADirectoryError,
            IsADirectoryError, PermissionError, ValueError) as err:
        if seen.is_set():
            return _interrupted(args.command, console)
        print(f"broccoli-jax {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(args.command, console)
    except Exception:
        # A Ctrl-C inside an extension's import or a compiled call can surface as another
        # error (open3d's "initialization failed"): an interrupt all the same.
        if seen.is_set():
            return _interrupted(args.command, console)
        raise


def _interrupted(command: str, console: bool) -> int:
    # Outputs go to their folders whole or not at all (io.outputs), so an interrupt
    # leaves nothing half-written.
    print(f"broccoli-jax {command}: interrupted; nothing written", file=sys.stderr)
    _interrupt_events()[1].set()
    if console:
        # Not the interpreter's shutdown: it waits on XLA's compile threads (tens of
        # seconds) and can crash in them. The outputs were cleaned while unwinding.
        import os

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return 130


if __name__ == "__main__":
    sys.exit(main())
