"""Tables 4.1 and 4.2, Figures 4.5 and 4.8: the CNN beside OES on the synthetic fields.

For each of uk1, uk2, spain: the frames are split 75/25 (the chapter-3 split); a narrow
CNN is trained on the 75 % (25 % of it held out for validation and early stopping) for
a fixed wall-time budget, and an OES SVM on the same 75 %. Every model is then tested
on the 25 % of every preset: instance mAP@[.5:.95] (Table 4.1), semantic IoU of the
broccoli class (Table 4.2), and P / R / F1 at IoU 0.5.

    .venv/bin/python experiments/table_4.py [--frames 300] [--minutes 20] [--width 8]

Trained models are kept in OUT/cache/, named by a digest of every setting that changes
them, the budget included: a rerun with the same settings only evaluates, and other
settings train anew; ``--no-cache`` recomputes everything. Their checkpoints are named
without the budget, so an interrupted training resumes and a rerun with a larger
``--minutes`` (or ``--epochs``) extends the run it finds instead of starting again (a
30-minute run is then the 20-minute one trained 10 minutes more, as one uninterrupted
30-minute run would be); a smaller budget than the checkpoint's trains anew beside it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import common  # noqa: E402
import thesis  # noqa: E402

SETS = ("uk1", "uk2", "spain")


def _seed(preset, seed: int | None) -> int:
    """The training seed: ``seed``, or the preset's rendering seed."""
    return common.SEEDS[preset] if seed is None else seed


def cnn_settings(preset, frames, tr, args, out: Path, *, seed: int | None = None):
    """(detector config, train config, cache path, checkpoint folder) of the CNN trained
    on ``frames[tr]``; ``preset`` names it, and gives its seed unless ``seed`` does (a
    training set pooled from several presets: ``cnn_pooled.py``).

    The path is named by everything that changes the model, budget included: a model
    cached by a 5-minute run is not the answer to a 20-minute one. The checkpoint folder
    is named by the same settings less the budget, so a larger budget extends the run."""
    from broccoli_jax.cnn.infer import CNNDetectorConfig
    from broccoli_jax.cnn.model import CNNConfig
    from broccoli_jax.cnn.train import TrainConfig

    config = CNNDetectorConfig(cnn=CNNConfig(width=args.width))
    tc = TrainConfig(epochs=args.epochs, learning_rate=args.lr, decay_every=args.decay_every,
                     batch_size=args.batch,
                     crop=args.crop, patience=args.patience, minutes=args.minutes,
                     instance_balance=args.instance_balance, batch_norm=args.batch_norm,
                     head_crops=args.head_crops)
    fields = dict(frames=len(frames), train_frames=[int(i) for i in tr],
                  seed=_seed(preset, seed))
    digest = common.cnn_cache_digest(config, tc, frames, **fields)
    run = common.cnn_cache_digest(config, tc, frames, budget=False, **fields)
    stem = out / "cache" / f"cnn_{preset}_{len(frames)}_w{args.width}"
    return config, tc, Path(f"{stem}_{digest}.npz"), Path(f"{stem}_run-{run}.ckpt")


def _cnn(preset, frames, tr, args, out: Path, *, seed: int | None = None, names=None):
    """The CNN of ``cnn_settings`` (cached, or trained and cached); ``names`` label the
    frames in messages (default "PRESET frame I")."""
    import jax

    from broccoli_jax.cnn.infer import load_cnn, save_cnn
    from broccoli_jax.cnn.train import checkpoint_budget, exceeds, prepare, split_indices, train_cnn

    seed = _seed(preset, seed)
    config, tc, path, ckpt = cnn_settings(preset, frames, tr, args, out, seed=seed)
    if path.is_file() and not args.no_cache:
        return load_cnn(path)
    if args.no_cache:
        ckpt = None
    elif (old := checkpoint_budget(ckpt)) is not None and exceeds(old, tc):
        common.log(f"{ckpt.name} holds a longer run ({old}) than this one: training anew "
                   f"without a checkpoint")
        ckpt = None
    elif old is not None:
        common.log(f"resume {ckpt.name} (a run of {old['minutes']} min, {old['epochs']} epochs "
                   f"at most) to {tc.minutes} min, {tc.epochs} epochs")
    fit, val, _ = split_indices(len(tr), seed=common.SPLIT_SEED, test=0.0)
    data = prepare([frames[i] for i in tr], config=config,
                   names=[names[i] if names else f"{preset} frame {i}" for i in tr])
    common.log(f"train CNN on {preset}: {len(fit)} frames, {len(val)} validation, "
               f"{args.minutes} min")
    model, rec = train_cnn(jax.random.key(seed), data.take(fit),
                           data.take(val), config=config, tc=tc,
                           checkpoint_dir=ckpt,
                           progress=not args.quiet, source=f"synthetic {preset}")
    save_cnn(path, model)
    return model


def training_text(args, *, augmented: bool = False) -> str:
    """How the CNNs were trained, for a results file: "Adam 0.001 x 0.7 every 8 epochs,
    batch 4, 256 px crops" and the options that are on."""
    return (f"Adam {args.lr:g} x 0.7 every {args.decay_every} epochs, batch {args.batch}, "
            f"{args.crop} px crops{', augmented' if augmented else ''}"
            f"{f', heads balanced (a = {args.instance_balance:g})' if args.instance_balance else ''}"
            f"{', batch-normalised' if args.batch_norm else ''}"
            f"{f', {args.head_crops:.0%} of the crops on a head' if args.head_crops else ''}")


def cell_text(c: dict) -> str:
    """A ``score`` cell as "P / R / **F1**; mAP; IoU" (%)."""
    return "{} / {} / **{}**; {}; {}".format(*(common.pct(c[k]) for k in (
        "precision", "recall", "f1", "map", "iou")))


def probability_figure(model, cloud, path: Path, *, config=None) -> None:
    """Fig. 4.8: the CNN's broccoli probability on one frame, with its uncertain band."""
    import matplotlib

    matplotlib.use("Agg")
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


def score(frames, model, config) -> tuple[dict, object]:
    """A cell's figures (mAP, AP@0.5, broccoli IoU, P / R / F1 at IoU 0.5 and the
    config's score threshold) of ``model`` run as ``config`` on ``frames``, and the
    DetectionRecord they come from."""
    from broccoli_jax.evaluate import average_precisions, evaluate_frames
    from broccoli_jax.evaluate.metrics import precision_recall_f1

    rec = evaluate_frames(frames, model, config=config, batch=4,
                          min_gt_points=common.MIN_GT_POINTS)
    aps = average_precisions(rec)
    sem = np.asarray(rec.semantic, np.float64)
    p, r, f1 = precision_recall_f1(rec.score, rec.tp_at(0.5), rec.n_gt,
                                   score_threshold=config.score_threshold)
    return {"map": float(np.mean(aps)), "ap50": aps[0], "iou": float(sem[1, 0] / max(sem[1, 1], 1)),
            "precision": p, "recall": r, "f1": f1}, rec


def run(args) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.plot import plot_learning_curves, plot_pr_curves

    out = args.out
    data = {p: common.render(p, args.frames, progress=not args.quiet) for p in SETS}
    splits = {p: common.split(len(f)) for p, f in data.items()}
    models = {p: _cnn(p, data[p], splits[p][0], args, out) for p in SETS}
    sets = common.synthetic_sets({p: [data[p][i] for i in splits[p][0]] for p in SETS},
                                 "oes", out, cache=not args.no_cache, progress=not args.quiet)
    C, gamma = common.hyperparameters("oes")
    oes = {p: common.fit(sets[p], C=C, gamma=gamma) for p in SETS}
    # How each CNN is run: its own config, with --tta if asked.
    run_as = {p: models[p].config.replace(tta=args.tta) for p in SETS}
    cells, curves = {}, {}
    for train in SETS:
        for test in SETS:
            frames = [data[test][i] for i in splits[test][1]]
            for method, model, config in (
                    ("cnn", models[train], run_as[train]),
                    ("oes", oes[train], detector_config_for(test, method="oes"))):
                cells[(method, test, train)], rec = score(frames, model, config)
                if train == test == "spain":
                    curves[f"{method.upper()} spain v spain"] = rec
                c = cells[(method, test, train)]
                common.log(f"{method} train {train} test {test}: mAP {c['map']:.3f} "
                           f"IoU {c['iou']:.3f} F1 {c['f1']:.3f}")
    tta = (" The CNN is tested with test-time augmentation (`--tta`): its probabilities are "
           "the mean of those of each frame and of the frame turned 180 degrees.") if args.tta else ""
    text = common.header("Tables 4.1 and 4.2: the CNN beside OES (synthetic fields)")
    text += (f"\n{args.frames} frames per preset (seeds {common.SEEDS}), the chapter-3 75/25 "
             f"split; every model tested on the 25 % of each preset. CNN: width "
             f"{args.width} (thesis: 64), {args.minutes} min of training per preset on this "
             f"CPU ({training_text(args, augmented=True)}), "
             f"early stopping on a 25 % validation split. OES: the chapter-3 SVM (C = "
             f"{C:.3g}, gamma = {gamma:.3g}). Rows: test set, columns: training set; each "
             f"cell: ours (thesis, real data). Ground-truth heads of >= "
             f"{common.MIN_GT_POINTS} points.{tta}\n")
    for name, key, ref, order in (
            ("Table 4.1: instance mAP@[.5:.95]", "map", thesis.TABLE_4_1, ("oes", "cnn")),
            ("Table 4.2: semantic IoU of the broccoli class", "iou", thesis.TABLE_4_2,
             ("cnn", "oes"))):
        head = ["test \\ train"] + [f"{m.upper()} {tr}" for m in order for tr in SETS]
        rows = [[te] + [f"{common.pct(cells[(m, te, tr)][key])} ({ref[(m, te, tr)]:.1f})"
                        for m in order for tr in SETS] for te in SETS]
        rows.append(["mean"] + [f"{common.pct(np.mean([cells[(m, te, tr)][key] for te in SETS]))}"
                                f" ({np.mean([ref[(m, te, tr)] for te in SETS]):.1f})"
                                for m in order for tr in SETS])
        text += f"\n## {name}\n\n" + common.md_table(head, rows)
    head = ["test \\ train"] + [f"{m.upper()} {tr}" for m in ("cnn", "oes") for tr in SETS]
    rows = [[te] + ["{} / {} / {}".format(*(common.pct(cells[(m, te, tr)][k])
                                            for k in ("precision", "recall", "f1")))
                    for m in ("cnn", "oes") for tr in SETS] for te in SETS]
    text += "\n## P / R / F1 at IoU 0.5 and score 0.5\n\n" + common.md_table(head, rows)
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
    common.publish(out, "table_4", text, res)
    return res


def parser(*, several_frames: bool = False, doc: str | None = None,
           name: str | None = None) -> argparse.ArgumentParser:
    """The options; ``several_frames``: ``--frames`` takes one field length or more
    (``cnn_field_size.py``). Another experiment's parser passes its ``doc`` (the
    description is its first line) and, with ``name``, gets ``--name`` for its results
    file (default ``name``)."""
    ap = argparse.ArgumentParser(description=(doc or __doc__).splitlines()[0])
    if name:
        ap.add_argument("--name", default=None,
                        help=f"results file name (default {name}): OUT/NAME.md, .json")
    if several_frames:
        ap.add_argument("--frames", type=int, nargs="+", default=[300, 600],
                        help="field lengths to train on, a model each")
    else:
        ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--minutes", type=float, default=20.0, help="training budget per preset")
    ap.add_argument("--width", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--decay-every", type=int, default=200,
                    help="epochs between the x 0.7 steps of the learning rate (thesis 200)")
    ap.add_argument("--instance-balance", type=float, default=0.0, metavar="A",
                    help="per-head loss weights (train --instance-balance; 0 = thesis)")
    ap.add_argument("--batch-norm", action="store_true",
                    help="train with batch normalisation (train --batch-norm)")
    ap.add_argument("--head-crops", type=float, default=0.0, metavar="P",
                    help="share of the training crops placed on a head (train --head-crops; "
                    "0 = uniform crops)")
    ap.add_argument("--tta", action="store_true",
                    help="test the CNN with test-time augmentation (its probabilities averaged "
                    "with the frame turned 180 degrees); the same trained models")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--epochs", type=int, default=400)
    ap.add_argument("--patience", type=int, default=20)
    ap.add_argument("--out", type=Path, default=common.RESULTS)
    ap.add_argument("--no-cache", action="store_true",
                    help="recompute the OES candidates and retrain every CNN from scratch "
                         "(no checkpoint resumed); the cache's models are replaced")
    ap.add_argument("--quiet", action="store_true")
    return ap


def main(argv=None) -> int:
    run(parser().parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
