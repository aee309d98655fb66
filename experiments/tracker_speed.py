"""The tracker's cost against tracks x particles (1 x 10 up to 100 x 10,000), and the
vectorised filter against a Python loop over tracks of the same algorithm.

One tracker step (motion, VFH likelihood of every particle, resampling, association,
births, deletions) with every slot alive, on a synthetic uk1 frame's default-OES
observation and detections; medians of warm, compiled runs.

    python -m experiments.tracker_speed [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import protocol, report, thesis

TRACKS = (1, 8, 32, 100)
PARTICLES = (10, 100, 1000, 10000)


def running_times(clouds, model, cfg, tracker, *, repeats: int) -> dict:
    """ms per frame, streaming frame by frame as `broccoli-jax track` does (warm:
    after one untimed pass): the detector alone on every frame, detector + tracker with
    the detector on every frame, and with the detector on every second frame (the
    filter predicting in between; the frames between still compute normals)."""
    import statistics
    import time

    import jax

    from broccoli_jax.track import detect_and_observe, track_frames

    def detector_only():
        for c in clouds:
            jax.block_until_ready(detect_and_observe(c.xyz, model, cfg))

    def tracked(k):
        for _ in track_frames(jax.random.key(0), (c.xyz for c in clouds), model,
                              detector_config=cfg, config=tracker, detect_every=k):
            pass

    out = {}
    for name, fn in (("detector alone", detector_only),
                     ("detector + tracker, detector every frame", lambda: tracked(1)),
                     ("detector + tracker, detector every 2nd frame", lambda: tracked(2))):
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        out[name] = 1e3 * statistics.median(times) / len(clouds)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--tracks", type=int, nargs="+", default=list(TRACKS))
    ap.add_argument("--particles", type=int, nargs="+", default=list(PARTICLES))
    ap.add_argument("--loop-tracks", type=int, nargs="+", default=[8, 32, 100])
    ap.add_argument("--sequence-frames", type=int, default=20,
                    help="frames of the detector-every-k running-time comparison")
    ap.add_argument("--window-batch", type=int, default=None,
                    help="particle windows read at a time (default: TrackerConfig's; "
                         "0 = all at once, up to 100,000 windows)")
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    import jax
    import matplotlib.pyplot as plt
    from tqdm.auto import tqdm

    from broccoli_jax.detect import default_model
    from broccoli_jax.evaluate.timing import tracker_times
    from broccoli_jax.synth import iter_sequence
    from broccoli_jax.track import TrackerConfig, detect_and_observe

    batch = TrackerConfig.window_batch if args.window_batch is None else args.window_batch
    model, cfg = default_model("oes", features="vfh")
    cloud = next(iter_sequence(jax.random.key(0), "uk1", frames=1))
    obs, meas = jax.device_get(detect_and_observe(cloud.xyz, model, cfg))
    grid = {}
    cells = [(t, p) for p in args.particles for t in args.tracks]
    for t, p in tqdm(cells, desc="tracks x particles", disable=args.quiet):
        # All at once (--window-batch 0) only up to 100,000 windows: memory.
        wb = batch or (None if t * p <= 100_000 else 100_000)
        tc = TrackerConfig(capacity=t, particles=p, window_batch=wb)
        big = t * p >= 100_000
        grid[(t, p)] = tracker_times(obs, meas, config=tc, repeats=1 if big else args.repeats,
                                     warmup=1 if big else 2, loop=False)["step"]
        report.log(f"{t} tracks x {p} particles: {grid[(t, p)]:.1f} ms")
    loops = {t: tracker_times(obs, meas, config=TrackerConfig(capacity=t, particles=100,
                                                            window_batch=batch or None),
                              repeats=args.repeats) for t in args.loop_tracks}
    from broccoli_jax.synth import get_preset
    from broccoli_jax.track import field_velocity_px

    clouds = list(iter_sequence(jax.random.key(0), "uk1", frames=args.sequence_frames))
    tracker = TrackerConfig(capacity=16, velocity=field_velocity_px(get_preset("uk1")),
                            window_batch=batch or None)
    seq = running_times(clouds, model, cfg, tracker, repeats=args.repeats)

    fig, ax = plt.subplots(figsize=(6, 4))
    for p in args.particles:
        ax.plot(args.tracks, [grid[(t, p)] for t in args.tracks], marker="o",
                label=f"{p} particles")
    ax.axhline(10, color="gray", ls=":", label="10 ms target (8 x 100)")
    ax.set(xscale="log", yscale="log", xlabel="tracks alive", ylabel="ms per tracker step",
           title="Tracker step cost (one compiled step, 2-core CPU)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "tracker_speed.png", dpi=120)

    text = report.header("Tracker cost against tracks x particles")
    text += ("\nms per tracker step, every slot alive (VFH likelihood of every particle on "
             "a 12 x 12 window grid, resampling, association, births, deletions), synthetic "
             "uk1 frame 0 with its default-OES detections, the windows read "
             f"{batch or 'all'} at a time (`TrackerConfig.window_batch`); median of warm compiled runs "
             f"({args.repeats}; one, after one warm-up, from 100,000 particles). Thesis: the filter added "
             f"{thesis.PF_EXTRA_MS['every frame']:.0f} ms a frame (100 particles per track, "
             "PCL, 3.7 GHz i7).\n\n")
    text += report.md_table(["tracks \\ particles"] + [str(p) for p in args.particles],
                            [[t] + [f"{grid[(t, p)]:.1f}" for p in args.particles]
                             for t in args.tracks])
    text += ("\nThe filter part (motion, weights, best particle, resampling) vectorised over "
             "tracks against a Python loop of one compiled call per track, 100 particles:\n\n")
    text += report.md_table(["tracks", "whole step ms", "filter ms", "loop ms", "loop / vectorised"],
                            [[t, f"{v['step']:.1f}", f"{v['filter']:.1f}",
                              f"{v['filter_loop']:.1f}", f"{v['loop_ratio']:.1f}x"]
                             for t, v in loops.items()])
    base = seq["detector alone"]
    text += (f"\nRunning times along {args.sequence_frames} synthetic uk1 frames, streamed "
             f"frame by frame as `broccoli-jax track` runs (default OES model, 16 track "
             f"slots x 100 particles), ms per frame, median of {args.repeats} warm passes. "
             f"Thesis: the filter added {thesis.PF_EXTRA_MS['every frame']:.0f} ms with the "
             f"detector on every frame, {thesis.PF_EXTRA_MS['every second frame']:.0f} ms "
             f"with it on every second frame.\n\n")
    text += report.md_table(["", "ms per frame", "added to the detector alone"],
                            [[k, f"{v:.1f}", "" if k == "detector alone" else f"{v - base:+.1f}"]
                             for k, v in seq.items()])
    report.publish(args.out, "tracker_speed", text,
                   {"grid": {f"{t}x{p}": v for (t, p), v in grid.items()},
                    "loop": {str(t): v for t, v in loops.items()}, "sequence": seq})
    return 0


if __name__ == "__main__":
    sys.exit(main())
