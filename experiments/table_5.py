"""Tables 5.1-5.4: precision, recall and F1 of each detector alone (Det) and with the
particle filter (PF), for every train x test pair of uk1, uk2, spain; plus MOTA, IDF1,
identity switches and the head count, which the thesis did not report.

Same set: the SVM is trained on the first 75% of the sequence and tracks the last 25%
(a contiguous run, as tracking needs); across sets it trains on all of one sequence
and tracks all of the other. Boxes are scored per frame at IoU >= 0.5 (§5.6.2).

    .venv/bin/python experiments/table_5.py [--frames 300] [--methods oes fec eac orgs]
        [--reid-frames N] [--features vfh+shape]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import common  # noqa: E402
import thesis  # noqa: E402

SETS = ("uk1", "uk2", "spain")
CAPACITY = 16  # track slots; the synthetic fields show at most ~10 heads a frame


def tracker_config(preset: str, **changes):
    from broccoli_jax.synth import get_preset
    from broccoli_jax.track import TrackerConfig, field_velocity_px

    return TrackerConfig(capacity=CAPACITY, velocity=field_velocity_px(get_preset(preset)),
                         **changes)


def observations(frames, preset: str, *, progress: bool):
    """Observation stacked over frames (the detector config's filter and normals)."""
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.track import observation, stack_frames

    cfg = detector_config_for(preset)
    obs = [jax.device_get(observation(c.xyz, cfg))
           for c in tqdm(frames, desc=f"normals {preset}", disable=not progress)]
    return stack_frames(obs)


def measurements(cset, idx, model, *, config=None):
    """Measurements [F, K] of the cached candidates of frames ``idx`` scored by model,
    through ``Measurements.from_detections`` (the tracker's one way in) with the
    detector config's threshold (default: ``DetectorConfig``'s)."""
    import types

    import jax.numpy as jnp

    from broccoli_jax.detect import DetectorConfig
    from broccoli_jax.track import Measurements

    config = DetectorConfig() if config is None else config
    score = np.asarray(model.calibrated(model.decision(jnp.asarray(cset.features[idx]))))
    nan = np.full(score.shape, np.nan, np.float32)
    # The cached candidates carry the Detections fields the tracker reads.
    det = types.SimpleNamespace(bbox_px=cset.bbox[idx], centroid=cset.centroid[idx],
                                positive=cset.valid[idx] & (score >= config.score_threshold),
                                score=score, diameter_bbox=nan, diameter_hull=nan)
    meas = Measurements.from_detections(det)  # detected: every one of these frames
    return meas.replace(diameter=None, detected=jnp.ones(len(idx), bool))


def combinations(data: dict, sets: dict, frames: int, *, C: float, gamma: float,
                 progress: bool, cache: dict | None = None):
    """The nine train x test combinations of the tables' protocol (``run`` and the
    scripts that study them): yields (train, test, Observation [F], Measurements [F, K],
    F truths), with the SVM of ``sets[train]`` (CandidateSets) fitted with C and gamma.
    ``cache``: a dict kept between calls on the same ``data`` (several methods), so that
    the truths and each test set's observations are computed once."""
    import jax

    cache = {} if cache is None else cache
    if "truth" not in cache:
        cache["truth"] = {p: common.frame_truths(data[p]) for p in SETS}
    truth = cache["truth"]
    cut = int(round(0.75 * frames))
    for test in SETS:
        if ("obs", test) not in cache:
            cache[("obs", test)] = observations(data[test], test, progress=progress)
        obs_all = cache[("obs", test)]
        for train in SETS:
            tr = np.arange(frames)[:cut] if train == test else np.arange(frames)
            te = np.arange(frames)[cut:] if train == test else np.arange(frames)
            model = common.fit(sets[train].take(tr), C=C, gamma=gamma)
            yield (train, test, jax.tree.map(lambda x, i=te: x[i], obs_all),
                   measurements(sets[test], te, model), [truth[test][i] for i in te])


def field_of(preset: str, frames: int):
    """The synth Field (layout, camera track, heads) that ``common.render`` films."""
    import jax

    from broccoli_jax.synth import get_preset, make_field

    return make_field(jax.random.key(common.SEEDS[preset]), get_preset(preset), frames=frames)


def travel(field):
    """(the sensor's travel along the row at each of ``field``'s frames, metres f[F]; its
    tilt, degrees)."""
    return np.asarray(field.camera_y, np.float64), float(field.preset.tilt_deg)


def evaluate(key, obs, meas, truths, config, *, travel_m=None, tilt_deg: float = 0.0):
    """(Det counts, PF summary, ms per frame of the whole compiled sequence); with the
    sensor's travel the summary has the field map's count too (``field_count``)."""
    import jax

    from broccoli_jax.evaluate.tracking import detector_counts, tracking_summary
    from broccoli_jax.track import run_sequence, tracker_init

    det = detector_counts(meas, truths)
    t0 = time.perf_counter()
    _, frames = jax.block_until_ready(run_sequence(key, tracker_init(config), obs, meas,
                                                   config=config))
    ms = 1000 * (time.perf_counter() - t0) / len(truths)
    return det, tracking_summary(jax.device_get(frames), truths, min_hits=config.min_hits,
                                 travel_m=travel_m, tilt_deg=tilt_deg), ms


def run(frames: int, methods, out: Path, *, cache: bool = True, progress: bool = True,
        reid_frames: int = 0, features: str = "vfh", report_score: float | None = None) -> dict:
    """Tables 5.1-5.4; ``report_score`` None keeps TrackerConfig's default (0 is the
    thesis's rule, every track reported; the output's name says a value given)."""
    import jax

    from broccoli_jax.track import TrackerConfig
    from broccoli_jax.track.harvest import MERGE_RADIUS

    score_change = {} if report_score is None else {"report_score": report_score}
    used_score = TrackerConfig(**score_change).report_score
    data = {p: common.render(p, frames, progress=progress) for p in SETS}
    cut = int(round(0.75 * frames))
    results, cells, shared = {}, {}, {}
    for method in methods:
        C, gamma = common.hyperparameters(method, features=features)
        sets = common.synthetic_sets(data, method, out, cache=cache, progress=progress,
                                     features=features)
        for train, test, obs, meas, truths in combinations(data, sets, frames, C=C, gamma=gamma,
                                                           progress=progress, cache=shared):
            if ("travel", test) not in shared:
                shared[("travel", test)] = travel(field_of(test, frames))
            way, tilt = shared[("travel", test)]
            det, pf, ms = evaluate(jax.random.key(0), obs, meas, truths,
                                   tracker_config(test, reid_frames=reid_frames, **score_change),
                                   travel_m=way[cut:] if train == test else way, tilt_deg=tilt)
            cells[(method, test, train)] = (det, pf, ms)
            common.log(f"{method} train {train} test {test}: Det F1 {det.f1:.3f} PF F1 "
                       f"{pf['f1']:.3f} IDF1 {pf['idf1']:.3f} count {pf['count']}")
        for train in SETS:  # the results file's order: training set first
            for test in SETS:
                det, pf, ms = cells[(method, test, train)]
                results[f"{method} {train} v {test}"] = {"det": det.to_dict(), "pf": pf,
                                                         "ms_per_frame": ms}
    text = common.header("Tables 5.1-5.4: detector alone (Det) and with the particle filter "
                         "(PF), synthetic fields")
    text += (f"\n{frames} frames per preset (seeds {common.SEEDS}); columns: training set, "
             f"rows: test set; same set = train on the first {cut} frames, track the last "
             f"{frames - cut}. Boxes at IoU >= 0.5 per frame, heads of >= "
             f"{common.MIN_GT_POINTS} points. TrackerConfig defaults except capacity "
             f"{CAPACITY} and the preset's field velocity; report_score {used_score}. "
             f"Each cell: Pr / Rc / F1 ours (thesis, real data).\n")
    for method in methods:
        text += f"\n## Table {thesis.TABLE_5_NUMBER[method]}: {method.upper()}\n\n"
        rows = []
        for test in SETS:
            for kind in ("Det", "PF"):
                row = [test, kind]
                for train in SETS:
                    det, pf, _ = cells[(method, test, train)]
                    ref = thesis.TABLE_5[(method, test, train)][0 if kind == "Det" else 1]
                    p, r, f = ((det.precision, det.recall, det.f1) if kind == "Det"
                               else (pf["precision"], pf["recall"], pf["f1"]))
                    gain = f"; gain {100 * (pf['f1'] - det.f1):+.1f}" if kind == "PF" else ""
                    row.append(f"{common.pct(p)} / {common.pct(r)} / {common.pct(f)} "
                               f"({ref[0]:.1f} / {ref[1]:.1f} / {ref[2]:.1f}){gain}")
                rows.append(row)
        text += common.md_table(["test", ""] + [f"train {t}" for t in SETS], rows)
        f1s = [cells[(method, te, tr)][1]["f1"] for te in SETS for tr in SETS]
        gains = [cells[(method, te, tr)][1]["f1"] - cells[(method, te, tr)][0].f1
                 for te in SETS for tr in SETS]
        ref_f1 = [thesis.TABLE_5[(method, te, tr)][1][2] for te in SETS for tr in SETS]
        ref_gain = [thesis.TABLE_5[(method, te, tr)][1][2] - thesis.TABLE_5[(method, te, tr)][0][2]
                    for te in SETS for tr in SETS]
        text += (f"\nAverage PF F1 / gain: ours {common.pct(np.mean(f1s))} / "
                 f"{100 * np.mean(gains):+.1f}; thesis {np.mean(ref_f1):.1f} / "
                 f"{np.mean(ref_gain):+.1f}. PF improves F1 in "
                 f"{sum(g > 0 for g in gains)} of 9 combinations.\n\n")
        rows = []
        for test in SETS:
            for train in SETS:
                pf = cells[(method, test, train)][1]
                c, fc = pf["count"], pf["field_count"]
                rows.append([f"{train} v {test}", f"{pf['mota']:.3f}", f"{pf['idf1']:.3f}",
                             int(pf["num_switches"]), f"{c['tracks']} / {c['heads']}",
                             f"{100 * c['error']:+.1f}%",
                             f"{fc['heads_in_map']} / {fc['heads']}", f"{100 * fc['error']:+.1f}%"])
        text += common.md_table(["train v test", "MOTA", "IDF1", "ID switches",
                                 "tracks / heads", "count error", "field map heads / heads",
                                 "field map count error"], rows)
        errs = [cells[(method, te, tr)][1][k]["error"] for te in SETS for tr in SETS
                for k in ("count", "field_count")]
        text += (f"\nMean |count error|: tracks {100 * np.mean(np.abs(errs[0::2])):.1f}%, "
                 f"field map {100 * np.mean(np.abs(errs[1::2])):.1f}%; within 5% of the heads: "
                 f"{sum(abs(e) <= 0.05 for e in errs[0::2])} and "
                 f"{sum(abs(e) <= 0.05 for e in errs[1::2])} of 9. The field map merges "
                 f"counted tracks whose places along the row lie within "
                 f"{MERGE_RADIUS:g} m (`track.merge_heads`; past the thesis).\n")
    if reid_frames:
        text += (f"\nWith re-identification: TrackerConfig(reid_frames={reid_frames}), other "
                 "settings as above.\n")
    suffix = common.feature_suffix(features)
    if suffix:
        text += (f"\nDetector features: {features} (VFH and the segment's size and shape; "
                 "past the thesis).\n")
    name = "table_5" + ("_reid" if reid_frames else "") + suffix
    if report_score is not None:
        name += f"_score{report_score:g}"
    common.publish(out, name, text, results)
    return results


def main(argv=None) -> int:
    import argparse

    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--reid-frames", type=int, default=0,
                     help="re-identification window (0: off, the thesis); writes table_5_reid")
    own.add_argument("--report-score", type=float, default=None,
                     help="TrackerConfig.report_score (default: its default; 0 is the "
                          "thesis's rule); writes table_5..._score<X>")
    return common.synthetic_main(__doc__, run, argv, features=True, options=own)


if __name__ == "__main__":
    sys.exit(main())
