"""The thesis's protocols, shared by every experiment: the synthetic datasets (presets,
seeds, frames), the 75/25 same-set split and 100/100 across sets, Table 3.2's four
combinations and Tables 4-5's nine, the fixed SVM hyper-parameters, the tracker's
settings, and the caches of candidate sets and trained CNNs.

Each frame is segmented once per clustering (``CandidateSet``); every SVM of an
experiment then only scores and matches the cached candidates. C and gamma are the
default models' (chosen by 5-fold grid search on a separate development field, seed
1000), fixed for every experiment, as the thesis fixed its values after one search.
Caches never go under docs/results: ``cache_dir``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import jax
import numpy as np

from experiments import report

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"  # each report's one current place
METHODS = ("oes", "fec", "eac", "orgs")
SEEDS = {"uk1": 0, "uk2": 1, "spain": 2}  # the experiments' fields (defaults: seed 1000)
MIN_GT_POINTS = 200  # instances smaller than the smallest kept cluster are not counted
SPLIT_SEED = 0
SETS = ("uk1", "uk2", "spain")  # Tables 4 and 5: every train x test pair, nine
COMBOS = ("UK v UK", "UK v Spain", "Spain v Spain", "Spain v UK")  # Table 3.2 (UK = uk1 + uk2)
CAPACITY = 16  # track slots; the synthetic fields show at most ~10 heads a frame
TRUTH_SLOTS = 16  # ground-truth box slots per frame


def cache_dir(out: Path) -> Path:
    """Where an experiment writing to ``out`` caches its candidate sets and models:
    results/cache for the published reports (docs/results holds reports only), else
    ``out``/cache."""
    out = Path(out).resolve()
    return ROOT / "results" / "cache" if out == RESULTS.resolve() else out / "cache"


def render(preset: str, frames: int, *, progress: bool = True, seed: int | None = None):
    """``frames`` rendered frames of ``preset``'s field (seed: SEEDS[preset] unless given).

    A request of at most ``_RENDERED_BYTES`` renders once per process: the small runs
    of several experiments in one process (the test suite) ask for the same fields
    again and again, and rendering is numpy work of about half a second a frame. The
    thesis-sized runs are not kept. The frames' arrays are made read-only, so that no
    caller can change what the next one gets."""
    from broccoli_jax.synth import iter_sequence

    seed = SEEDS[preset] if seed is None else seed
    key = (preset, int(frames), int(seed))
    if key in _RENDERED:
        return list(_RENDERED[key][0])
    clouds = list(iter_sequence(jax.random.key(seed), preset, frames=frames, progress=progress))
    size = sum(a.nbytes for c in clouds for a in (c.xyz, c.rgb, c.label))
    if size <= _RENDERED_BYTES:
        for c in clouds:
            for a in (c.xyz, c.rgb, c.label):
                if isinstance(a, np.ndarray):
                    a.flags.writeable = False
        _RENDERED[key] = (clouds, size)
        while sum(n for _, n in _RENDERED.values()) > _RENDERED_BYTES:
            _RENDERED.pop(next(iter(_RENDERED)))  # the oldest goes first
    return list(clouds)


_RENDERED: dict[tuple, tuple[list, int]] = {}  # (frames, their bytes) by request
_RENDERED_BYTES = 400 * 2**20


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
LATER_DETECTOR_FIELDS = {"features": "vfh", "support_plane": None, "decimate": 1,
                         "soil_margin": None}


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


def detector_config(preset: str, method: str = "oes", *, features: str = "vfh",
                    realtime: bool = False):
    """The experiments' detector for a preset: its own sphere filter
    (``detector_config_for``), ``features`` as ``DetectorConfig.features``, and with
    ``realtime`` the decimated grid (``DetectorConfig.realtime``)."""
    from broccoli_jax.detect import detector_config_for

    config = detector_config_for(preset, method=method).replace(features=features)
    return config.realtime() if realtime else config


def preset_set(name: str, preset: str, frames, method: str, out: Path, *, cache: bool,
               progress: bool, features: str = "vfh", realtime: bool = False):
    """CandidateSet of a rendered field of ``preset`` (``detector_config``), cached
    under ``name``."""
    config = detector_config(preset, method, features=features, realtime=realtime)
    return candidates_for(name, frames, config, cache=cache_dir(out) if cache else None,
                          progress=progress)


def synthetic_sets(data: dict, method: str, out: Path, *, cache: bool, progress: bool,
                   features: str = "vfh", realtime: bool = False) -> dict:
    """{preset: CandidateSet} of rendered presets, each with its own sphere filter."""
    return {p: preset_set(p, p, frames, method, out, cache=cache, progress=progress,
                          features=features, realtime=realtime)
            for p, frames in data.items()}


def frame_truths(clouds) -> list:
    """The FrameTruth of each cloud's labels (heads of >= MIN_GT_POINTS counted)."""
    from broccoli_jax.evaluate.tracking import frame_truth

    return [frame_truth(np.asarray(c.label), min_gt_points=MIN_GT_POINTS) for c in clouds]


# C and gamma of the SVM on VFH + shape features, by the default models' grid search on
# the same development frames (first 100 of each preset, seed 1000):
# `.venv/bin/python scripts/train_default_models.py --methods oes fec --features vfh+shape
# --out results/shape_models` (it prints them; 5-fold accuracy 0.972 for OES,
# 0.962 on VFH alone; FEC 0.973).
SHAPE_HYPERPARAMETERS = {"oes": (1.72995, 12.32541), "fec": (5.7665, 12.32541)}


def hyperparameters(method: str, *, features: str = "vfh") -> tuple[float, float]:
    """The fixed (C, gamma) of the experiments: the default models' for VFH."""
    from broccoli_jax.detect import default_model

    if features == "vfh+shape":
        if method not in SHAPE_HYPERPARAMETERS:
            raise ValueError(f"no C and gamma for {method} on vfh+shape features: run the "
                             "grid search in SHAPE_HYPERPARAMETERS' comment")
        return SHAPE_HYPERPARAMETERS[method]
    # The point classifier has neither; the VFH model's are returned and not read.
    meta = default_model(method, features="vfh")[0].meta
    return float(meta["C"]), float(meta["gamma"])


def fit(cset, *, C: float, gamma: float, seed: int = 0):
    """The segment classifier of a CandidateSet's features on its samples (positive:
    IoU >= 0.5 with a head): the thesis's SVM with C and gamma on VFH features, the
    point classifier on ``features="points"``'s (``detect.fit_classifier``; they are
    told apart by their width)."""
    from broccoli_jax.detect import DetectorConfig, feature_count, fit_classifier

    keep = cset.valid & ~cset.ignored
    x = cset.features[keep]
    y = (cset.iou.max(-1)[keep] >= 0.5).astype(int)
    points = x.shape[-1] == feature_count(DetectorConfig(features="points"))
    return fit_classifier(x, y, features="points" if points else "vfh", C=C, gamma=gamma,
                          seed=seed, meta={"method": cset.method})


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


def tracker_config(preset: str, **changes):
    from broccoli_jax.synth import get_preset
    from broccoli_jax.track import TrackerConfig, field_velocity_px

    return TrackerConfig(capacity=CAPACITY, velocity=field_velocity_px(get_preset(preset)),
                         **changes)


def observations(frames, preset: str, *, progress: bool, realtime: bool = False):
    """Observation stacked over frames (the detector config's filter and normals)."""
    import jax
    from tqdm.auto import tqdm

    from broccoli_jax.track import observation, stack_frames

    cfg = detector_config(preset, realtime=realtime)
    obs = [jax.device_get(observation(c.xyz, cfg))
           for c in tqdm(frames, desc=f"normals {preset}", disable=not progress)]
    return stack_frames(obs)


def measurements(cset, idx, model, *, config=None):
    """Measurements [F, K] of the cached candidates of frames ``idx`` scored by model,
    through ``Measurements.from_detections`` (the tracker's one way in) with the
    detector config's threshold (default: ``DetectorConfig``'s)."""
    import types

    import jax.numpy as jnp

    from broccoli_jax.detect import DetectorConfig
    from broccoli_jax.evaluate.detection import candidate_scores
    from broccoli_jax.track import Measurements

    config = DetectorConfig() if config is None else config
    score = np.asarray(candidate_scores(model, jnp.asarray(cset.features[idx])))
    nan = np.full(score.shape, np.nan, np.float32)
    # The cached candidates carry the Detections fields the tracker reads.
    det = types.SimpleNamespace(bbox_px=cset.bbox[idx], centroid=cset.centroid[idx],
                                positive=cset.valid[idx] & (score >= config.score_threshold),
                                score=score, diameter_bbox=nan, diameter_hull=nan)
    meas = Measurements.from_detections(det)  # detected: every one of these frames
    return meas.replace(diameter=None, detected=jnp.ones(len(idx), bool))


def combinations(data: dict, sets: dict, frames: int, *, C: float, gamma: float,
                 progress: bool, cache: dict | None = None, realtime: bool = False):
    """The nine train x test combinations of the tables' protocol (``run`` and the
    scripts that study them): yields (train, test, Observation [F], Measurements [F, K],
    F truths), with the SVM of ``sets[train]`` (CandidateSets) fitted with C and gamma.
    ``cache``: a dict kept between calls on the same ``data`` (several methods), so that
    the truths and each test set's observations are computed once. ``realtime``: the
    observations of the decimated grid's normals (``DetectorConfig.realtime``)."""
    import jax

    cache = {} if cache is None else cache
    if "truth" not in cache:
        cache["truth"] = {p: frame_truths(data[p]) for p in SETS}
    truth = cache["truth"]
    cut = int(round(0.75 * frames))
    for test in SETS:
        if ("obs", test, realtime) not in cache:
            cache[("obs", test, realtime)] = observations(data[test], test, progress=progress,
                                                          realtime=realtime)
        obs_all = cache[("obs", test, realtime)]
        for train in SETS:
            tr = np.arange(frames)[:cut] if train == test else np.arange(frames)
            te = np.arange(frames)[cut:] if train == test else np.arange(frames)
            model = fit(sets[train].take(tr), C=C, gamma=gamma)
            yield (train, test, jax.tree.map(lambda x, i=te: x[i], obs_all),
                   measurements(sets[test], te, model), [truth[test][i] for i in te])


def field_of(preset: str, frames: int):
    """The synth Field (layout, camera track, heads) that ``render`` films."""
    import jax

    from broccoli_jax.synth import get_preset, make_field

    return make_field(jax.random.key(SEEDS[preset]), get_preset(preset), frames=frames)


def travel(field):
    """(the sensor's travel along the row at each of ``field``'s frames, metres f[F]; its
    tilt, degrees)."""
    return np.asarray(field.camera_y, np.float64), float(field.preset.tilt_deg)


def truth_arrays(truths):
    """(f32[F, G, 4], bool[F, G]) of FrameTruths (counted heads only)."""
    from broccoli_jax.track import truth_table

    return truth_table(truths, capacity=TRUTH_SLOTS)


def training_seed(preset, seed: int | None) -> int:
    """The training seed: ``seed``, or the preset's rendering seed."""
    return SEEDS[preset] if seed is None else seed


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
                  seed=training_seed(preset, seed))
    digest = cnn_cache_digest(config, tc, frames, **fields)
    run = cnn_cache_digest(config, tc, frames, budget=False, **fields)
    stem = cache_dir(out) / f"cnn_{preset}_{len(frames)}_w{args.width}"
    return config, tc, Path(f"{stem}_{digest}.npz"), Path(f"{stem}_run-{run}.ckpt")


def cnn_model(preset, frames, tr, args, out: Path, *, seed: int | None = None, names=None):
    """The CNN of ``cnn_settings`` (cached, or trained and cached); ``names`` label the
    frames in messages (default "PRESET frame I")."""
    import jax

    from broccoli_jax.cnn.infer import load_cnn, save_cnn
    from broccoli_jax.cnn.train import checkpoint_budget, exceeds, prepare, split_indices, train_cnn

    seed = training_seed(preset, seed)
    config, tc, path, ckpt = cnn_settings(preset, frames, tr, args, out, seed=seed)
    if path.is_file() and not args.no_cache:
        return load_cnn(path)
    if args.no_cache:
        ckpt = None
    elif (old := checkpoint_budget(ckpt)) is not None and exceeds(old, tc):
        report.log(f"{ckpt.name} holds a longer run ({old}) than this one: training anew "
                   f"without a checkpoint")
        ckpt = None
    elif old is not None:
        report.log(f"resume {ckpt.name} (a run of {old['minutes']} min, {old['epochs']} epochs "
                   f"at most) to {tc.minutes} min, {tc.epochs} epochs")
    fit, val, _ = split_indices(len(tr), seed=SPLIT_SEED, test=0.0)
    data = prepare([frames[i] for i in tr], config=config,
                   names=[names[i] if names else f"{preset} frame {i}" for i in tr])
    report.log(f"train CNN on {preset}: {len(fit)} frames, {len(val)} validation, "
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


def score_detector(frames, model, config) -> tuple[dict, object]:
    """A cell's figures (mAP, AP@0.5, broccoli IoU, P / R / F1 at IoU 0.5 and the
    config's score threshold) of ``model`` run as ``config`` on ``frames``, and the
    DetectionRecord they come from."""
    from broccoli_jax.evaluate import average_precisions, evaluate_frames
    from broccoli_jax.evaluate.metrics import precision_recall_f1

    rec = evaluate_frames(frames, model, config=config, batch=4,
                          min_gt_points=MIN_GT_POINTS)
    aps = average_precisions(rec)
    sem = np.asarray(rec.semantic, np.float64)
    p, r, f1 = precision_recall_f1(rec.score, rec.tp_at(0.5), rec.n_gt,
                                   score_threshold=config.score_threshold)
    return {"map": float(np.mean(aps)), "ap50": aps[0], "iou": float(sem[1, 0] / max(sem[1, 1], 1)),
            "precision": p, "recall": r, "f1": f1}, rec


def cnn_parser(*, several_frames: bool = False, doc: str = "Train and test the CNN.",
           name: str | None = None) -> argparse.ArgumentParser:
    """The options of the CNN experiments (table_4, cnn_pooled, cnn_field_size);
    ``several_frames``: ``--frames`` takes one field length or more. ``doc``: the
    experiment's docstring (the description is its first line); with ``name``, the
    parser has ``--name`` for its results file (default ``name``)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    if name:
        ap.add_argument("--name", default=None,
                        help=f"results file name (default {name}): OUT/NAME.md, .json")
    if several_frames:
        ap.add_argument("--frames", type=int, nargs="+", default=[300, 600],
                        help="field lengths to train on, a model each")
    else:
        ap.add_argument("--frames", type=int, default=300)
    # The defaults are the best recipe measured on 2 CPU cores (docs/results/table_4.md);
    # the thesis's schedule is --decay-every 200 --instance-balance 0 --no-batch-norm.
    ap.add_argument("--minutes", type=float, default=30.0, help="training budget per preset")
    ap.add_argument("--width", type=int, default=8)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--decay-every", type=int, default=8,
                    help="epochs between the x 0.7 steps of the learning rate (thesis 200)")
    ap.add_argument("--instance-balance", type=float, default=1.0, metavar="A",
                    help="per-head loss weights (train --instance-balance; 0 = thesis)")
    ap.add_argument("--batch-norm", action=argparse.BooleanOptionalAction, default=True,
                    help="train with batch normalisation (train --batch-norm; thesis: no)")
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
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--no-cache", action="store_true",
                    help="recompute the OES candidates and retrain every CNN from scratch "
                         "(no checkpoint resumed); the cache's models are replaced")
    ap.add_argument("--quiet", action="store_true")
    return ap
