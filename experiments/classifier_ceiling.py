"""Where Table 3.2's OES F1 is lost: the segmentation or the classifier, and within the
classifier, the learner or the features.

For each of Table 3.2's combinations (UK = uk1 + uk2; 75/25 frame split on the same
set, 100%/100% across) and each feature set cached by the experiments (VFH; VFH and
size and shape), it scores the test frames' candidate segments six ways and prints
P / R / F1 at confidence 0.5 and IoU 0.5, the experiments' own matching:

- ``svm``: the experiments' SVM (Table 3.2's figure);
- ``perfect``: a classifier that knows which candidates overlap a head by IoU >= 0.5
  (the segmentation's ceiling);
- ``boosting``: scikit-learn's HistGradientBoostingClassifier (balanced classes, its
  defaults otherwise) on the same features, a different learner;
- ``svm, band out``: the SVM trained without the ambiguous segments (0.2 < IoU < 0.5
  with a head), which look like heads but are labelled background;
- ``svm, half``: the SVM on half the training frames (how F1 grows with data);
- ``svm + cut``: the SVM with one more feature, how far the segment's centroid lies
  inside the sphere filter (heads cut by it are partial).

    python -m experiments.classifier_ceiling [results/cache] [--out DIR]

It reads the OES candidate sets ``experiments.table_3_2`` caches (run it with and
without ``--features vfh+shape`` first); nothing is re-segmented. At the thesis's 300
frames a preset it takes about 13 minutes on 2 CPU cores, most of it fitting SVMs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from experiments import protocol, report

COMBOS = ("UK v UK", "UK v Spain", "Spain v Spain", "Spain v UK")
FEATURES = {263: "vfh", 269: "vfh+shape"}
WAYS = ("svm", "perfect", "boosting", "svm, band out", "svm, half", "svm + cut")


def load_sets(folder: Path) -> dict:
    """{(preset, features): CandidateSet} of the full-grid OES sets cached in ``folder``."""
    from broccoli_jax.evaluate import CandidateSet

    sets = {}
    for path in sorted(folder.glob("*_oes_*.npz")):
        c = CandidateSet.load(path)
        preset, width = path.name.split("_")[0], c.features.shape[-1]
        if preset in protocol.SEEDS and width in FEATURES and c.decimate == 1:
            sets[(preset, FEATURES[width])] = c
    return sets


def f1_of(cset, score) -> tuple[float, float, float]:
    """P, R, F1 of scores f[F, K] on a CandidateSet (score 0.5 and IoU 0.5)."""
    from broccoli_jax.evaluate import precision_recall_f1
    from broccoli_jax.evaluate.detection import scores_record

    rec = scores_record(cset, np.nan_to_num(score, nan=-1.0))  # unscored rows last
    return precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)


def _labels(cset):
    keep = cset.valid & ~cset.ignored
    return keep, (cset.iou.max(-1) >= 0.5)


def _scores(cset, keep, fn, extra=None) -> np.ndarray:
    x = cset.features[keep] if extra is None else np.c_[cset.features[keep], extra[keep]]
    y = np.asarray(fn(x), np.float32)  # f[N], or f[N, 2] class probabilities
    out = np.full(keep.shape + y.shape[1:], np.nan, np.float32)
    out[keep] = y
    return out


def _cut(cset, radius: float) -> np.ndarray:
    """f[F, K]: how far inside the sphere filter each centroid lies, / 0.1 m, in [0, 2]."""
    return np.clip(radius - np.linalg.norm(cset.centroid, axis=-1), 0.0, 0.2) / 0.1


def combination(train, test, *, features: str, radius_train: float, radius_test: float,
                ways=WAYS) -> dict:
    """{way: (P, R, F1)} of one train / test pair of CandidateSets; with VFH + shape
    features also "misses": what the SVM's hits and misses look like (``misses``)."""
    from sklearn.ensemble import HistGradientBoostingClassifier

    from broccoli_jax.classify import fit_svm, svm_score

    C, gamma = protocol.hyperparameters("oes", features=features)
    keep, pos = _labels(train)
    tkeep, tpos = _labels(test)

    def svm(x, y):
        m = fit_svm(x, y.astype(int), C=C, gamma=gamma, seed=0, meta={"method": "oes"})
        return lambda z: np.asarray(svm_score(m, z))

    out = {}
    for way in ways:
        extra = None
        if way == "perfect":
            out[way] = f1_of(test, np.where(tkeep, tpos.astype(np.float32), np.nan))
            continue
        if way == "svm":
            predict = svm(train.features[keep], pos[keep])
        elif way == "boosting":
            clf = HistGradientBoostingClassifier(class_weight="balanced", random_state=0)
            predict = clf.fit(train.features[keep], pos[keep]).predict_proba
        elif way == "svm, band out":
            iou = train.iou.max(-1)
            k = keep & ~((iou > 0.2) & (iou < 0.5))
            predict = svm(train.features[k], pos[k])
        elif way == "svm, half":
            n = len(train.n_gt)
            half = train.take(np.sort(np.random.default_rng(1).permutation(n)[: n // 2]))
            hk, hp = _labels(half)
            predict = svm(half.features[hk], hp[hk])
        elif way == "svm + cut":
            predict = svm(np.c_[train.features[keep], _cut(train, radius_train)[keep]],
                          pos[keep])
            extra = _cut(test, radius_test)
        else:
            raise ValueError(f"unknown way {way!r}")
        s = _scores(test, tkeep, predict, extra)
        s = s[..., 1] if s.ndim == 3 else s
        out[way] = f1_of(test, s)
        if way == "svm" and features == "vfh+shape":
            out["misses"] = misses(test, s, radius=radius_test)
    return out


def misses(test, score, *, radius: float) -> dict:
    """What the SVM's hits and misses (candidates on a head, IoU >= 0.5, scoring >= or
    < 0.5) look like: count, geometric mean of their points, mean s2 / s1 (shape
    block) and the share within 5 cm of the sphere filter."""
    keep, pos = _labels(test)
    near = (radius - np.linalg.norm(test.centroid, axis=-1)) < 0.05
    out = {}
    for name, sel in (("hits", keep & pos & (score >= 0.5)),
                      ("misses", keep & pos & (score < 0.5))):
        f = test.features[sel]
        mean = lambda x: float(x.mean()) if len(x) else float("nan")  # noqa: E731
        out[name] = {"n": int(sel.sum()), "points_geomean": float(np.exp(10 * mean(f[:, 263]))),
                     "s2_over_s1": mean(f[:, 267]), "near_filter": mean(near[sel])}
    return out


def run(folder: Path, *, combos=COMBOS, ways=WAYS) -> dict:
    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.evaluate import CandidateSet

    sets = load_sets(folder)
    radius = {"UK": detector_config_for("uk1").filter_radius,
              "Spain": detector_config_for("spain").filter_radius}
    results = {}
    for features in FEATURES.values():
        if not all((p, features) in sets for p in protocol.SEEDS):
            report.log(f"{folder}: no OES candidate sets of uk1, uk2 and spain with "
                       f"{features} features; skipped")
            continue
        named = {"UK": CandidateSet.concat([sets[("uk1", features)], sets[("uk2", features)]]),
                 "Spain": sets[("spain", features)]}
        for combo in combos:
            a, b = combo.split(" v ")
            train, test = protocol.train_test_sets(named, a, b)
            results[f"{features} {combo}"] = r = combination(
                train, test, features=features, radius_train=radius[a],
                radius_test=radius[b], ways=ways)
            report.log(f"{features} {combo}: " + ", ".join(
                f"{w} {v[2]:.3f}" for w, v in r.items() if w != "misses"))
    if not results:
        raise SystemExit(f"{folder}: no cached OES candidate sets (run experiments.table_3_2 "
                         "with and without --features vfh+shape first)")
    return results


def table(results: dict) -> str:
    ways = [w for w in next(iter(results.values())) if w != "misses"]
    rows = [[key.split(" ", 1)[0], key.split(" ", 1)[1]]
            + [" / ".join(f"{100 * v:.1f}" for v in r[w]) for w in ways]
            for key, r in results.items()]
    text = report.md_table(["features", "train v test"] + [f"{w} P / R / F1" for w in ways],
                           rows)
    rows = [[key, name, d["n"], f"{d['points_geomean']:.0f}", f"{d['s2_over_s1']:.2f}",
             f"{100 * d['near_filter']:.0f}"]
            for key, r in results.items() for name, d in r.get("misses", {}).items()]
    if rows:
        text += ("\n\nThe SVM's hits and misses (candidates on a head, scoring >= or < 0.5):"
                 "\n\n" + report.md_table(["set", "", "n", "points (geometric mean)",
                                            "s2 / s1", "% within 5 cm of the filter"], rows))
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("cache", nargs="?", default=protocol.cache_dir(protocol.RESULTS), type=Path,
                    help="the candidate sets cached by experiments.table_3_2 (default %(default)s)")
    ap.add_argument("--out", type=Path, default=protocol.RESULTS,
                    help="where classifier_ceiling.md / .json go (default %(default)s)")
    args = ap.parse_args(argv)
    results = run(args.cache)
    text = (report.header("Where Table 3.2's OES F1 is lost: the segmentation or the classifier")
            + "\nThe OES candidate sets that `experiments.table_3_2` caches (run it with and "
            "without `--features vfh+shape`). P / R / F1 in %, confidence 0.5, IoU 0.5. The "
            "`svm` column is Table 3.2 (table_3_2.md, table_3_2_shape.md).\n\n" + table(results))
    report.publish(args.out, "classifier_ceiling", text + "\n", results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
