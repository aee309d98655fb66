"""Where the tracker's head count goes wrong (README, "The count from the field map"):
Table 5.1's protocol (OES), each counted track (reported on at least ``min_hits``
frames) assigned to the ground-truth head its boxes match at IoU >= 0.5 on most of its
frames. Prints, per combination: the heads, the counted tracks, those that match no
head (and how many of them lie within 6 cm of a head's true centre in the field),
second tracks of a head already counted, heads never counted, the median distance
from a matched track's field place to its head's true centre, the smallest distance
between two counted heads, and the field map's count (``track.merge_heads``).

    .venv/bin/python scripts/count_breakdown.py [--frames 300] [--features vfh]

Uses the experiments' cache (results/cache) when ``experiments/table_5.py`` has run.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import common  # noqa: E402
import table_5  # noqa: E402


def track_heads(frames, truths, counted):
    """{track id: the counted head id its boxes match on most of its frames, or None}."""
    from broccoli_jax.evaluate.tracking import box_iou_np

    votes: dict[int, Counter] = {int(k): Counter() for k in counted}
    reported, ids, box = (np.asarray(frames.reported), np.asarray(frames.id),
                          np.asarray(frames.box))
    for f, t in enumerate(truths):
        for s in np.flatnonzero(reported[f]):
            k = int(ids[f, s])
            if k not in votes:
                continue
            iou = box_iou_np(box[f, s], t.boxes[t.counted])[0]
            best = int(np.argmax(iou)) if len(iou) else -1
            votes[k][int(t.ids[t.counted][best]) if best >= 0 and iou[best] >= 0.5 else None] += 1
    return {k: max((h for h in v if h is not None), key=lambda h: v[h], default=None)
            for k, v in votes.items()}


def main() -> None:
    import jax

    from broccoli_jax.evaluate.tracking import field_heads
    from broccoli_jax.track import run_sequence, tracker_init

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--features", choices=("vfh", "vfh+shape"), default="vfh")
    args = ap.parse_args()
    data = {p: common.render(p, args.frames, progress=False) for p in table_5.SETS}
    C, gamma = common.hyperparameters("oes", features=args.features)
    cands = common.synthetic_sets(data, "oes", common.RESULTS, cache=True, progress=True,
                                  features=args.features)
    cut = int(round(0.75 * args.frames))
    fields = {}  # test set -> (travel, tilt, true head centres by id): one field each
    for train, test, obs, meas, truths in table_5.combinations(data, cands, args.frames, C=C,
                                                               gamma=gamma, progress=True):
        config = table_5.tracker_config(test)
        _, frames = run_sequence(jax.random.key(0), tracker_init(config), obs, meas,
                                 config=config)
        frames = jax.device_get(frames)
        if test not in fields:
            field = table_5.field_of(test, args.frames)
            fields[test] = (*table_5.travel(field),
                            {r["id"]: np.array([r["x"], r["y"]]) for r in field.head_table()})
        way, tilt, centre = fields[test]
        way = way[cut:] if train == test else way
        ids, n = np.unique(np.asarray(frames.id)[np.asarray(frames.reported)], return_counts=True)
        counted = ids[n >= config.min_hits]
        heads = {int(i) for t in truths for i in t.ids[t.counted]}
        owner = track_heads(frames, truths, counted)
        places = {h.track_id: np.array([h.field_x_m, h.field_y_m])
                  for h in field_heads(frames, counted, travel_m=way, tilt_deg=tilt,
                                       merge_radius=0.0)}
        true = {i: c for i, c in centre.items() if i in heads}
        centres = np.array(list(true.values()))
        first = {}
        for k in sorted(owner, key=lambda k: int(np.flatnonzero(
                (np.asarray(frames.id) == k).any(1))[0])):
            if owner[k] is not None:
                first.setdefault(owner[k], k)
        unmatched = [k for k in owner if owner[k] is None]
        near = sum(np.hypot(*(centres - places[k]).T).min() < 0.06
                   for k in unmatched if k in places and np.isfinite(places[k]).all())
        err = [np.hypot(*(places[k] - true[h])) for k, h in owner.items()
               if h is not None and k in places and np.isfinite(places[k]).all()]
        gap = np.hypot(*(centres[:, None] - centres[None]).transpose(2, 0, 1))
        np.fill_diagonal(gap, np.inf)
        n_map = len(field_heads(frames, counted, travel_m=way, tilt_deg=tilt))
        print(f"{train:5s} v {test:5s}: {len(heads)} heads, {len(counted)} counted tracks; "
              f"no head {len(unmatched)} ({near} within 6 cm of one), second track "
              f"{sum(h is not None for h in owner.values()) - len(first)}, heads never "
              f"counted {len(heads - set(first))}; place error median "
              f"{100 * np.median(err):.1f} cm; closest heads {gap.min():.3f} m; field map "
              f"{n_map} heads ({(n_map - len(heads)) / len(heads):+.1%})", flush=True)


if __name__ == "__main__":
    main()
