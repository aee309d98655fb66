"""The tracker's motion noise and likelihood power fitted by gradient descent, against
the hand-set values, on held-out frames (past the thesis, which set them by hand).

The SVM (OES) and the fit use the first 75% of the uk1 sequence: the filter runs on
windows of it and Adam follows the gradient of the prediction loss
(``track.learn``). The fitted, the hand-set (``TrackerConfig`` defaults) and the thesis's
eq. 5.10 (likelihood power 1, the fit's start) parameters then track the last 25%, and
whole new fields of the same preset, which neither saw, with several seeds each: F1
(boxes at IoU >= 0.5), IDF1, the prediction loss and the head count, and the paired
differences per held-out part.

    python -m experiments.fit_tracker [--frames 300] [--steps 30] [--windows 4]
        [--fields 4] [--field-frames 100]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from experiments import protocol, report

FIELD_SEED = 2000  # held-out fields: seeds FIELD_SEED, FIELD_SEED + 1, ...


def evaluate(obs, meas, truths, config, *, seeds: int) -> dict:
    """Mean and std over seeds of F1, IDF1, prediction loss and count error."""
    import jax

    from broccoli_jax.evaluate.tracking import tracking_summary
    from broccoli_jax.track import run_sequence, tracker_init
    from broccoli_jax.track.learn import prediction_loss

    tb, tv = protocol.truth_arrays(truths)
    rows = {"f1": [], "idf1": [], "loss": [], "count_error": [], "num_switches": []}
    for s in range(seeds):
        _, fr = run_sequence(jax.random.key(100 + s), tracker_init(config), obs, meas,
                             config=config)
        fr = jax.device_get(fr)
        summ = tracking_summary(fr, truths, min_hits=config.min_hits)
        rows["f1"].append(summ["f1"])
        rows["idf1"].append(summ["idf1"])
        rows["num_switches"].append(summ["num_switches"])
        rows["count_error"].append(summ["count"]["error"])
        rows["loss"].append(float(prediction_loss(fr.predicted, fr.predicted_valid, tb, tv)))
    return {k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "values": v}
            for k, v in rows.items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="uk1")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--windows", type=int, default=4, help="training windows")
    ap.add_argument("--window", type=int, default=20, help="frames per training window")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--seeds", type=int, default=3, help="held-out runs per parameter set")
    ap.add_argument("--fields", type=int, default=4, help="held-out fields of new seeds")
    ap.add_argument("--field-frames", type=int, default=100, help="frames per held-out field")
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    import jax
    import matplotlib.pyplot as plt

    from broccoli_jax.track.learn import fit_tracker

    preset, progress = args.preset, not args.quiet
    frames = protocol.render(preset, args.frames, progress=progress)
    cut = int(round(0.75 * args.frames))
    cset = protocol.synthetic_sets({preset: frames}, "oes", args.out, cache=not args.no_cache,
                                 progress=progress)[preset]
    C, gamma = protocol.hyperparameters("oes")
    model = protocol.fit(cset.take(np.arange(cut)), C=C, gamma=gamma)
    obs_all = protocol.observations(frames, preset, progress=progress)
    truths = protocol.frame_truths(frames)

    if args.window * args.windows > cut:
        raise SystemExit(f"{args.windows} windows of {args.window} frames do not fit in the "
                         f"{cut} training frames")
    starts = np.linspace(0, cut - args.window, args.windows).astype(int)
    train = []
    for s in starts:
        idx = np.arange(s, s + args.window)
        train.append((jax.tree.map(lambda x, i=idx: x[i], obs_all),
                      protocol.measurements(cset, idx, model),
                      *protocol.truth_arrays([truths[i] for i in idx])))
    hand = protocol.tracker_config(preset)
    thesis_cfg = hand.replace(likelihood_power=1.0)
    t0 = time.perf_counter()
    fit = fit_tracker(jax.random.key(0), train, config=thesis_cfg, steps=args.steps,
                      learning_rate=args.lr, progress=progress)
    fit_s = time.perf_counter() - t0
    fitted_cfg = fit.config(thesis_cfg)

    sets = {"thesis eq. 5.10 (fit start)": thesis_cfg, "hand-set (TrackerConfig defaults)": hand,
            "fitted by gradient": fitted_cfg}
    te = np.arange(cut, args.frames)
    held_out = {f"frames {cut}-{args.frames - 1}": (
        jax.tree.map(lambda x: x[te], obs_all), protocol.measurements(cset, te, model),
        [truths[i] for i in te])}
    for k in range(args.fields):
        seed = FIELD_SEED + k
        fr_k = protocol.render(preset, args.field_frames, progress=progress, seed=seed)
        cs_k = protocol.preset_set(f"{preset}_s{seed}", preset, fr_k, "oes", args.out,
                                 cache=not args.no_cache, progress=progress)
        held_out[f"field seed {seed}"] = (
            protocol.observations(fr_k, preset, progress=progress),
            protocol.measurements(cs_k, np.arange(len(fr_k)), model),
            protocol.frame_truths(fr_k))
    res = {name: {} for name in sets}
    for part, (obs, meas, held) in held_out.items():
        for name, cfg in sets.items():
            res[name][part] = evaluate(obs, meas, held, cfg, seeds=args.seeds)
            report.log(f"{part}, {name}: F1 {res[name][part]['f1']['mean']:.3f} IDF1 "
                       f"{res[name][part]['idf1']['mean']:.3f} loss "
                       f"{res[name][part]['loss']['mean']:.3f}")

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.plot(np.arange(len(fit.losses)), fit.losses, marker=".")
    a.set(xlabel="Adam step", ylabel="training loss (1 - IoU of predictions)",
          title=f"Learning curve ({args.windows} x {args.window} frames, {preset})")
    for k, v in fit.history.items():
        b.plot(np.arange(len(v)), v / v[0], label=f"{k} (start {v[0]:g})")
    b.set(xlabel="Adam step", ylabel="value / start", title="Parameters")
    b.legend(fontsize=8)
    report.save_figure(fig, args.out, "fit_tracker.png")

    text = report.header("Tracker parameters fitted by gradient descent")
    parts = list(held_out)
    text += (f"\nOES on {preset} ({args.frames} frames, seed {protocol.SEEDS[preset]}). Fit: "
             f"{args.windows} windows of {args.window} frames from frames 0-{cut - 1} (the "
             f"SVM's training frames), {args.steps} Adam steps at learning rate {args.lr} "
             f"on the log-parameters, starting from the thesis's likelihood power 1 with "
             f"our noise values; {fit_s:.0f} s. Held out: frames {cut}-{args.frames - 1} of "
             f"the same field and {args.fields} fields of {args.field_frames} frames that "
             f"neither the SVM nor the fit saw (seeds {FIELD_SEED}-"
             f"{FIELD_SEED + args.fields - 1}); {args.seeds} filter seeds each, mean ± std. "
             f"Loss: 1 - IoU of the filter's predictions (before each frame's detections) "
             f"with the nearest head.\n\n")
    text += report.md_table(
        ["parameters", "position noise (px)", "velocity noise (px/frame)", "likelihood power"],
        [[name, f"{cfg.position_noise:.2f}", f"{cfg.velocity_noise:.2f}",
          f"{cfg.likelihood_power:.2f}"] for name, cfg in sets.items()])
    rows = []
    for part in parts:
        for name in sets:
            r = res[name][part]
            rows.append([part, name, f"{r['loss']['mean']:.3f} ± {r['loss']['std']:.3f}",
                         f"{report.pct(r['f1']['mean'])} ± {report.pct(r['f1']['std'])}",
                         f"{report.pct(r['idf1']['mean'])} ± {report.pct(r['idf1']['std'])}",
                         f"{np.mean(r['num_switches']['values']):.1f}",
                         f"{100 * r['count_error']['mean']:+.1f}%"])
    text += "\n" + report.md_table(["held out", "parameters", "loss", "F1 (%)", "IDF1 (%)",
                                    "ID switches", "count error"], rows)
    fitted = "fitted by gradient"
    rows, paired = [], {}
    for name in sets:
        if name == fitted:
            continue
        d = {m: np.array([res[fitted][p][m]["mean"] - res[name][p][m]["mean"] for p in parts])
             for m in ("loss", "f1", "idf1")}
        paired[name] = {m: v.tolist() for m, v in d.items()}
        rows.append([name, f"{d['loss'].mean():+.3f} ({(d['loss'] < 0).sum()}/{len(parts)})",
                     f"{100 * d['f1'].mean():+.1f} ({(d['f1'] > 0).sum()}/{len(parts)})",
                     f"{100 * d['idf1'].mean():+.1f} ({(d['idf1'] > 0).sum()}/{len(parts)})"])
    text += (f"\nFitted minus each other set, mean over the {len(parts)} held-out parts "
             f"(in brackets: parts where the fitted parameters are better):\n\n")
    text += report.md_table(["against", "Δ loss", "Δ F1 (pts)", "Δ IDF1 (pts)"], rows)
    text += (f"\nTraining loss {fit.losses[0]:.3f} at the start, {fit.losses[-1]:.3f} at the "
             f"last step. Figure: fit_tracker.png.\n")
    report.publish(args.out, "fit_tracker", text, {
        "fit": {"params": fit.params.to_dict(), "losses": fit.losses.tolist(),
                "history": {k: v.tolist() for k, v in fit.history.items()}, "seconds": fit_s},
        "held_out": res, "paired": paired, "configs": {k: v.to_dict() for k, v in sets.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
