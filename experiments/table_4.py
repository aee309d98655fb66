"""Tables 4.1 and 4.2, Figures 4.5 and 4.8: the CNN beside OES on the synthetic fields.

For each of uk1, uk2, spain: the frames are split 75/25 (the chapter-3 split); a narrow
CNN is trained on the 75 % (25 % of it held out for validation and early stopping) for
a fixed wall-time budget, and an OES SVM on the same 75 %. Every model is then tested
on the 25 % of every preset: instance mAP@[.5:.95] (Table 4.1), semantic IoU of the
broccoli class (Table 4.2), and P / R / F1 at IoU 0.5.

    python -m experiments.table_4 [--frames 300] [--minutes 20] [--width 8]

Trained models are kept in OUT/cache/, named by a digest of every setting that changes
them, the budget included: a rerun with the same settings only evaluates, and other
settings train anew; ``--no-cache`` recomputes everything. Their checkpoints are named
without the budget, so an interrupted training resumes and a rerun with a larger
``--minutes`` (or ``--epochs``) extends the run it finds instead of starting again (a
30-minute run is then the 20-minute one trained 10 minutes more, as one uninterrupted
30-minute run would be); a smaller budget than the checkpoint's trains anew beside it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from experiments import protocol, report, thesis

SETS = ("uk1", "uk2", "spain")


def cell_text(c: dict) -> str:
    """A ``protocol.score_detector`` cell as "P / R / **F1**; mAP; IoU" (%)."""
    return "{} / {} / **{}**; {}; {}".format(*(report.pct(c[k]) for k in (
        "precision", "recall", "f1", "map", "iou")))


def probability_figure(model, cloud, path: Path, *, config=None) -> None:
    """Fig. 4.8: the CNN's broccoli probability on one frame, with its uncertain band."""
    import matplotlib.pyplot as plt

    from broccoli_jax.cnn.infer import probabilities
    from broccoli_jax.plot import show_probability

    prob = np.asarray(probabilities(model, cloud.xyz, config=config))
    fig, ax = plt.subplots(figsize=(7, 5.5))
    show_probability(prob, truth=np.asarray(cloud.label) > 0, ax=ax)
    ax.set_title("CNN (trained on spain), a spain test frame (Fig. 4.8)\nwhite: p = 0.5 "
                 "contour; magenta: 0.25 < p < 0.75; cyan dashed: ground truth", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args) -> dict:
    import matplotlib.pyplot as plt

    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.plot import plot_learning_curves, plot_pr_curves

    out = args.out
    data = {p: protocol.render(p, args.frames, progress=not args.quiet) for p in SETS}
    splits = {p: protocol.split(len(f)) for p, f in data.items()}
    models = {p: protocol.cnn_model(p, data[p], splits[p][0], args, out) for p in SETS}
    sets = protocol.synthetic_sets({p: [data[p][i] for i in splits[p][0]] for p in SETS},
                                 "oes", out, cache=not args.no_cache, progress=not args.quiet)
    C, gamma = protocol.hyperparameters("oes")
    oes = {p: protocol.fit(sets[p], C=C, gamma=gamma) for p in SETS}
    # How each CNN is run: its own config, with --tta if asked.
    run_as = {p: models[p].config.replace(tta=args.tta) for p in SETS}
    cells, curves = {}, {}
    for train in SETS:
        for test in SETS:
            frames = [data[test][i] for i in splits[test][1]]
            for method, model, config in (
                    ("cnn", models[train], run_as[train]),
                    ("oes", oes[train], detector_config_for(test, method="oes"))):
                cells[(method, test, train)], rec = protocol.score_detector(frames, model, config)
                if train == test == "spain":
                    curves[f"{method.upper()} spain v spain"] = rec
                c = cells[(method, test, train)]
                report.log(f"{method} train {train} test {test}: mAP {c['map']:.3f} "
                           f"IoU {c['iou']:.3f} F1 {c['f1']:.3f}")
    tta = (" The CNN is tested with test-time augmentation (`--tta`): its probabilities are "
           "the mean of those of each frame and of the frame turned 180 degrees.") if args.tta else ""
    text = report.header("Tables 4.1 and 4.2: the CNN beside OES (synthetic fields)")
    text += (f"\n{args.frames} frames per preset (seeds {protocol.SEEDS}), the chapter-3 75/25 "
             f"split; every model tested on the 25 % of each preset. CNN: width "
             f"{args.width} (thesis: 64), {args.minutes} min of training per preset on this "
             f"CPU ({protocol.training_text(args, augmented=True)}), "
             f"early stopping on a 25 % validation split. OES: the chapter-3 SVM (C = "
             f"{C:.3g}, gamma = {gamma:.3g}). Rows: test set, columns: training set; each "
             f"cell: ours (thesis, real data). Ground-truth heads of >= "
             f"{protocol.MIN_GT_POINTS} points.{tta}\n")
    for name, key, ref, order in (
            ("Table 4.1: instance mAP@[.5:.95]", "map", thesis.TABLE_4_1, ("oes", "cnn")),
            ("Table 4.2: semantic IoU of the broccoli class", "iou", thesis.TABLE_4_2,
             ("cnn", "oes"))):
        head = ["test \\ train"] + [f"{m.upper()} {tr}" for m in order for tr in SETS]
        rows = [[te] + [f"{report.pct(cells[(m, te, tr)][key])} ({ref[(m, te, tr)]:.1f})"
                        for m in order for tr in SETS] for te in SETS]
        rows.append(["mean"] + [f"{report.pct(np.mean([cells[(m, te, tr)][key] for te in SETS]))}"
                                f" ({np.mean([ref[(m, te, tr)] for te in SETS]):.1f})"
                                for m in order for tr in SETS])
        text += f"\n## {name}\n\n" + report.md_table(head, rows)
    head = ["test \\ train"] + [f"{m.upper()} {tr}" for m in ("cnn", "oes") for tr in SETS]
    rows = [[te] + ["{} / {} / {}".format(*(report.pct(cells[(m, te, tr)][k])
                                            for k in ("precision", "recall", "f1")))
                    for m in ("cnn", "oes") for tr in SETS] for te in SETS]
    text += "\n## P / R / F1 at IoU 0.5 and protocol.score_detector 0.5\n\n" + report.md_table(head, rows)
    for p in SETS:
        m = models[p].meta
        text += (f"\nCNN {p}: {m['epochs_run']} epochs in {m['seconds']:.0f} s, stopped by "
                 f"{m['stopped']}, best epoch {m['best_epoch']} (validation IoU "
                 f"{m['best_val_iou']:.3f}).")
    text += "\n"
    out.mkdir(parents=True, exist_ok=True)
    fig = plot_pr_curves(curves, ncols=2)
    fig.suptitle("PR curves per IoU threshold, trained and tested on spain (Fig. 4.5)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fig_4_5.png", dpi=100)
    plt.close(fig)
    probability_figure(models["spain"], data["spain"][int(splits["spain"][1][0])],
                       out / "fig_4_8.png", config=run_as["spain"])
    histories = {p: models[p].meta["history"] for p in SETS}
    if histories:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        plot_learning_curves(histories, ax=ax)
        fig.tight_layout()
        fig.savefig(out / "fig_4_learning.png", dpi=100)
        plt.close(fig)
        text += "\n![learning curves](fig_4_learning.png)\n"
    text += "\n![PR curves](fig_4_5.png)\n\n![probability map](fig_4_8.png)\n"
    res = {" ".join(k): v for k, v in cells.items()}
    report.publish(out, "table_4", text, res)
    return res


def main(argv=None) -> int:
    run(protocol.cnn_parser(doc=__doc__).parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
