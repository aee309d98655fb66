"""``broccoli-jax bench``: medians of warm, compiled runs of every stage."""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from broccoli_jax.cli._format import _machine, _table, positive_int
from broccoli_jax.io.atomic import atomic_write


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
    if args.stream:
        return _bench_stream(args)
    import jax
    import jax.numpy as jnp

    from broccoli_jax.evaluate.timing import kernel_stages, median_ms, stage_times

    when = f"{_machine()}, {time.strftime('%Y-%m-%d')}"
    by_size: dict[str, dict[str, dict]] = {}
    rows = []
    for name, xyz in _bench_frames(args):
        h, w = np.asarray(xyz).shape[:2]
        batch = jnp.stack([jnp.asarray(xyz)] * args.batch)
        times = {}
        if "kernels" in args.methods:
            times = stage_times(xyz, repeats=args.repeats)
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
          f"a loop over tracks, and their ratio; detect_realtime = the real-time OES detector "
          f"(every 2nd row and column), track_realtime and track_every2 = ms a frame "
          f"detecting every 2nd frame and tracking every frame (8 x 100), real-time and exact; "
          f"*_points = the same with the shipped point classifiers")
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


def _bench_stream(args) -> int:
    """``bench --stream N``: the online pipeline (``track.OnlineTracker``, detector every
    ``--detect-every`` frames, shipped OES model) over N synthetic uk1 frames rendered
    one at a time: per-frame latency and the process's memory along the run."""
    import jax

    from broccoli_jax.cnn.detector import default_detector
    from broccoli_jax.evaluate.timing import stream_times
    from broccoli_jax.synth import get_preset, iter_sequence
    from broccoli_jax.track import OnlineTracker, TrackerConfig, field_velocity_px

    preset = get_preset("uk1")
    online = OnlineTracker(jax.random.key(args.seed), default_detector("oes", features="vfh"),
                           config=TrackerConfig(capacity=16,
                                                velocity=field_velocity_px(preset)),
                           detect_every=args.detect_every)
    s = stream_times(online, iter_sequence(args.seed, preset, frames=args.stream,
                                           progress=not args.quiet))
    print(f"online detect-and-track, {s['frames']} synthetic uk1 512x424 frames, detector "
          f"every {args.detect_every} ({_machine()}, {time.strftime('%Y-%m-%d')})")
    print(_table([{"per frame ms, median": s["median_ms"], "p95": s["p95_ms"],
                   "detecting frames": s["detect_median_ms"],
                   "predicting frames": s["predict_median_ms"],
                   "RSS MB after warm-up": s["rss_mb_after_warmup"], "at the end":
                   s["rss_mb_end"], "drift MB": s["rss_mb_drift"],
                   "drift MB, 2nd half": s["rss_mb_drift_second_half"]}]))
    if args.json:
        with atomic_write(args.json) as f:
            f.write(json.dumps({"stream": {**s, "detect_every": args.detect_every}},
                               indent=1).encode())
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
    if "realtime" in methods:
        out.update(_bench_realtime(xyz, batch, repeats=repeats))
    for method in (m for m in methods if m not in ("kernels", "cnn", "track", "shape", "realtime")):
        model, config = default_model(method, features="vfh")
        one = functools.partial(detect, model=model, config=config)
        out[f"detect_{method}"] = median_ms(one, xyz, repeats=repeats)
        if method == "oes":
            fps = batch_fps(one, batch, repeats=max(3, repeats // 2))
            out["detect_oes_vmap_fps"], out["detect_oes_map_fps"] = fps["vmap"], fps["map"]
    return out


def _bench_realtime(xyz, batch, *, repeats: int) -> dict:
    """The real-time OES detector (shipped real-time model, ``DetectorConfig.realtime``)
    per frame and batched; and detect-and-track per frame with the detector every 2nd
    frame (``OnlineTracker``, 8 track slots x 100 particles), real-time and exact, the
    mean of a detecting and a predicting frame's medians (the same frame over and
    over, so its heads are tracked throughout). The same with the shipped point
    classifiers: ``detect_points`` and ``detect_realtime_points`` (per frame), and
    ``track_realtime_points``."""
    import jax

    from broccoli_jax.cnn.detector import default_detector
    from broccoli_jax.evaluate.timing import batch_fps, median_ms, stream_times
    from broccoli_jax.track import OnlineTracker, TrackerConfig

    rt = default_detector("oes", realtime=True, features="vfh")
    rt_points = default_detector("oes", realtime=True, features="points")
    out = {"detect_realtime": median_ms(rt.detect, xyz, repeats=repeats),
           "detect_realtime_vmap_fps": batch_fps(rt.detect, batch,
                                                 repeats=max(3, repeats // 2))["vmap"],
           "detect_points": median_ms(default_detector("oes", features="points").detect, xyz,
                                      repeats=repeats),
           "detect_realtime_points": median_ms(rt_points.detect, xyz, repeats=repeats)}
    for name, det in (("track_realtime", rt), ("track_every2", default_detector("oes", features="vfh")),
                      ("track_realtime_points", rt_points)):
        online = OnlineTracker(jax.random.key(0), det, detect_every=2,
                               config=TrackerConfig(capacity=8, particles=100))
        t = stream_times(online, [xyz] * (2 + 2 * repeats), every=1000)
        out[name] = 0.5 * (t["detect_median_ms"] + t["predict_median_ms"])
    return out


def _bench_shape(xyz, *, repeats: int) -> dict:
    """The OES detector's stages up to its features (filter to VFH), with VFH alone,
    with the size and shape block (``features="vfh+shape"``) and the point lattice in
    place of VFH (``"points"``): the lower of two alternating rounds' medians of each;
    and the point classifier on those rows (``oes_points_classifier``; random weights
    of the default widths: its time does not depend on them)."""
    import jax

    from broccoli_jax.classify.pointnet import init_pointnet
    from broccoli_jax.describe.lattice import LATTICE_SIDE
    from broccoli_jax.detect import default_model, frame_candidates
    from broccoli_jax.evaluate.timing import median_ms

    config = default_model("oes", features="vfh")[1]

    def features_of(c):
        return lambda x: frame_candidates(x, c).features  # the detector's own program

    runs = {f: features_of(config.replace(features=f)) for f in ("vfh", "vfh+shape", "points")}
    times = {f: [] for f in runs}
    for _ in range(2):  # two alternating rounds: the machine's load drifts
        for f, fn in runs.items():
            times[f].append(median_ms(fn, xyz, repeats=repeats))
    rows = runs["points"](xyz)
    model = init_pointnet(jax.random.key(0), samples=LATTICE_SIDE**2)
    score = jax.jit(lambda x: model.calibrated(model.decision(x)))
    return {**{f"oes_features_{f}": min(t) for f, t in times.items()},
            "oes_points_classifier": median_ms(score, rows, repeats=repeats)}


def _bench_cnn(xyz, batch, *, repeats: int) -> dict:
    """The CNN detector at the CPU width (8): network alone and whole detector (normals,
    network, instances), and the detector's frames/s over ``batch`` under ``vmap`` and
    in turn (``batch_fps``). Random weights: the time does not depend on them, except
    through the number of instances (here: whatever a random network finds)."""
    import json as _json

    import jax
    import jax.numpy as jnp

    from broccoli_jax.cnn import CNNConfig, CNNDetectorConfig, CNNModel, cnn_detect
    from broccoli_jax.cnn.infer import logits
    from broccoli_jax.cnn.model import init_segnet
    from broccoli_jax.evaluate.timing import batch_fps, median_ms

    config = CNNDetectorConfig(cnn=CNNConfig(width=8))
    params = init_segnet(jax.random.key(0), cnn=config.cnn)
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

    model, config = default_model("oes", features="vfh")
    obs, meas = detect_and_observe(xyz, model, config)
    t = tracker_times(obs, meas, config=TrackerConfig(capacity=8, particles=100),
                      repeats=repeats)
    return {"track_step_8x100": t["step"], "track_filter_8x100": t["filter"],
            "track_filter_loop_8x100": t["filter_loop"], "track_loop_ratio": t["loop_ratio"]}


def add_commands(sub: argparse._SubParsersAction) -> None:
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
    s.add_argument("--stream", type=positive_int, default=None, metavar="N",
                   help="instead: the online pipeline (detect and track frame by frame) over "
                   "N synthetic frames: per-frame latency (median, p95) and memory")
    s.add_argument("--detect-every", type=positive_int, default=2,
                   help="with --stream: the detector's period in frames (default 2)")
    s.add_argument("--methods", nargs="+",
                   default=["kernels", "oes", "fec", "eac", "orgs", "cnn", "track", "realtime"],
                   choices=("kernels", "oes", "fec", "eac", "orgs", "cnn", "track", "shape",
                            "realtime"),
                   help="what to time: kernels: the chapter-3 stages one by one and their "
                   "chain; detectors (cnn: width 8, random weights); the tracker; "
                   "shape: OES's features with and without the size and shape block, and "
                   "realtime: the real-time OES detector and detect-and-track with the "
                   "detector every 2nd frame, real-time and exact")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_bench)
