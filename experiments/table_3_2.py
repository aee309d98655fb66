"""Table 3.2: precision, recall and F1 of the four clusterings, UK v UK, UK v Spain,
Spain v Spain, Spain v UK (UK = uk1 + uk2; 75/25 split on the same set, 100%/100%
across sets), at confidence 0.5 and IoU 0.5, with the thesis's numbers beside ours.

    python -m experiments.table_3_2 [--frames 300] [--methods oes fec eac orgs]
        [--features vfh+shape|points] [--realtime]

``--features vfh+shape`` (past the thesis) adds the segment size and shape block to
VFH and writes ``table_3_2_shape``; ``--features points``, the point classifier in place
of VFH and the SVM, ``table_3_2_points``; ``--realtime`` runs the real-time detector
(``DetectorConfig.realtime``, every 2nd row and column) and writes
``table_3_2_realtime``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments import protocol, report, thesis


def run(frames: int, methods, out: Path, *, cache: bool = True, progress: bool = True,
        features: str = "vfh", realtime: bool = False) -> dict:
    from broccoli_jax.evaluate import CandidateSet, precision_recall_f1, score_candidates_set

    data = {p: protocol.render(p, frames, progress=progress) for p in ("uk1", "uk2", "spain")}
    results = {}
    for method in methods:
        C, gamma = protocol.hyperparameters(method, features=features)
        sets = protocol.synthetic_sets(data, method, out, cache=cache, progress=progress,
                                     features=features, realtime=realtime)
        named = {"UK": CandidateSet.concat([sets["uk1"], sets["uk2"]]), "Spain": sets["spain"]}
        for combo in protocol.COMBOS:
            train, test = combo.split(" v ")
            model, test_set = protocol.train_test(named, train, test, C=C, gamma=gamma)
            rec = score_candidates_set(test_set, model)
            p, r, f1 = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
            results[f"{method} {combo}"] = {"precision": p, "recall": r, "f1": f1,
                                            "n_gt": rec.n_gt, "n_train": model.meta["n_train"]}
            report.log(f"{method} {combo}: P {p:.3f} R {r:.3f} F1 {f1:.3f}")
    rows = []
    for key, v in results.items():
        method, combo = key.split(" ", 1)
        t = thesis.TABLE_3_2[(method, combo)]
        rows.append([method.upper(), combo, report.pct(v["precision"]), report.pct(v["recall"]),
                     report.pct(v["f1"]), f"{t[0]:.1f}", f"{t[1]:.1f}", f"{t[2]:.1f}",
                     v["n_gt"]])
    suffix = report.feature_suffix(features)
    text = report.header("Table 3.2: precision, recall, F1 (synthetic fields)"
                         + {"vfh+shape": ", VFH + shape features",
                            "points": ", point classifier"}.get(features, "")
                         + (", real-time detector" if realtime else ""))
    text += (f"\n{frames} frames per synthetic preset (seeds {protocol.SEEDS}); confidence 0.5, "
             f"IoU 0.5; ground-truth heads of >= {protocol.MIN_GT_POINTS} visible points. "
             "Ours on synthetic fields, the thesis's on the real UK/Spain sets: a "
             "stand-in, not the same data."
             + report.feature_note(features)
             + (" The real-time detector: every 2nd row and column (DetectorConfig."
                "realtime), its labels carried back to the full grid." if realtime else "")
             + "\n\n")
    text += report.md_table(["method", "train v test", "P", "R", "F1", "thesis P", "thesis R",
                             "thesis F1", "heads"], rows)
    report.publish(out, f"table_3_2{suffix}{'_realtime' if realtime else ''}", text, results)
    return results


def main(argv=None) -> int:
    return report.synthetic_main(__doc__, run, argv, features=True, realtime=True)


if __name__ == "__main__":
    sys.exit(main())
