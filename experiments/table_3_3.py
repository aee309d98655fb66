"""Table 3.3 and Figure 3.12: AP at IoU 0.5 and mAP over IoU 0.50:0.05:0.95 for every
train x test pair of uk1, uk2, spain and each clustering (75/25 split on the same set),
with means and standard deviations as in the thesis; PR curves per IoU threshold.

    python -m experiments.table_3_3 [--frames 300] [--methods oes fec eac orgs]
        [--features vfh+shape]

``--features vfh+shape`` (past the thesis) adds the segment size and shape block to
VFH and writes ``table_3_3_shape`` and ``fig_3_12_shape.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from experiments import protocol, report, thesis

SETS = ("uk1", "uk2", "spain")


def run(frames: int, methods, out: Path, *, cache: bool = True, progress: bool = True,
        features: str = "vfh") -> dict:
    import matplotlib.pyplot as plt

    from broccoli_jax.evaluate import average_precisions, score_candidates_set
    from broccoli_jax.plot import plot_pr_curves

    data = {p: protocol.render(p, frames, progress=progress) for p in SETS}
    ap, mp, curves = {}, {}, {}
    for method in methods:
        C, gamma = protocol.hyperparameters(method, features=features)
        sets = protocol.synthetic_sets(data, method, out, cache=cache, progress=progress,
                                     features=features)
        for train in SETS:
            for test in SETS:
                model, test_set = protocol.train_test(sets, train, test, C=C, gamma=gamma)
                rec = score_candidates_set(test_set, model)
                aps = average_precisions(rec)
                ap[(method, test, train)], mp[(method, test, train)] = aps[0], float(np.mean(aps))
                if test in ("uk1", "spain") and train == "uk1":
                    curves[f"{method.upper()} {train} v {test}"] = rec
                report.log(f"{method} train {train} test {test}: AP50 {aps[0]:.3f} "
                           f"mAP {np.mean(aps):.3f}")
    suffix = report.feature_suffix(features)
    text = report.header("Table 3.3: AP@0.5 and mAP@[.5:.95] (synthetic fields)"
                         + (", VFH + shape features" if suffix else ""))
    text += (f"\n{frames} frames per preset (seeds {protocol.SEEDS}); rows: test set, columns: "
             f"training set; same set = 75/25 frame split. Ground-truth heads of >= "
             f"{protocol.MIN_GT_POINTS} points. Each cell: ours (thesis, real data).\n")
    summary = {}
    for name, table, ref in (("AP@0.5", ap, thesis.TABLE_3_3_AP),
                             ("mAP@[.5:.95]", mp, thesis.TABLE_3_3_MAP)):
        head = ["test \\ train"] + [f"{m.upper()} {tr}" for m in methods for tr in SETS]
        rows = [[te] + [f"{report.pct(table[(m, te, tr)])} ({ref[(m, te, tr)]:.1f})"
                        for m in methods for tr in SETS] for te in SETS]
        means = {(m, tr): np.mean([table[(m, te, tr)] for te in SETS]) for m in methods
                 for tr in SETS}
        rows.append(["mean μ"] + [report.pct(means[(m, tr)]) for m in methods for tr in SETS])
        ms = []
        for m in methods:
            mu = [means[(m, tr)] for tr in SETS]
            # thesis: mean of the means; std of all nine cells (its sigma matches that)
            cells = [table[(m, te, tr)] for te in SETS for tr in SETS]
            ms.append(f"{m.upper()}: {report.pct(np.mean(mu))} : {report.pct(np.std(cells))}")
            summary[f"{name} {m}"] = {"mean": float(np.mean(mu)), "std": float(np.std(cells))}
        text += f"\n## {name}\n\n" + report.md_table(head, rows)
        text += "\nmean of means : std — " + ", ".join(ms) + "\n"
    fig = plot_pr_curves(curves, ncols=4)
    fig.suptitle("PR curves per IoU threshold (Fig. 3.12), synthetic fields", fontsize=10)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / f"fig_3_12{suffix}.png", dpi=100)
    plt.close(fig)
    text += f"\n![PR curves](fig_3_12{suffix}.png)\n"
    res = {"ap50": {" ".join(k): v for k, v in ap.items()},
           "map": {" ".join(k): v for k, v in mp.items()}, "summary": summary}
    report.publish(out, f"table_3_3{suffix}", text, res)
    return res


def main(argv=None) -> int:
    return report.synthetic_main(__doc__, run, argv, features=True)


if __name__ == "__main__":
    sys.exit(main())
