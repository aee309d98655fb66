"""A differentiable detection head against the SVM on the Table 3.2 settings (past the
thesis): an MLP and logistic regression (flax, optax) on soft-binned VFH features, the
SVM on the hard (PCL) and the soft features, and the MLP on the hard ones.

Same protocol as experiments/table_3_2.py: UK = uk1 + uk2, a 75/25 random split of the
frames on the same set, all of one set against all of the other; precision, recall,
F1 at score 0.5 and IoU 0.5. The SVM keeps the default models' C and gamma.

    python -m experiments.soft_head [--frames 300] [--methods oes]
        [--temperature 0.5] [--steps 1500]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from experiments import protocol, report

HEADS = {"mlp": (64,), "logistic": ()}


def soft_sets(data, method, temperature, out, *, cache, progress):
    from broccoli_jax.detect import detector_config_for

    return {p: protocol.candidates_for(
        p, frames, detector_config_for(p, method=method).replace(vfh_temperature=temperature),
        cache=protocol.cache_dir(out) if cache else None, progress=progress) for p, frames in data.items()}


def _xy(cset):
    keep = cset.valid & ~cset.ignored
    return cset.features[keep], (cset.iou.max(-1)[keep] >= 0.5).astype(int)


def head_record(model, cset):
    """DetectionRecord of an MLPModel on a CandidateSet (as score_candidates_set)."""
    from broccoli_jax.classify.mlp import mlp_score
    from broccoli_jax.evaluate.detection import scores_record

    return scores_record(cset, mlp_score(model, cset.features))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--methods", nargs="+", default=["oes"])
    ap.add_argument("--temperature", type=float, default=0.5, help="soft VFH width, bins")
    ap.add_argument("--steps", type=int, default=1500, help="AdamW steps of each MLP fit")
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)

    import jax
    import matplotlib.pyplot as plt

    from broccoli_jax.classify.mlp import fit_mlp
    from broccoli_jax.evaluate import CandidateSet, precision_recall_f1, score_candidates_set

    progress, cache = not args.quiet, not args.no_cache
    data = {p: protocol.render(p, args.frames, progress=progress) for p in ("uk1", "uk2", "spain")}
    res, fit_s = {}, {}
    for method in args.methods:
        C, gamma = protocol.hyperparameters(method)
        feats = {"hard": protocol.synthetic_sets(data, method, args.out, cache=cache,
                                               progress=progress),
                 "soft": soft_sets(data, method, args.temperature, args.out, cache=cache,
                                   progress=progress)}
        named = {k: {"UK": CandidateSet.concat([v["uk1"], v["uk2"]]), "Spain": v["spain"]}
                 for k, v in feats.items()}
        for combo in protocol.COMBOS:
            train, test = combo.split(" v ")
            for kind in ("hard", "soft"):
                tr, te = protocol.train_test_sets(named[kind], train, test)
                t0 = time.perf_counter()
                svm = protocol.fit(tr, C=C, gamma=gamma)
                fit_s[(method, "svm", kind)] = time.perf_counter() - t0
                rec = score_candidates_set(te, svm)
                res[(method, combo, "SVM", kind)] = precision_recall_f1(rec.score, rec.tp[0],
                                                                         rec.n_gt)
                x, y = _xy(tr)
                for name, hidden in HEADS.items():
                    if name == "logistic" and kind == "hard":
                        continue
                    t0 = time.perf_counter()
                    m = fit_mlp(jax.random.key(0), x, y, hidden=hidden, steps=args.steps)
                    fit_s[(method, name, kind)] = time.perf_counter() - t0
                    rec = head_record(m, te)
                    res[(method, combo, name.upper() if name == "mlp" else "logistic", kind)] = \
                        precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
            report.log(f"{method} {combo}: " + ", ".join(
                f"{k[2]}/{k[3]} {v[2]:.3f}" for k, v in res.items() if k[:2] == (method, combo)))

    heads = [("SVM", "hard"), ("SVM", "soft"), ("MLP", "hard"), ("MLP", "soft"),
             ("logistic", "soft")]
    text = report.header("A differentiable detection head against the SVM (Table 3.2 settings)")
    text += (f"\n{args.frames} frames per preset (seeds {protocol.SEEDS}); soft VFH temperature "
             f"{args.temperature} bins; MLP: one hidden layer of {HEADS['mlp'][0]} ReLU units, "
             f"AdamW {args.steps} full-batch steps (lr 3e-3, cosine decay, weight decay 1e-4) on the "
             "cross-entropy; logistic: the same with no hidden layer; SVM: the default "
             "models' C and gamma. F1 (%) at score 0.5, IoU 0.5; P / R in the JSON.\n\n")
    for method in args.methods:
        rows = [[combo] + [report.pct(res[(method, combo, h, k)][2]) for h, k in heads]
                for combo in protocol.COMBOS]
        means = [np.mean([res[(method, c, h, k)][2] for c in protocol.COMBOS]) for h, k in heads]
        rows.append(["mean"] + [report.pct(m) for m in means])
        text += f"\n## {method.upper()}\n\n"
        text += report.md_table(["train v test"] + [f"{h} ({k} VFH)" for h, k in heads], rows)
    text += "\nFitting time (s, last combination): " + ", ".join(
        f"{k[1]}/{k[2]} {v:.1f}" for k, v in fit_s.items()) + ".\n"

    fig, ax = plt.subplots(figsize=(7, 3.6))
    x = np.arange(len(protocol.COMBOS))
    m0 = args.methods[0]
    for i, (h, k) in enumerate(heads):
        ax.bar(x + (i - 2) * 0.16, [100 * res[(m0, c, h, k)][2] for c in protocol.COMBOS],
               0.16, label=f"{h} ({k})")
    ax.set_xticks(x, protocol.COMBOS)
    ax.set(ylabel="F1 (%)", title=f"{m0.upper()}: detection heads on hard and soft VFH")
    ax.legend(fontsize=7, ncol=3)
    report.save_figure(fig, args.out, "soft_head.png")
    report.publish(args.out, "soft_head", text, {
        f"{m} | {c} | {h} | {k}": {"precision": v[0], "recall": v[1], "f1": v[2]}
        for (m, c, h, k), v in res.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
