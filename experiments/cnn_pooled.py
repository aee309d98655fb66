"""One CNN for every field: the narrow CNN trained on the training frames of all presets.

Table 4 trains a CNN per preset. Its spain CNN is the weakest (same-set F1 0.80 after
30 minutes, against 0.92 and 0.90 for uk1 and uk2) because spain's training frames show
few heads (40 distinct, against 73 and 146: ``experiments.field_heads``), while the UK
networks do better on spain's test frames than spain's own. This trains one network,
with Table 4's settings and budget, on the union of the three presets' 75 % training
splits (Table 4's splits; 25 % of the union held out for validation) and tests it on
each preset's 25 %, the frames Table 4 tests on (and, with ``--tta``, again with
test-time augmentation).

    python -m experiments.cnn_pooled --frames 300 --minutes 30 --decay-every 8 \\
        --instance-balance 1 --batch-norm --tta

The model is cached under OUT/cache/ (named by every setting, as Table 4's are), so a
rerun only evaluates; a larger ``--minutes`` resumes its checkpoint.
"""

from __future__ import annotations

import sys

import numpy as np

from experiments import protocol, report, table_4

SEED = 0  # the training key's seed (each field keeps its own rendering seed)


def run(args) -> dict:
    out = args.out
    data = {p: protocol.render(p, args.frames, progress=not args.quiet) for p in protocol.SETS}
    splits = {p: protocol.split(len(f)) for p, f in data.items()}
    frames, names, train = [], [], []
    for p in protocol.SETS:
        train += [len(frames) + int(i) for i in splits[p][0]]
        frames += data[p]
        names += [f"{p} frame {i}" for i in range(len(data[p]))]
    model = protocol.cnn_model("pooled", frames, train, args, out, seed=SEED, names=names)
    cells = {}
    runs = (False, True) if args.tta else (False,)
    for tta in runs:
        config = model.config.replace(tta=tta)
        for test in protocol.SETS:
            c, rec = protocol.score_detector([data[test][i] for i in splits[test][1]], model, config)
            cells[(tta, test)] = c = dict(c, heads=int(rec.n_gt))
            report.log(f"pooled CNN{' --tta' if tta else ''} on {test}: F1 {c['f1']:.3f} "
                       f"mAP {c['map']:.3f} IoU {c['iou']:.3f}")
    m = model.meta
    text = report.header("One CNN trained on every preset's training frames")
    text += (f"\nThe narrow CNN (width {args.width}) trained on the 75 % training splits of "
             f"{', '.join(protocol.SETS)} together ({len(train)} frames of {args.frames} per "
             f"preset, seeds {protocol.SEEDS}; 25 % of them held out for validation), "
             f"{args.minutes} min on this CPU, {protocol.training_text(args)}: "
             f"{m['epochs_run']} epochs in {m['seconds']:.0f} s, stopped by {m['stopped']}, "
             f"best epoch {m['best_epoch']} (validation IoU {m['best_val_iou']:.3f}). Tested "
             f"on each preset's 25 % (Table 4's test frames). Each cell: P / R / F1 at IoU 0.5 "
             f"and score 0.5, then mAP@[.5:.95] and semantic IoU of the broccoli class (%). "
             f"Ground-truth heads of >= {protocol.MIN_GT_POINTS} points.\n\n")
    head = ["tested"] + [f"{t} ({cells[(False, t)]['heads']} heads)" for t in protocol.SETS]
    rows = [[label] + [table_4.cell_text(cells[(tta, t)]) for t in protocol.SETS]
            for tta, label in ((False, "pooled CNN"), (True, "pooled CNN, --tta")) if tta in runs]
    text += report.md_table(head, rows)
    f1 = [cells[(False, t)]["f1"] for t in protocol.SETS]
    text += (f"\nMean F1 {report.pct(np.mean(f1))}; {sum(f >= 0.9 for f in f1)} of {len(f1)} "
             f"test sets at F1 >= 0.90"
             + (f" (with `--tta`: {sum(cells[(True, t)]['f1'] >= 0.9 for t in protocol.SETS)})"
                if args.tta else "") + ".\n")
    res = {f"{'tta ' if tta else ''}{t}": v for (tta, t), v in cells.items()}
    report.publish(out, args.name or "cnn_pooled", text, res)
    return res


def main(argv=None) -> int:
    run(protocol.cnn_parser(doc=__doc__, name="cnn_pooled").parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
