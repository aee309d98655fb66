"""How much field the CNN needs: one preset's CNN trained on more frames for the same budget.

Table 4's spain CNN is the weakest (same-set F1 0.80 after 30 minutes, where the uk1
and uk2 ones reach 0.92 and 0.90) while the UK-trained CNNs do better on spain's test
frames (F1 0.84-0.85) than spain's own: spain's 300 frames (one row, 1.1 m wide view)
hold 40 distinct heads in the frames it fits on, uk1's 73, uk2's 146
(``experiments.field_heads``). This trains the same narrow CNN, with the same settings
and budget, on ``--frames`` N of the preset's field for each N given, each split
75/25 as Table 4 splits its 300, and tests every model on every run's 25 % and on a
field none of them saw (``--holdout-seed``, all its frames).

    python -m experiments.cnn_field_size --preset spain --frames 300 600 \\
        --minutes 30 --decay-every 8 --instance-balance 1 --batch-norm --tta --out /tmp/t4bn

The models are cached under OUT/cache/ with Table 4's names (the 300-frame run is
Table 4's own model when OUT is the same), so a rerun only evaluates.
"""

from __future__ import annotations

import sys

from experiments import protocol, report, table_4


def run(args) -> dict:
    out, preset = args.out, args.preset
    fields = {n: protocol.render(preset, n, progress=not args.quiet) for n in args.frames}
    splits = {n: protocol.split(n) for n in args.frames}
    models = {n: protocol.cnn_model(preset, fields[n], splits[n][0], args, out) for n in args.frames}
    holdout = protocol.render(preset, args.holdout_frames, progress=not args.quiet,
                            seed=args.holdout_seed)
    tests = {f"{n}-frame field's 25 %": [fields[n][i] for i in splits[n][1]] for n in args.frames}
    tests[f"unseen field (seed {args.holdout_seed}, {args.holdout_frames} frames)"] = holdout
    cells = {}
    for n, model in models.items():
        config = model.config.replace(tta=args.tta)
        for name, frames in tests.items():
            c, rec = protocol.score_detector(frames, model, config)
            cells[(n, name)] = c = dict(c, heads=int(rec.n_gt))
            report.log(f"trained on {n} frames, tested on {name}: F1 {c['f1']:.3f} "
                       f"mAP {c['map']:.3f} IoU {c['iou']:.3f}")
    text = report.header(f"The CNN on more of the {preset} field, the same budget")
    text += (f"\nThe narrow CNN (width {args.width}) trained on {preset} fields of "
             f"{', '.join(map(str, args.frames))} frames (seed {protocol.SEEDS[preset]}, split "
             f"75/25 as Table 4 splits its 300; 25 % of the 75 % held out for validation), "
             f"{args.minutes} min each on this CPU, {protocol.training_text(args)}"
             f"{', tested with --tta' if args.tta else ''}. Each cell: P / R / F1 at IoU 0.5 and "
             f"score 0.5, then mAP@[.5:.95] and semantic IoU (%). Ground-truth heads of >= "
             f"{protocol.MIN_GT_POINTS} points.\n\n")
    head = ["trained on"] + [f"{name} ({cells[(args.frames[0], name)]['heads']} heads)"
                             for name in tests]
    rows = []
    for n, model in models.items():
        m = model.meta
        rows.append([f"{n} frames ({m['epochs_run']} epochs, {m['seconds']:.0f} s)"]
                    + [table_4.cell_text(cells[(n, name)]) for name in tests])
    text += report.md_table(head, rows)
    res = {f"{n} {name}": v for (n, name), v in cells.items()}
    report.publish(out, args.name or f"cnn_field_size_{preset}", text, res)
    return res


def parser():
    ap = protocol.cnn_parser(several_frames=True, doc=__doc__, name="cnn_field_size_PRESET")
    ap.add_argument("--preset", default="spain", choices=protocol.SETS)
    ap.add_argument("--holdout-seed", type=int, default=12)
    ap.add_argument("--holdout-frames", type=int, default=100)
    return ap


def main(argv=None) -> int:
    run(parser().parse_args(argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
