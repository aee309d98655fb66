"""Figures 5.5 and 5.6: tracking F1 and milliseconds per frame against the number of
particles per track (10 to 10,000), OES detector, uk1 (train on the first 75% of the
sequence, track the last 25%). Several seeds per count run as one vmapped program.

    python -m experiments.fig_5_5 [--frames 300] [--seeds 2] [--sweep-frames 25]
        [--particles 10 20 50 100 200 500 1000 2000 5000 10000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from experiments import protocol, report

PARTICLES = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000)


def sweep(obs, meas, truths, particles, *, seeds: int, preset: str, progress: bool):
    """{P: {"f1": [per seed], "ms_per_frame": ms of one seed's frame}}."""
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.evaluate.tracking import tracking_summary
    from broccoli_jax.track import run_sequence, tracker_init

    out = {}
    for p in tqdm(particles, desc="particles", disable=not progress):
        cfg = protocol.tracker_config(preset, particles=p)
        init = tracker_init(cfg)
        run = jax.jit(jax.vmap(lambda k, c=cfg, i=init: run_sequence(k, i, obs, meas,
                                                                      config=c)[1]))
        keys = jax.random.split(jax.random.key(p), seeds)
        jax.block_until_ready(run(keys))  # compile (and warm) once
        t0 = time.perf_counter()
        frames = jax.device_get(jax.block_until_ready(run(jax.random.split(keys[0], seeds))))
        ms = 1000 * (time.perf_counter() - t0) / (len(truths) * seeds)
        f1 = [tracking_summary(jax.tree.map(lambda x, s=s: x[s], frames), truths,
                               min_hits=cfg.min_hits)["f1"] for s in range(seeds)]
        out[p] = {"f1": f1, "ms_per_frame": ms}
        report.log(f"P={p}: F1 {np.mean(f1):.4f} ± {np.std(f1):.4f}, {ms:.1f} ms/frame")
    return out


def plateau(res, tol: float = 0.005):
    """The smallest count whose mean F1 is within ``tol`` of the best mean."""
    best = max(np.mean(v["f1"]) for v in res.values())
    return min(p for p, v in res.items() if np.mean(v["f1"]) >= best - tol)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--sweep-frames", type=int, default=25,
                    help="track only the first N frames of the test run (the cost grows "
                    "with frames x seeds x particles: 10,000 particles take about 1 s a "
                    "frame here)")
    ap.add_argument("--particles", type=int, nargs="+", default=list(PARTICLES))
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    import jax
    import matplotlib.pyplot as plt

    from broccoli_jax.evaluate.tracking import detector_counts

    preset, progress = "uk1", not args.quiet
    frames = protocol.render(preset, args.frames, progress=progress)
    cut = int(round(0.75 * args.frames))
    data = {preset: frames}
    cset = protocol.synthetic_sets(data, "oes", args.out, cache=not args.no_cache,
                                 progress=progress)[preset]
    C, gamma = protocol.hyperparameters("oes")
    model = protocol.fit(cset.take(np.arange(cut)), C=C, gamma=gamma)
    te = np.arange(cut, min(args.frames, cut + args.sweep_frames))
    obs = jax.tree.map(lambda x: x[te], protocol.observations(frames, preset, progress=progress))
    meas = protocol.measurements(cset, te, model)
    truths = protocol.frame_truths([frames[i] for i in te])
    det = detector_counts(meas, truths)
    res = sweep(obs, meas, truths, args.particles, seeds=args.seeds, preset=preset,
                progress=progress)
    knee = plateau(res)

    ps = np.array(sorted(res))
    mean = np.array([np.mean(res[p]["f1"]) for p in ps])
    std = np.array([np.std(res[p]["f1"]) for p in ps])
    ms = np.array([res[p]["ms_per_frame"] for p in ps])
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.errorbar(ps, 100 * mean, yerr=100 * std, marker="o", capsize=3, label="PF")
    a.axhline(100 * det.f1, color="gray", ls="--", label="detector alone")
    a.axvline(knee, color="tab:green", ls=":", label=f"within 0.5 of best: {knee}")
    a.set(xscale="log", xlabel="particles per track", ylabel="F1 (%)",
          title="Fig. 5.5: F1 against particles (OES, uk1)")
    a.legend()
    b.plot(ps, ms, marker="o")
    b.set(xscale="log", yscale="log", xlabel="particles per track",
          ylabel="ms per frame (tracker only)", title="Fig. 5.6: cost against particles")
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "fig_5_5.png", dpi=120)

    text = report.header("Figures 5.5/5.6: tracking F1 and time against particles")
    text += (f"\nOES, uk1 ({args.frames} frames, seed {protocol.SEEDS[preset]}): trained on "
             f"frames 0-{cut - 1}, tracking frames {cut}-{te[-1]}; {args.seeds} "
             f"seeds per count, one vmapped program each; capacity {protocol.CAPACITY} "
             f"tracks. ms: the whole compiled sequence per frame per seed (tracker only, "
             f"detections cached). Detector alone: F1 {report.pct(det.f1)}.\n\n")
    text += report.md_table(["particles", "F1 mean", "F1 std", "ms / frame"],
                            [[p, report.pct(np.mean(res[p]['f1'])),
                              report.pct(np.std(res[p]['f1'])), f"{res[p]['ms_per_frame']:.1f}"]
                             for p in ps])
    text += (f"\nAccuracy stops improving (mean F1 within 0.5 points of the best) at {knee} "
             f"particles. Thesis: F1 about 96% from about 120 particles; 100 used.\n")
    report.publish(args.out, "fig_5_5", text, {"det_f1": det.f1, "plateau": knee,
                                               "sweep": {str(k): v for k, v in res.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
