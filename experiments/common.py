"""What the chapter-3 experiments share: the synthetic datasets, cached candidates, the
thesis's protocol (75/25 same-set split, 100/100 across sets) and markdown output.

Each frame is segmented once per clustering (``CandidateSet``); every SVM of an
experiment then only scores and matches the cached candidates. C and gamma are the
default models' (chosen by 5-fold grid search on a separate development field, seed
1000), fixed for every experiment, as the thesis fixed its values after one search.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
METHODS = ("oes", "fec", "eac", "orgs")
SEEDS = {"uk1": 0, "uk2": 1, "spain": 2}  # the experiments' fields (defaults: seed 1000)
MIN_GT_POINTS = 200  # instances smaller than the smallest kept cluster are not counted
SPLIT_SEED = 0


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def render(preset: str, frames: int, *, progress: bool = True, seed: int | None = None):
    """``frames`` rendered frames of ``preset``'s field (seed: SEEDS[preset] unless given)."""
    from broccoli_jax.synth import iter_sequence

    seed = SEEDS[preset] if seed is None else seed
    return list(iter_sequence(jax.random.key(seed), preset, frames=frames, progress=progress))


def cache_digest(fields: dict, frames) -> str:
    """12 hex digits naming a cached result: SHA-1 of ``fields`` (JSON) plus a fingerprint
    of the frames' content (the sum of the first frame's points), so a result is reused
    only for the same settings on the same data."""
    key = json.dumps(dict(fields, first=float(np.nansum(np.asarray(frames[0].xyz)))),
                     sort_keys=True)
    return hashlib.sha1(key.encode()).hexdigest()[:12]


def cnn_cache_digest(config, tc, data, *, budget: bool = True, **fields) -> str:
    """``cache_digest`` of a CNN trained with detector ``config`` and TrainConfig ``tc``
    on frames ``data``, with ``fields`` besides: of its ``cnn.train.trained_settings``,
    so ``tta`` (how a model is run) does not name it (models cached before it existed
    are still found), nor, with ``budget=False``, the epochs and minutes. Training
    settings and detector fields added after models were cached (``LATER_TRAIN_FIELDS``,
    ``LATER_DETECTOR_FIELDS``) name a model only when they are not at their defaults, so
    those models are still found too."""
    import dataclasses

    from broccoli_jax.cnn.train import trained_settings

    s = trained_settings(config.to_dict(), dataclasses.asdict(tc), budget=budget)
    return cache_digest({"config": _without_later(s["detector_config"], LATER_DETECTOR_FIELDS),
                         "train": _without_later(s["train_config"], LATER_TRAIN_FIELDS),
                         **fields}, data)


# Fields added since results were cached, with their defaults: they name a result only
# when they are not at their defaults, so results cached before them are still found.
LATER_DETECTOR_FIELDS = {"features": "vfh", "support_plane": None}
LATER_TRAIN_FIELDS = {"head_crops": 0.0}


def _without_later(settings: dict, later: dict) -> dict:
    """``settings`` without the ``later`` fields that are at their defaults."""
    return {k: v for k, v in settings.items() if not (k in later and v == later[k])}


def candidates_for(name: str, frames, config, *, scheme=None, cache: Path | None = None,
                   progress: bool = True):
    """CandidateSet of ``frames`` segmented with ``config`` (cached on disk by content)."""
    from broccoli_jax.evaluate import CandidateSet, candidate_set
    from broccoli_jax.segment.overlap import InstanceScheme

    scheme = scheme or InstanceScheme()
    path = None
    if cache is not None:
        settings = _without_later(config.to_dict(), LATER_DETECTOR_FIELDS)
        digest = cache_digest({"name": name, "n": len(frames), "config": settings,
                               "scheme": [scheme.first, scheme.divisor],
                               "min_gt": MIN_GT_POINTS}, frames)
        path = cache / f"{name}_{config.method}_{len(frames)}_{digest}.npz"
        if path.is_file():
            cset = CandidateSet.load(path)
            if cset.bbox is not None:  # sets cached before boxes were kept are redone
                return cset
    cset = candidate_set(frames, config=config, scheme=scheme,
                         min_gt_points=MIN_GT_POINTS, progress=progress, total=len(frames),
                         desc=f"segment {name} ({config.method})")
    if path is not None:
        cset.save(path)
    return cset


def preset_set(name: str, preset: str, frames, method: str, out: Path, *, cache: bool,
               progress: bool, features: str = "vfh"):
    """CandidateSet of a rendered field of ``preset`` (its own sphere filter), cached
    under ``name``; ``features`` as ``DetectorConfig.features``."""
    from broccoli_jax.detect import detector_config_for

    config = detector_config_for(preset, method=method).replace(features=features)
    return candidates_for(name, frames, config, cache=out / "cache" if cache else None,
                          progress=progress)


def synthetic_sets(data: dict, method: str, out: Path, *, cache: bool, progress: bool,
                   features: str = "vfh") -> dict:
    """{preset: CandidateSet} of rendered presets, each with its own sphere filter."""
    return {p: preset_set(p, p, frames, method, out, cache=cache, progress=progress,
                          features=features)
            for p, frames in data.items()}


def frame_truths(clouds) -> list:
    """The FrameTruth of each cloud's labels (heads of >= MIN_GT_POINTS counted)."""
    from broccoli_jax.evaluate.tracking import frame_truth

    return [frame_truth(np.asarray(c.label), min_gt_points=MIN_GT_POINTS) for c in clouds]


def publish(out: Path, name: str, text: str, results) -> None:
    """Writes ``name``.md and ``name``.json to ``out`` (atomically) and prints the table."""
    write_atomic(out / f"{name}.md", text)
    write_atomic(out / f"{name}.json", json.dumps(results, indent=2))
    print(text)


# C and gamma of the SVM on VFH + shape features, by the default models' grid search on
# the same development frames (first 100 of each preset, seed 1000):
# `.venv/bin/python scripts/train_default_models.py --methods oes fec --features vfh+shape
# --out results/shape_models` (2026-12-17; it prints them; 5-fold accuracy 0.972 for OES,
# 0.962 on VFH alone; FEC 0.973).
SHAPE_HYPERPARAMETERS = {"oes": (1.72995, 12.32541), "fec": (5.7665, 12.32541)}


def feature_suffix(features: str) -> str:
    """What an experiment appends to its output names for ``DetectorConfig.features``:
    "" for the thesis's VFH, "_shape" with the size and shape block."""
    return "_shape" if features == "vfh+shape" else ""


def hyperparameters(method: str, *, features: str = "vfh") -> tuple[float, float]:
    """The fixed (C, gamma) of the experiments: the default models' for VFH."""
    from broccoli_jax.detect import default_model

    if features == "vfh+shape":
        if method not in SHAPE_HYPERPARAMETERS:
            raise ValueError(f"no C and gamma for {method} on vfh+shape features: run the "
                             "grid search in SHAPE_HYPERPARAMETERS' comment")
        return SHAPE_HYPERPARAMETERS[method]
    meta = default_model(method)[0].meta
    return float(meta["C"]), float(meta["gamma"])


def fit(cset, *, C: float, gamma: float, seed: int = 0):
    """The thesis's SVM on a CandidateSet's samples (positive: IoU >= 0.5 with a head)."""
    from broccoli_jax.classify import fit_svm

    keep = cset.valid & ~cset.ignored
    x = cset.features[keep]
    y = (cset.iou.max(-1)[keep] >= 0.5).astype(int)
    return fit_svm(x, y, C=C, gamma=gamma, seed=seed, meta={"method": cset.method})


def split(n: int, *, train: float = 0.75, seed: int = SPLIT_SEED):
    """The thesis's same-set protocol: a random 75/25 split of the frames."""
    perm = np.random.default_rng(seed).permutation(n)
    cut = int(round(train * n))
    return np.sort(perm[:cut]), np.sort(perm[cut:])


def train_test_sets(sets: dict, train: str, test: str):
    """(training, test) CandidateSets of one combination of named sets; the same name =
    the 75/25 frame split, else 100% / 100%."""
    if train == test:
        tr, te = split(len(sets[train].n_gt))
        return sets[train].take(tr), sets[test].take(te)
    return sets[train], sets[test]


def train_test(sets: dict, train: str, test: str, *, C: float, gamma: float):
    """(model, test CandidateSet) for one combination; same name = 75/25 split."""
    tr, te = train_test_sets(sets, train, test)
    return fit(tr, C=C, gamma=gamma), te


def save_figure(fig, out: Path, name: str, *, dpi: int = 120) -> Path:
    """Lays out ``fig``, writes ``out/name`` and closes it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / name, dpi=dpi)
    plt.close(fig)
    return out / name


def pct(v: float) -> str:
    return f"{100 * v:.1f}"


def write_atomic(path: Path, text: str) -> Path:
    from broccoli_jax.io.atomic import atomic_write

    with atomic_write(path, "w") as f:
        f.write(text)
    return path


def header(title: str) -> str:
    import platform

    return (f"# {title}\n\nbroccoli-jax, {time.strftime('%Y-%m-%d')}, {platform.machine()} "
            f"{os.cpu_count()} cores, JAX {jax.__version__} ({jax.default_backend()}). "
            f"Reproduce: `{' '.join(['.venv/bin/python'] + sys.argv)}`\n")


def md_table(head: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def synthetic_main(doc: str, run, argv=None, *, features: bool = False,
                   options: argparse.ArgumentParser | None = None) -> int:
    """The command line the synthetic-field experiments share; ``features``: ``run``
    takes ``features=`` (``DetectorConfig.features``) and the command ``--features``.
    ``options``: a parser (``add_help=False``) of an experiment's own options, listed in
    ``--help`` with the rest and passed to ``run`` as keywords (their ``dest`` names)."""

    ap = argparse.ArgumentParser(description=doc.splitlines()[0],
                                 parents=[options] if options is not None else [])
    ap.add_argument("--frames", type=int, default=300, help="frames per preset (thesis: 300)")
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--quiet", action="store_true")
    if features:
        from broccoli_jax.detect import FEATURE_SETS

        ap.add_argument("--features", choices=FEATURE_SETS, default="vfh",
                        help="the classifier's features: the thesis's VFH, or VFH and the "
                        "segment's size and shape (writes the table as NAME_shape)")
    args = ap.parse_args(argv)
    extra = {"features": args.features} if features else {}
    if options is not None:
        extra.update({k: getattr(args, k) for k in vars(options.parse_args([]))})
    run(args.frames, args.methods, args.out, cache=not args.no_cache, progress=not args.quiet,
        **extra)
    return 0
