"""The 3D motion model (depth per track) against the thesis's 2D one, on synthetic
sequences whose sensor bounces (its height oscillates, so heads grow, shrink, speed up
and slow down in the image) and on the plain presets (past the thesis, which dropped z).

The shipped OES model detects every frame once; the filter (TrackerConfig defaults,
16 slots, the preset's field velocity) then runs with the detector every frame and
every third frame, 2D and 3D, several seeds each. Scores: the prediction loss (1 - IoU
of the filter's box before each frame's detections with the nearest head; lower is
better), and F1 and IDF1 of the reported boxes.

    python -m experiments.motion3d [--frames 100] [--bounce 0.06]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from experiments import protocol, report


def detections(preset, frames: int, *, progress: bool):
    """(Observation [F], Measurements [F], FrameTruths) of the shipped detector."""
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.detect import default_model, detector_config_for
    from broccoli_jax.evaluate.tracking import frame_truth
    from broccoli_jax.synth import iter_sequence
    from broccoli_jax.track import detect_and_observe, stack_frames

    model, _ = default_model("oes", features="vfh")
    cfg = detector_config_for(preset)
    obs, meas, truths = [], [], []
    for c in tqdm(iter_sequence(jax.random.key(protocol.SEEDS[preset.name]), preset,
                                frames=frames), total=frames, desc=f"detect {preset.name}",
                  disable=not progress):
        o, m = jax.device_get(detect_and_observe(c, model, cfg))
        obs.append(o)
        meas.append(m)
        truths.append(frame_truth(np.asarray(c.label), min_gt_points=protocol.MIN_GT_POINTS))
    return stack_frames(obs), stack_frames(meas), truths


def score(obs, meas, truths, cfg, *, every: int, seeds: int) -> dict:
    import jax
    import jax.numpy as jnp

    from broccoli_jax.evaluate.tracking import tracking_summary
    from broccoli_jax.track import run_sequence, tracker_init
    from broccoli_jax.track.learn import prediction_loss

    det = jnp.arange(len(truths)) % every == 0
    meas = meas.replace(detected=det, valid=meas.valid & det[:, None])
    tb, tv = protocol.truth_arrays(truths)
    out = {"loss": [], "f1": [], "idf1": []}
    for s in range(seeds):
        _, fr = run_sequence(jax.random.key(s), tracker_init(cfg), obs, meas, config=cfg)
        fr = jax.device_get(fr)
        summ = tracking_summary(fr, truths, min_hits=cfg.min_hits)
        out["loss"].append(float(prediction_loss(fr.predicted, fr.predicted_valid, tb, tv)))
        out["f1"].append(summ["f1"])
        out["idf1"].append(summ["idf1"])
    return {k: float(np.mean(v)) for k, v in out.items()} | {
        f"{k}_std": float(np.std(v)) for k, v in out.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--preset", default="uk1")
    ap.add_argument("--bounce", type=float, default=0.06, help="m, the sensor's oscillation")
    ap.add_argument("--period", type=float, default=10.0, help="frames per oscillation")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    import matplotlib.pyplot as plt

    from broccoli_jax.synth import get_preset

    progress = not args.quiet
    base = get_preset(args.preset)
    scenes = {f"{args.preset}, sensor bouncing ±{100 * args.bounce:.0f} cm":
              base.replace(bounce=args.bounce, bounce_period=args.period),
              f"{args.preset}, level ride": base}
    res = {}
    for scene, preset in scenes.items():
        obs, meas, truths = detections(preset, args.frames, progress=progress)
        for every in (1, 3):
            for motion in ("2d", "3d"):
                cfg = protocol.tracker_config(args.preset, motion=motion)
                res[(scene, every, motion)] = score(obs, meas, truths, cfg, every=every,
                                                    seeds=args.seeds)
                report.log(f"{scene} every {every} {motion}: {res[(scene, every, motion)]}")

    fig, ax = plt.subplots(figsize=(7, 3.6))
    labels, x = [], 0
    for scene in scenes:
        for every in (1, 3):
            for i, motion in enumerate(("2d", "3d")):
                r = res[(scene, every, motion)]
                ax.bar(x + 0.4 * i, r["loss"], 0.4, yerr=r["loss_std"], capsize=2,
                       color="tab:blue" if motion == "2d" else "tab:orange",
                       label=motion.upper() if x == 0 else None)
            labels.append(f"{scene.split(', ')[1]}\ndetect every {every}")
            x += 1
    ax.set_xticks(np.arange(x) + 0.2, labels, fontsize=7)
    ax.set(ylabel="prediction loss (1 - IoU)", title="2D against 3D motion model")
    ax.legend()
    report.save_figure(fig, args.out, "motion3d.png")

    text = report.header("3D motion model against the thesis's 2D one")
    text += (f"\nShipped OES model on the first {args.frames} frames of {args.preset} (seed "
             f"{protocol.SEEDS[args.preset]}), level and with the sensor's height oscillating "
             f"±{100 * args.bounce:.0f} cm every {args.period:g} frames; TrackerConfig "
             f"defaults, {protocol.CAPACITY} slots; mean ± std over {args.seeds} seeds. Loss: "
             "1 - IoU of the prediction (before each frame's detections) with the nearest "
             "head, over every track and frame.\n\n")
    rows = []
    for (scene, every, motion), r in res.items():
        rows.append([scene, every, motion.upper(), f"{r['loss']:.3f} ± {r['loss_std']:.3f}",
                     f"{report.pct(r['f1'])} ± {report.pct(r['f1_std'])}",
                     f"{report.pct(r['idf1'])} ± {report.pct(r['idf1_std'])}"])
    text += report.md_table(["sequence", "detector every", "motion", "prediction loss",
                             "F1 (%)", "IDF1 (%)"], rows)
    text += "\nFigure: motion3d.png.\n"
    report.publish(args.out, "motion3d", text,
                   {f"{s} | every {e} | {m}": v for (s, e, m), v in res.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
