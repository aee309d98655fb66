"""Table 3.2: precision, recall and F1 of the four clusterings, UK v UK, UK v Spain,
Spain v Spain, Spain v UK (UK = uk1 + uk2; 75/25 split on the same set, 100%/100%
across sets), at confidence 0.5 and IoU 0.5, with the thesis's numbers beside ours.

    .venv/bin/python experiments/table_3_2.py [--frames 300] [--methods oes fec eac orgs]
        [--features vfh+shape]

``--features vfh+shape`` (past the thesis) adds the segment size and shape block to
VFH and writes ``table_3_2_shape``.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import common  # noqa: E402
import thesis  # noqa: E402

COMBOS = ("UK v UK", "UK v Spain", "Spain v Spain", "Spain v UK")


def run(frames: int, methods, out: Path, *, cache: bool = True, progress: bool = True,
        features: str = "vfh") -> dict:
    from broccoli_jax.evaluate import CandidateSet, precision_recall_f1, score_candidates_set

    data = {p: common.render(p, frames, progress=progress) for p in ("uk1", "uk2", "spain")}
    results = {}
    for method in methods:
        C, gamma = common.hyperparameters(method, features=features)
        sets = common.synthetic_sets(data, method, out, cache=cache, progress=progress,
                                     features=features)
        named = {"UK": CandidateSet.concat([sets["uk1"], sets["uk2"]]), "Spain": sets["spain"]}
        for combo in COMBOS:
            train, test = combo.split(" v ")
            model, test_set = common.train_test(named, train, test, C=C, gamma=gamma)
            rec = score_candidates_set(test_set, model)
            p, r, f1 = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
            results[f"{method} {combo}"] = {"precision": p, "recall": r, "f1": f1,
                                            "n_gt": rec.n_gt, "n_train": model.meta["n_train"]}
            common.log(f"{method} {combo}: P {p:.3f} R {r:.3f} F1 {f1:.3f}")
    rows = []
    for key, v in results.items():
        method, combo = key.split(" ", 1)
        t = thesis.TABLE_3_2[(method, combo)]
        rows.append([method.upper(), combo, common.pct(v["precision"]), common.pct(v["recall"]),
                     common.pct(v["f1"]), f"{t[0]:.1f}", f"{t[1]:.1f}", f"{t[2]:.1f}",
                     v["n_gt"]])
    suffix = common.feature_suffix(features)
    text = common.header("Table 3.2: precision, recall, F1 (synthetic fields)"
                         + (", VFH + shape features" if suffix else ""))
    text += (f"\n{frames} frames per synthetic preset (seeds {common.SEEDS}); confidence 0.5, "
             f"IoU 0.5; ground-truth heads of >= {common.MIN_GT_POINTS} visible points. "
             "Ours on synthetic fields, the thesis's on the real UK/Spain sets: a "
             "stand-in, not the same data."
             + (" Features: VFH and the segment's size and shape (describe.segment_shape; "
                "past the thesis, which classifies VFH alone)." if suffix else "") + "\n\n")
    text += common.md_table(["method", "train v test", "P", "R", "F1", "thesis P", "thesis R",
                             "thesis F1", "heads"], rows)
    common.publish(out, f"table_3_2{suffix}", text, results)
    return results


def main(argv=None) -> int:
    return common.synthetic_main(__doc__, run, argv, features=True)


if __name__ == "__main__":
    sys.exit(main())
