"""Where the particle filter's boxes gain and lose against the detector alone (README,
"Tables 5.1-5.4"): Table 5.1's protocol (OES), each combination's reported boxes split
into confirmed (a detection's) and predicted (between detections), with their true
positives; how many predictions follow a detection that was itself a true positive;
the true positives of the last confirmed box moved at the field's velocity instead;
and the F1 gain under stricter rules for reporting predictions.

    .venv/bin/python scripts/prediction_breakdown.py [--frames 300] [--features vfh]
        [--report-score 0]

Uses the experiments' cache (results/cache) when ``experiments/table_5.py`` has run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import common  # noqa: E402
import table_5  # noqa: E402

# (min confirmations to report a track's detection, min confirmations to report a
# prediction, most frames since the last confirmation); (1, 2, 99) is TrackerConfig's.
RULES = ((1, 2, 99), (1, 2, 1), (1, 3, 99), (1, 4, 99), (1, 8, 99), (2, 2, 99))


def _history(frames):
    """Confirmations so far and frames since the last one, per [F, T] slot."""
    ids, alive, conf = (np.asarray(frames.id), np.asarray(frames.alive),
                        np.asarray(frames.confirmed))
    count, since = np.zeros(ids.shape, int), np.zeros(ids.shape, int)
    seen, last = {}, {}
    for f in range(ids.shape[0]):
        for s in np.flatnonzero(alive[f]):
            i = int(ids[f, s])
            if conf[f, s]:
                seen[i] = seen.get(i, 0) + 1
                last[i] = f
            count[f, s], since[f, s] = seen.get(i, 0), f - last.get(i, f)
    return count, since


def breakdown(frames, truths, velocity):
    """Counts of one tracked sequence (see the module docstring)."""
    from broccoli_jax.evaluate.tracking import box_counts, box_iou_np, match_boxes

    rep, conf, box, ids = (np.asarray(frames.reported), np.asarray(frames.confirmed),
                           np.asarray(frames.box), np.asarray(frames.id))
    out = dict.fromkeys(("confirmed_tp", "confirmed_fp", "predicted_tp", "predicted_fp",
                         "after_tp", "moved_tp"), 0)
    last_box, last_frame = {}, {}

    def good(b, t):
        m = box_iou_np(b[None], t.boxes)[0]
        return bool(m.size and m.max() >= 0.5)

    for f, t in enumerate(truths):
        idx = np.flatnonzero(rep[f])
        _, _, _, pairs = match_boxes(box[f][idx], t)
        hit = np.zeros(len(idx), bool)
        hit[pairs[:, 0]] = True
        m = box_iou_np(box[f][idx], t.boxes)
        counted = hit | ~((m >= 0.5) & ~t.counted[None]).any(1)  # not on an uncounted head
        c = conf[f][idx]
        out["confirmed_tp"] += int((hit & c).sum())
        out["confirmed_fp"] += int((~hit & counted & c).sum())
        out["predicted_tp"] += int((hit & ~c).sum())
        out["predicted_fp"] += int((~hit & counted & ~c).sum())
        for j, s in enumerate(idx):
            i = int(ids[f, s])
            if not c[j] and i in last_box:
                out["after_tp"] += good(last_box[i], truths[last_frame[i]])
                moved = last_box[i] + np.tile(velocity, 2) * (f - last_frame[i])
                out["moved_tp"] += good(moved, t)
        for s in np.flatnonzero(conf[f]):
            last_box[int(ids[f, s])], last_frame[int(ids[f, s])] = box[f, s].copy(), f
    count, since = _history(frames)
    alive = np.asarray(frames.alive)
    for b, k, m in RULES:
        keep = alive & ((conf & (count >= b)) | (~conf & (count >= k) & (since <= m)))
        out[f"rule {b} {k} {m}"] = box_counts([box[f][keep[f]] for f in range(len(truths))],
                                              truths).f1
    return out


def main() -> None:
    import jax

    from broccoli_jax.evaluate.tracking import detector_counts
    from broccoli_jax.synth import get_preset
    from broccoli_jax.track import field_velocity_px, run_sequence, tracker_init

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--features", choices=("vfh", "vfh+shape"), default="vfh")
    ap.add_argument("--report-score", type=float, default=0.0,
                    help="TrackerConfig.report_score of the boxes split into confirmed and "
                    "predicted (default 0: every track reported, the thesis's rule; the "
                    "rules below ignore it)")
    args = ap.parse_args()
    sets_ = table_5.SETS
    data = {p: common.render(p, args.frames, progress=False) for p in sets_}
    C, gamma = common.hyperparameters("oes", features=args.features)
    cands = common.synthetic_sets(data, "oes", common.RESULTS, cache=True, progress=True,
                                  features=args.features)
    gains = {r: [] for r in RULES}
    for train, test, obs, meas, truths in table_5.combinations(data, cands, args.frames, C=C,
                                                               gamma=gamma, progress=True):
        # RULES vary the thesis's rule (every track reported, TrackerConfig's before
        # report_score); the confirmed / predicted split is of what report_score reports.
        config = table_5.tracker_config(test, report_score=args.report_score)
        _, frames = run_sequence(jax.random.key(0), tracker_init(config), obs, meas,
                                 config=config)
        det_f1 = detector_counts(meas, truths).f1
        b = breakdown(jax.device_get(frames), truths,
                      np.asarray(field_velocity_px(get_preset(test))))
        n_pred = b["predicted_tp"] + b["predicted_fp"]
        print(f"{train:5s} v {test:5s}: confirmed {b['confirmed_tp']} TP / "
              f"{b['confirmed_fp']} FP; predicted {b['predicted_tp']} TP / "
              f"{b['predicted_fp']} FP ({b['predicted_tp'] / max(n_pred, 1):.0%}); "
              f"after a TP detection {b['after_tp']}; moved last box {b['moved_tp']} TP",
              flush=True)
        for r in RULES:
            gains[r].append(b[f"rule {r[0]} {r[1]} {r[2]}"] - det_f1)
    print("F1 gain over the detector alone, per combination (as above), by reporting rule "
          "(confirmations to report a detection, to report a prediction; most frames since "
          "the last confirmation):")
    for r, g in gains.items():
        print(f"  {r}: " + " ".join(f"{100 * x:+.1f}" for x in g)
              + f" | mean {100 * np.mean(g):+.2f}")


if __name__ == "__main__":
    main()
