"""Re-identification after long occlusions (past the thesis; its chapter 6): identity
switches, IDF1 and the head count with and without it, on synthetic sequences where
heads are hidden for several frames.

For each preset the SVM (OES) trains on the first 75% of the sequence and the filter
tracks the last 25%. Half the heads (drawn by a fixed seed) are occluded once, from
when their centre passes a third of the image height, for 40% of the frames a head
takes to cross the image: their points are removed (no return) and the detector's
boxes on them dropped; the ground truth leaves them out on those frames.

    python -m experiments.reid [--frames 300] [--presets uk1 uk2 spain]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from experiments import protocol, report

REID_FRAMES = 20


def occlude(obs, meas, labels, *, velocity_rows: float, seed: int = 0, fraction: float = 0.5):
    """(obs, meas, labels) with occlusions, and the list of (head, first, last) frames."""
    import jax.numpy as jnp

    from broccoli_jax.evaluate.tracking import box_iou_np, frame_truth

    labels = np.array(labels)
    xyz, nrm = np.array(obs.xyz), np.array(obs.normals)
    valid, boxes = np.array(meas.valid), np.asarray(meas.box)
    h = labels.shape[1]
    length = max(1, int(round(0.4 * h / velocity_rows)))
    rng = np.random.default_rng(seed)
    heads = np.unique(labels[labels > 0])
    chosen = heads[rng.uniform(size=len(heads)) < fraction]
    events = []
    for g in chosen:
        frames = [f for f in range(len(labels)) if (labels[f] == g).sum() >= protocol.MIN_GT_POINTS]
        start = next((f for f in frames
                      if np.nonzero(labels[f] == g)[0].mean() >= h / 3), None)
        if start is None or start + length >= len(labels):
            continue
        for f in range(start, start + length):
            hide = labels[f] == g
            if not hide.any():
                continue
            gt = frame_truth(np.where(hide, 1, 0)).boxes
            drop = box_iou_np(boxes[f], gt)[:, 0] >= 0.3
            valid[f] &= ~drop
            xyz[f][hide], nrm[f][hide] = np.nan, np.nan
            labels[f][hide] = 0
        events.append((int(g), start, start + length - 1))
    obs = obs.replace(xyz=jnp.asarray(xyz), normals=jnp.asarray(nrm))
    return obs, meas.replace(valid=jnp.asarray(valid)), labels, events


def appearance_distances(preset: str, frames: int = 80, *, progress: bool) -> dict:
    """Chi-square distances between the window features of detections 4-8 frames
    apart, of the same head and of different heads, on the preset's development field
    (seed 1000; the shipped model): what ``reid_max_chi2`` was set from."""
    import jax
    import jax.numpy as jnp

    from broccoli_jax.describe.vfh import chi_square
    from broccoli_jax.detect import default_model, detector_config_for
    from broccoli_jax.evaluate.tracking import frame_truth, match_boxes
    from broccoli_jax.synth import iter_sequence
    from broccoli_jax.track import detect_and_observe
    from broccoli_jax.track.likelihood import window_features

    model, _ = default_model("oes", features="vfh")
    cfg = detector_config_for(preset)
    rec = []
    for f, c in enumerate(iter_sequence(jax.random.key(1000), preset, frames=frames,
                                        progress=progress)):
        o, m = detect_and_observe(c, model, cfg)
        b = np.asarray(m.box)[np.asarray(m.valid)]
        if not len(b):
            continue
        t = frame_truth(np.asarray(c.label), min_gt_points=protocol.MIN_GT_POINTS)
        _, _, _, pairs = match_boxes(b, t)
        feat = np.asarray(window_features(o.xyz, o.normals, jnp.asarray(b), samples=12)[0])
        rec += [(f, int(t.ids[g]), feat[k]) for k, g in pairs]
    same, diff = [], []
    for f1, g1, x1 in rec:
        for f2, g2, x2 in rec:
            if 4 <= f2 - f1 <= 8:
                (same if g1 == g2 else diff).append(float(chi_square(x1, x2)))
    def pct(v):
        return np.percentile(v, (5, 50, 95)).tolist() if v else [float("nan")] * 3

    return {"same": pct(same), "different": pct(diff), "pairs": [len(same), len(diff)]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--presets", nargs="+", default=["uk1", "uk2", "spain"])
    ap.add_argument("--seeds", type=int, default=3, help="tracker seeds per setting")
    ap.add_argument("--appearance-frames", type=int, default=80,
                    help="development-field frames for the appearance distances")
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    import jax
    import matplotlib.pyplot as plt

    from broccoli_jax.evaluate.tracking import frame_truth, tracking_summary
    from broccoli_jax.track import run_sequence, tracker_init

    progress = not args.quiet
    cut = int(round(0.75 * args.frames))
    settings = {"no re-identification (thesis)": {},
                f"re-identification ({REID_FRAMES} frames)": {"reid_frames": REID_FRAMES}}
    res, events_all = {}, {}
    for p in args.presets:
        frames = protocol.render(p, args.frames, progress=progress)
        cset = protocol.synthetic_sets({p: frames}, "oes", args.out, cache=not args.no_cache,
                                     progress=progress)[p]
        C, gamma = protocol.hyperparameters("oes")
        model = protocol.fit(cset.take(np.arange(cut)), C=C, gamma=gamma)
        te = np.arange(cut, args.frames)
        obs = protocol.observations([frames[i] for i in te], p, progress=progress)
        meas = protocol.measurements(cset, te, model)
        base = protocol.tracker_config(p)
        obs, meas, labels, events = occlude(obs, meas, [frames[i].label for i in te],
                                            velocity_rows=base.velocity[0])
        events_all[p] = events
        truths = [frame_truth(lab, min_gt_points=protocol.MIN_GT_POINTS) for lab in labels]
        for name, change in settings.items():
            cfg = base.replace(**change)
            runs = []
            for s in range(args.seeds):
                _, fr = run_sequence(jax.random.key(s), tracker_init(cfg), obs, meas, config=cfg)
                runs.append(tracking_summary(jax.device_get(fr), truths, min_hits=cfg.min_hits))
            res[(p, name)] = {
                "f1": float(np.mean([r["f1"] for r in runs])),
                "idf1": float(np.mean([r["idf1"] for r in runs])),
                "switches": float(np.mean([r["num_switches"] for r in runs])),
                "tracks": float(np.mean([r["count"]["tracks"] for r in runs])),
                "heads": runs[0]["count"]["heads"],
                "count_error": float(np.mean([r["count"]["error"] for r in runs]))}
            report.log(f"{p} {name}: {res[(p, name)]}")

    appearance = {p: appearance_distances(p, args.appearance_frames, progress=progress)
                  for p in ("uk1", "spain")}
    names = list(settings)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.arange(len(args.presets))
    for i, n in enumerate(names):
        a.bar(x + (i - 0.5) * 0.38, [res[(p, n)]["switches"] for p in args.presets], 0.38,
              label=n)
        b.bar(x + (i - 0.5) * 0.38, [100 * res[(p, n)]["count_error"] for p in args.presets],
              0.38, label=n)
    for ax, yl in ((a, "identity switches"), (b, "count error (%)")):
        ax.set_xticks(x, args.presets)
        ax.set(ylabel=yl)
        ax.axhline(0, color="black", lw=0.6)
    a.legend(fontsize=8)
    a.set_title("Identity switches with long occlusions")
    b.set_title("Distinct tracks vs heads")
    report.save_figure(fig, args.out, "reid.png")

    text = report.header("Re-identification after long occlusions")
    text += (f"\nOES; SVM on the first {cut} frames of each preset, tracking the last "
             f"{args.frames - cut}, with occlusions as in the module docstring "
             f"({', '.join(f'{p}: {len(events_all[p])} events' for p in args.presets)}). "
             f"TrackerConfig defaults (O_top {protocol.tracker_config('uk1').max_misses}) "
             f"and the preset's field velocity; re-identification: reid_frames "
             f"{REID_FRAMES}, reid_gate {base.reid_gate}, reid_max_chi2 "
             f"{base.reid_max_chi2} (defaults, set before this run). Mean of "
             f"{args.seeds} tracker seeds.\n\n")
    rows = [[p, n, f"{report.pct(res[(p, n)]['f1'])}", f"{report.pct(res[(p, n)]['idf1'])}",
             f"{res[(p, n)]['switches']:.1f}",
             f"{res[(p, n)]['tracks']:.1f} / {res[(p, n)]['heads']}",
             f"{100 * res[(p, n)]['count_error']:+.1f}%"]
            for p in args.presets for n in names]
    text += report.md_table(["preset", "", "F1 (%)", "IDF1 (%)", "ID switches",
                             "tracks / heads", "count error"], rows)
    text += ("\nWhat reid_max_chi2 was set from: chi-square distances between the window "
             "features of detections 4-8 frames apart on the development fields (seed 1000, "
             f"{args.appearance_frames} frames, shipped OES model), 5th / 50th / 95th "
             "percentiles:\n\n")
    text += report.md_table(
        ["field", "same head", "different heads", "pairs (same, different)"],
        [[p, " / ".join(f"{v:.2f}" for v in a["same"]),
          " / ".join(f"{v:.2f}" for v in a["different"]), f"{a['pairs'][0]}, {a['pairs'][1]}"]
         for p, a in appearance.items()])
    text += "\nFigure: reid.png.\n"
    report.publish(args.out, "reid", text, {
        "events": events_all, "appearance": appearance,
        "results": {f"{p} | {n}": v for (p, n), v in res.items()}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
