"""Tables 5.1-5.4: precision, recall and F1 of each detector alone (Det) and with the
particle filter (PF), for every train x test pair of uk1, uk2, spain; plus MOTA, IDF1,
identity switches and the head count, which the thesis did not report.

Same set: the SVM is trained on the first 75% of the sequence and tracks the last 25%
(a contiguous run, as tracking needs); across sets it trains on all of one sequence
and tracks all of the other. Boxes are scored per frame at IoU >= 0.5 (§5.6.2).

    python -m experiments.table_5 [--frames 300] [--methods oes fec eac orgs]
        [--reid-frames N] [--features vfh+shape|points] [--realtime]

``--realtime``: the real-time detector (``DetectorConfig.realtime``) and its
observations; writes ``table_5..._realtime``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from experiments import protocol, report, thesis


def evaluate(key, obs, meas, truths, config, *, travel_m=None, tilt_deg: float = 0.0):
    """(Det counts, PF summary, ms per frame of the whole compiled sequence); with the
    sensor's protocol.travel the summary has the field map's count too (``field_count``)."""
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
        reid_frames: int = 0, features: str = "vfh", report_score: float | None = None,
        realtime: bool = False) -> dict:
    """Tables 5.1-5.4; ``report_score`` None keeps TrackerConfig's default (0 is the
    thesis's rule, every track reported; the output's name says a value given)."""
    import jax

    from broccoli_jax.track import TrackerConfig
    from broccoli_jax.track.harvest import MERGE_RADIUS

    score_change = {} if report_score is None else {"report_score": report_score}
    used_score = TrackerConfig(**score_change).report_score
    data = {p: protocol.render(p, frames, progress=progress) for p in protocol.SETS}
    cut = int(round(0.75 * frames))
    results, cells, shared = {}, {}, {}
    for method in methods:
        C, gamma = protocol.hyperparameters(method, features=features)
        sets = protocol.synthetic_sets(data, method, out, cache=cache, progress=progress,
                                     features=features, realtime=realtime)
        for train, test, obs, meas, truths in protocol.combinations(
                data, sets, frames, C=C, gamma=gamma, progress=progress, cache=shared,
                realtime=realtime):
            if ("protocol.travel", test) not in shared:
                shared[("protocol.travel", test)] = protocol.travel(protocol.field_of(test, frames))
            way, tilt = shared[("protocol.travel", test)]
            det, pf, ms = evaluate(jax.random.key(0), obs, meas, truths,
                                   protocol.tracker_config(test, reid_frames=reid_frames, **score_change),
                                   travel_m=way[cut:] if train == test else way, tilt_deg=tilt)
            cells[(method, test, train)] = (det, pf, ms)
            report.log(f"{method} train {train} test {test}: Det F1 {det.f1:.3f} PF F1 "
                       f"{pf['f1']:.3f} IDF1 {pf['idf1']:.3f} count {pf['count']}")
        for train in protocol.SETS:  # the results file's order: training set first
            for test in protocol.SETS:
                det, pf, ms = cells[(method, test, train)]
                results[f"{method} {train} v {test}"] = {"det": det.to_dict(), "pf": pf,
                                                         "ms_per_frame": ms}
    text = report.header("Tables 5.1-5.4: detector alone (Det) and with the particle filter "
                         "(PF), synthetic fields")
    text += (f"\n{frames} frames per preset (seeds {protocol.SEEDS}); columns: training set, "
             f"rows: test set; same set = train on the first {cut} frames, track the last "
             f"{frames - cut}. Boxes at IoU >= 0.5 per frame, heads of >= "
             f"{protocol.MIN_GT_POINTS} points. TrackerConfig defaults except capacity "
             f"{protocol.CAPACITY} and the preset's field velocity; report_score {used_score}. "
             f"Each cell: Pr / Rc / F1 ours (thesis, real data).\n")
    for method in methods:
        text += f"\n## Table {thesis.TABLE_5_NUMBER[method]}: {method.upper()}\n\n"
        rows = []
        for test in protocol.SETS:
            for kind in ("Det", "PF"):
                row = [test, kind]
                for train in protocol.SETS:
                    det, pf, _ = cells[(method, test, train)]
                    ref = thesis.TABLE_5[(method, test, train)][0 if kind == "Det" else 1]
                    p, r, f = ((det.precision, det.recall, det.f1) if kind == "Det"
                               else (pf["precision"], pf["recall"], pf["f1"]))
                    gain = f"; gain {100 * (pf['f1'] - det.f1):+.1f}" if kind == "PF" else ""
                    row.append(f"{report.pct(p)} / {report.pct(r)} / {report.pct(f)} "
                               f"({ref[0]:.1f} / {ref[1]:.1f} / {ref[2]:.1f}){gain}")
                rows.append(row)
        text += report.md_table(["test", ""] + [f"train {t}" for t in protocol.SETS], rows)
        f1s = [cells[(method, te, tr)][1]["f1"] for te in protocol.SETS for tr in protocol.SETS]
        gains = [cells[(method, te, tr)][1]["f1"] - cells[(method, te, tr)][0].f1
                 for te in protocol.SETS for tr in protocol.SETS]
        ref_f1 = [thesis.TABLE_5[(method, te, tr)][1][2] for te in protocol.SETS for tr in protocol.SETS]
        ref_gain = [thesis.TABLE_5[(method, te, tr)][1][2] - thesis.TABLE_5[(method, te, tr)][0][2]
                    for te in protocol.SETS for tr in protocol.SETS]
        text += (f"\nAverage PF F1 / gain: ours {report.pct(np.mean(f1s))} / "
                 f"{100 * np.mean(gains):+.1f}; thesis {np.mean(ref_f1):.1f} / "
                 f"{np.mean(ref_gain):+.1f}. PF improves F1 in "
                 f"{sum(g > 0 for g in gains)} of 9 combinations.\n\n")
        rows = []
        for test in protocol.SETS:
            for train in protocol.SETS:
                pf = cells[(method, test, train)][1]
                c, fc = pf["count"], pf["field_count"]
                rows.append([f"{train} v {test}", f"{pf['mota']:.3f}", f"{pf['idf1']:.3f}",
                             int(pf["num_switches"]), f"{c['tracks']} / {c['heads']}",
                             f"{100 * c['error']:+.1f}%",
                             f"{fc['heads_in_map']} / {fc['heads']}", f"{100 * fc['error']:+.1f}%"])
        text += report.md_table(["train v test", "MOTA", "IDF1", "ID switches",
                                 "tracks / heads", "count error", "field map heads / heads",
                                 "field map count error"], rows)
        errs = [cells[(method, te, tr)][1][k]["error"] for te in protocol.SETS for tr in protocol.SETS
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
    suffix = report.feature_suffix(features)
    if suffix:
        text += "\n" + report.feature_note(features).strip() + "\n"
    if realtime:
        text += ("\nDetector: the real-time one (every 2nd row and column, "
                 "DetectorConfig.realtime), and the tracker's observations from its grid.\n")
    name = "table_5" + ("_reid" if reid_frames else "") + suffix + ("_realtime" if realtime else "")
    if report_score is not None:
        name += f"_score{report_score:g}"
    report.publish(out, name, text, results)
    return results


def main(argv=None) -> int:
    import argparse

    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--reid-frames", type=int, default=0,
                     help="re-identification window (0: off, the thesis); writes table_5_reid")
    own.add_argument("--report-score", type=float, default=None,
                     help="TrackerConfig.report_score (default: its default; 0 is the "
                          "thesis's rule); writes table_5..._score<X>")
    return report.synthetic_main(__doc__, run, argv, features=True, realtime=True, options=own)


if __name__ == "__main__":
    sys.exit(main())
