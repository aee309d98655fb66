"""Does the surface curvature inside a candidate segment tell heads from background?

Renders development frames of each preset (seed 1000, the default models' field, not
the experiments'), segments them with the OES detector and, for every candidate,
computes the mean and standard deviation of the curvature (PCL's surface variation),
the length of its mean normal (1: all parallel) and the share of its points with
curvature above 0.02 and 0.05. Prints each statistic's median and 10-90% range for the
candidates that overlap a head by IoU >= 0.5 and for the rest.

With ``--as-features CACHE`` it instead renders the experiments' own fields (seeds 0-2,
300 frames), adds the five statistics (curvature mean and spread x 10) to the VFH and
shape features of the OES candidate sets Table 3.2 cached in CACHE (the same candidate
rows: checked) and prints Table 3.2's P / R / F1 of the SVM with and without them.

    .venv/bin/python scripts/segment_curvature_probe.py [--frames 40]
    .venv/bin/python scripts/segment_curvature_probe.py --as-features results/cache
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import common  # noqa: E402

NAMES = ("curvature mean", "curvature std", "mean normal length", "share > 0.02",
         "share > 0.05")


def segment_statistics(cand, capacity: int):
    """f32[K, 5] the statistics above of every candidate row (``NAMES``)."""
    lab = cand.segments.label.reshape(-1)
    seg = jnp.where(lab > 0, lab - 1, capacity)
    c = jnp.nan_to_num(cand.curvature.reshape(-1))
    n = jnp.nan_to_num(cand.normals.reshape(-1, 3))
    cols = jnp.stack([(lab > 0).astype(jnp.float32), c, c * c, n[:, 0], n[:, 1], n[:, 2],
                      (c > 0.02).astype(jnp.float32), (c > 0.05).astype(jnp.float32)], -1)
    s = jax.ops.segment_sum(cols, seg, num_segments=capacity + 1)[:capacity]
    count = jnp.maximum(s[:, 0], 1.0)
    mean = s[:, 1] / count
    std = jnp.sqrt(jnp.clip(s[:, 2] / count - mean * mean, 0.0))
    resultant = jnp.linalg.norm(s[:, 3:6], axis=-1) / count
    return jnp.stack([mean, std, resultant, s[:, 6] / count, s[:, 7] / count], -1)


def preset_statistics(preset: str, frames: int, seed: int | None = 1000, *, rows=False):
    """(statistics f[N, 5], is_head bool[N]) of the counted candidates of ``frames``
    frames of ``preset`` (seed None: the experiments'); with ``rows``, (statistics
    f[F, K, 5], valid bool[F, K]) of every candidate row instead."""
    from broccoli_jax.detect import detector_config_for
    from broccoli_jax.detect.pipeline import candidates
    from broccoli_jax.segment.overlap import InstanceScheme, ground_truth_overlap

    config = detector_config_for(preset, method="oes").replace(features="vfh+shape")
    k = config.cluster.capacity

    @jax.jit
    def one(xyz, label):
        cand = candidates(xyz, config=config)
        iou, ignored, _, _ = ground_truth_overlap(
            cand.segments.label, cand.segments.valid, label, capacity=k,
            scheme=InstanceScheme(), min_gt_points=common.MIN_GT_POINTS)
        return segment_statistics(cand, k), cand.segments.valid, ignored, iou.max(-1)

    stats, second = [], []
    for cloud in common.render(preset, frames, seed=seed, progress=False):
        s, valid, ignored, best = jax.device_get(one(cloud.xyz, cloud.label))
        keep = valid & ~ignored
        stats.append(s if rows else s[keep])
        second.append(valid if rows else best[keep] >= 0.5)
    if rows:
        return np.stack(stats), np.stack(second)
    return np.concatenate(stats), np.concatenate(second)


def as_features(cache: Path) -> None:
    """Table 3.2's SVM (VFH + shape) with and without the statistics as features."""
    import classifier_ceiling as cc

    from broccoli_jax.classify import fit_svm, svm_score
    from broccoli_jax.evaluate import CandidateSet

    sets = cc.load_sets(cache)
    more = {}
    for preset in common.SEEDS:
        c = sets[(preset, "vfh+shape")]
        stats, valid = preset_statistics(preset, len(c.n_gt), seed=None, rows=True)
        if not (valid == c.valid).all():
            raise SystemExit(f"{cache}: the cached {preset} candidates are not this code's "
                             "segments (rerun experiments/table_3_2.py --features vfh+shape)")
        stats[..., :2] *= 10.0  # curvature mean and spread to the other features' scale
        more[preset] = CandidateSet(np.concatenate([c.features, stats], -1), c.valid,
                                    c.iou, c.ignored, c.n_gt, c.method)
    named = {"UK": CandidateSet.concat([more["uk1"], more["uk2"]]), "Spain": more["spain"]}
    C, gamma = common.hyperparameters("oes", features="vfh+shape")
    for combo in cc.COMBOS:
        train, test = common.train_test_sets(named, *combo.split(" v "))
        keep, pos = cc._labels(train)
        tkeep, _ = cc._labels(test)
        line = f"{combo:14s}"
        for width, name in ((269, "VFH + shape"), (274, "and the statistics")):
            m = fit_svm(train.features[keep][:, :width], pos[keep].astype(int), C=C,
                        gamma=gamma, seed=0, meta={"method": "oes"})
            s = np.full(tkeep.shape, np.nan, np.float32)
            s[tkeep] = np.asarray(svm_score(m, test.features[tkeep][:, :width]))
            line += f"  {name}: P / R / F1 " + " / ".join(
                f"{100 * v:.1f}" for v in cc.f1_of(test, s))
        print(line, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--as-features", type=Path, metavar="CACHE")
    args = ap.parse_args(argv)
    if args.as_features is not None:
        as_features(args.as_features)
        return 0
    for preset in common.SEEDS:
        s, y = preset_statistics(preset, args.frames)
        print(f"{preset}: {len(y)} candidates, {int(y.sum())} heads")
        for i, name in enumerate(NAMES):
            h, o = s[y, i], s[~y, i]
            print(f"  {name:20s} heads {np.median(h):.4f} [{np.percentile(h, 10):.4f}, "
                  f"{np.percentile(h, 90):.4f}]   others {np.median(o):.4f} "
                  f"[{np.percentile(o, 10):.4f}, {np.percentile(o, 90):.4f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
