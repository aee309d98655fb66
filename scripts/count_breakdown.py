"""Where the tracker's head count goes wrong (README, "The count from the field map"):
Table 5.1's protocol (OES), each counted track (reported on at least ``min_hits``
frames) assigned to the ground-truth head its boxes match at IoU >= 0.5 on most of its
frames. Prints, per combination: the heads, the counted tracks, those that match no
head (and how many of them lie within 6 cm of a head's true centre in the field),
second tracks of a head already counted, heads never counted, the median distance
from a matched track's field place to its head's true centre, the smallest distance
between two counted heads, and the field map's count (``track.merge_heads``).

    .venv/bin/python scripts/count_breakdown.py [--frames 300] [--features vfh]
    .venv/bin/python scripts/count_breakdown.py --demo  # make demo's sequence only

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


def breakdown(frames, truths, counted, *, travel_m, tilt_deg: float, centre: dict) -> str:
    """One line of the count's breakdown for a tracker's output ``frames`` (TrackFrame,
    [F, T, ...]), its counted track ids, the sensor's travel (metres f[F]) and tilt, and
    the true head centres in the field ({head id: (x, y) metres})."""
    from broccoli_jax.evaluate.tracking import field_heads
    from broccoli_jax.track.harvest import merge_heads

    heads = {int(i) for t in truths for i in t.ids[t.counted]}
    owner = track_heads(frames, truths, counted)
    # Each track placed once (radius 0 merges nothing); the field map merges those.
    tracks = field_heads(frames, counted, travel_m=travel_m, tilt_deg=tilt_deg,
                         merge_radius=0.0)
    places = {h.track_id: np.array([h.field_x_m, h.field_y_m]) for h in tracks}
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
    n_map = len(merge_heads(tracks))
    return (f"{len(heads)} heads, {len(counted)} counted tracks; no head {len(unmatched)} "
            f"({near} within 6 cm of one), second track "
            f"{sum(h is not None for h in owner.values()) - len(first)}, heads never counted "
            f"{len(heads - set(first))}; place error median {100 * np.median(err):.1f} cm; "
            f"closest heads {gap.min():.3f} m; field map {n_map} heads "
            f"({(n_map - len(heads)) / len(heads):+.1%})")


def demo() -> None:
    """The breakdown of ``make demo``'s sequence: its frames (written to and read back
    from a temporary folder, as the demo does), model and tracker."""
    import json
    import tempfile

    from broccoli_jax.cli import demo_tracking
    from broccoli_jax.evaluate.tracking import counted_tracks, frame_truth
    from broccoli_jax.io import iter_frames
    from broccoli_jax.synth import get_preset, write_sequence

    preset, seed, n = get_preset("uk1"), 0, 24  # the demo command's defaults
    with tempfile.TemporaryDirectory() as tmp:
        seq = write_sequence(Path(tmp) / "frames", seed, preset, frames=n, progress=False)
        clouds = [c for _, c in iter_frames(seq)]
        meta = json.loads((seq / "scene.json").read_text())
    frames, _, tc, _ = demo_tracking(clouds, preset, seed=seed)
    truths = [frame_truth(np.asarray(c.label), min_gt_points=200) for c in clouds]
    print("demo: " + breakdown(
        frames, truths, counted_tracks(frames, min_hits=tc.min_hits),
        travel_m=np.asarray(meta["camera_y_m"][:n], np.float64), tilt_deg=preset.tilt_deg,
        centre={h["id"]: np.array([h["x"], h["y"]]) for h in meta["heads"]}))


def main() -> None:
    import jax

    from broccoli_jax.evaluate.tracking import counted_tracks
    from broccoli_jax.track import run_sequence, tracker_init

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--features", choices=("vfh", "vfh+shape"), default="vfh")
    ap.add_argument("--demo", action="store_true", help="only make demo's sequence")
    args = ap.parse_args()
    if args.demo:
        demo()
        return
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
        line = breakdown(frames, truths, counted_tracks(frames, min_hits=config.min_hits),
                         travel_m=way, tilt_deg=tilt, centre=centre)
        print(f"{train:5s} v {test:5s}: {line}", flush=True)


if __name__ == "__main__":
    main()
