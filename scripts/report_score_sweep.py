"""How ``TrackerConfig.report_score`` moves the filter's F1 gain over the detector alone
(README, "Tables 5.1-5.4"): Table 5.1's protocol (OES, train x test over uk1, uk2,
spain), the filter run once per combination with every track reported (0, the thesis's
rule), then each threshold applied to what it reported. That is exact: the threshold
only decides which tracks are reported, never what they do
(``tests/track/test_tracker.py``). Beside it, the detector alone with its own threshold
raised to the same score: what a higher threshold gives without the filter.

    .venv/bin/python scripts/report_score_sweep.py [--seed 1000] [--frames 300]
        [--scores 0.5 0.6 0.65 0.7 0.75 0.8]

``--seed 1000`` renders the development fields (every preset with seed 1000, the
fields the default models and C, gamma come from; cached as ``dev1000_*``), on which the
default was chosen; ``--seed experiments`` the experiments' own fields (seeds 0-2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import common  # noqa: E402
import table_5  # noqa: E402


def main() -> None:
    import jax

    from broccoli_jax.evaluate.tracking import box_counts, count_heads, detector_counts
    from broccoli_jax.track import run_sequence, tracker_init

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", default="1000", help="a field seed, or 'experiments'")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--scores", type=float, nargs="+", default=[0.5, 0.6, 0.65, 0.7, 0.75, 0.8])
    args = ap.parse_args()
    seed = None if args.seed == "experiments" else int(args.seed)
    sets_ = table_5.SETS
    data = {p: common.render(p, args.frames, progress=False, seed=seed) for p in sets_}
    C, gamma = common.hyperparameters("oes")
    cands = {p: common.preset_set(p if seed is None else f"dev{seed}_{p}", p, data[p], "oes",
                                  common.RESULTS, cache=True, progress=True) for p in sets_}
    gains = {s: [] for s in [0.0] + args.scores}
    counts = {s: [] for s in gains}
    det_gains = {s: [] for s in gains}
    for train, test, obs, meas, truths in table_5.combinations(data, cands, args.frames, C=C,
                                                               gamma=gamma, progress=True):
        config = table_5.tracker_config(test, report_score=0.0)
        _, fr = run_sequence(jax.random.key(0), tracker_init(config), obs, meas,
                             config=config)
        fr = jax.device_get(fr)
        det_f1 = detector_counts(meas, truths).f1
        line = f"{train:5s} v {test:5s}: Det F1 {100 * det_f1:.1f}; PF gain"
        reported, score, box, ids = (np.asarray(a) for a in (fr.reported, fr.score, fr.box, fr.id))
        for s in gains:
            rep = reported & (score >= s)
            gains[s].append(box_counts([box[f][rep[f]] for f in range(len(truths))], truths).f1
                            - det_f1)
            seen, n = np.unique(ids[rep], return_counts=True)
            counts[s].append(count_heads([seen[n >= config.min_hits]], truths)["error"])
            raised = meas.replace(valid=meas.valid & (meas.score >= s))
            det_gains[s].append(detector_counts(raised, truths).f1 - det_f1)
            line += f" {s:g}: {100 * gains[s][-1]:+.1f} (Det {100 * det_gains[s][-1]:+.1f})"
        print(line, flush=True)
    print(f"fields: {'seeds ' + str(common.SEEDS) if seed is None else f'seed {seed}'}, "
          f"{args.frames} frames; per report_score: the filter's mean F1 gain over the "
          "detector alone (at 0.5), worst, combinations improved, mean |count error|; the "
          "detector alone at that threshold: mean F1 change, combinations improved")
    for s, g in gains.items():
        d = det_gains[s]
        print(f"  {s:4g}: {100 * np.mean(g):+.2f}  {100 * min(g):+.1f}  "
              f"{sum(x > 0 for x in g)}/9  {100 * np.mean(np.abs(counts[s])):.1f}%   "
              f"Det {100 * np.mean(d):+.2f}  {sum(x > 0 for x in d)}/9")


if __name__ == "__main__":
    main()
