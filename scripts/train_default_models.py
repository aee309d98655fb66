"""Trains the default models shipped in broccoli_jax/detect/models/ (one per clustering).

    .venv/bin/python scripts/train_default_models.py [--frames 100] [--seed 1000]
        [--methods oes ...] [--features vfh|vfh+shape|points] [--realtime]
        [--soil-margin M] [--out DIR]

Training frames: the first ``--frames`` frames of each synthetic preset (uk1, uk2,
spain) rendered with ``--seed`` (the experiments use other seeds), each preset with
its own sphere filter (``detector_config_for``). C and gamma: 5-fold grid search around
the thesis's values (our features are scaled differently from the thesis's, so its
gamma does not carry over). The stored detector config is uk1's. ``--features
vfh+shape`` fits the same way on VFH and the shape block (not shipped: the experiments
take the C and gamma it prints, ``experiments/protocol.py``), into ``--out``.
``--features points`` trains the point classifier (``classify.fit_pointnet``, its
defaults) and writes ``METHOD_points.npz``. ``--realtime`` trains on the decimated grid
(``DetectorConfig.realtime``) and writes ``METHOD[_points]_realtime.npz``.
``--soil-margin M`` trains with the soil filter (``DetectorConfig.soil_margin``) in place
of each preset's sphere, one config for every preset: the shipped point classifiers
are trained so (``--features points --soil-margin 0.03``), to hold where the camera
sits higher or lower than on the presets.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from broccoli_jax._version import __version__
from broccoli_jax.detect import (
    FEATURE_SETS,
    detector_config_for,
    feature_layout,
    fit_classifier,
    save_classifier,
    training_set,
)
from broccoli_jax.synth import iter_sequence

OUT = Path(__file__).resolve().parents[1] / "broccoli_jax" / "detect" / "models"


def _config(preset, method, args):
    config = detector_config_for(preset, method=method).replace(features=args.features)
    if args.soil_margin is not None:
        config = config.replace(filter_radius=None, soil_margin=args.soil_margin)
    return config.realtime() if args.realtime else config


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--methods", nargs="+", default=["oes", "fec", "eac", "orgs"])
    ap.add_argument("--features", choices=FEATURE_SETS, default="vfh")
    ap.add_argument("--realtime", action="store_true", help="the decimated-grid detector")
    ap.add_argument("--soil-margin", type=float, default=None,
                    help="the soil filter's margin, metres, in place of the sphere")
    ap.add_argument("--out", type=Path, default=OUT, help="folder for the models")
    args = ap.parse_args()
    presets = ("uk1", "uk2", "spain")
    frames = {p: list(iter_sequence(jax.random.key(args.seed), p, frames=args.frames,
                                    progress=True)) for p in presets}
    for method in args.methods:
        t0 = time.perf_counter()
        xs, ys = [], []
        for p in presets:
            cfg = _config(p, method, args)
            x, y, _ = training_set(frames[p], config=cfg, progress=True)
            xs.append(x)
            ys.append(y)
        config = _config("uk1", method, args)
        meta = {"method": method, "detector_config": config.to_dict(),
                "feature_layout": feature_layout(config), "positive_iou": 0.5,
                "instance_scheme": {"first": 1, "divisor": 1}, "library_version": __version__,
                "trained_on": f"synthetic {', '.join(presets)}: first {args.frames} frames "
                              f"each, seed {args.seed}"}
        points = args.features == "points"
        model = fit_classifier(np.concatenate(xs), np.concatenate(ys), features=args.features,
                               grid_search=True, meta=meta)
        args.out.mkdir(parents=True, exist_ok=True)
        name = f"{method}{'_points' if points else ''}{'_realtime' if args.realtime else ''}"
        path = save_classifier(args.out / f"{name}.npz", model)
        m = model.meta
        fitted = (f"{m['steps']} steps, final loss {m['final_loss']:.3f}" if points else
                  f"{m['n_support']} support vectors, C {m['C']:.4g}, gamma {m['gamma']:.4g}, "
                  f"grid accuracy {m['grid_best_accuracy']:.3f}")
        print(f"{method}: {m['n_train']} segments ({m['n_positive']} broccoli), {fitted}, "
              f"{time.perf_counter() - t0:.0f} s -> {path}")


if __name__ == "__main__":
    main()
