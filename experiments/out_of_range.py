"""Fields nobody tuned the detector to: the SVM on VFH against the point classifier,
trained once on the three presets and tested zero-shot on the test-only fields of
``synth.OUT_OF_RANGE`` (camera higher, lower and tilted, smaller and larger heads,
denser leaves, a noisier sensor), and on fresh fields of the training presets; beside
them the shipped point classifiers (``default_model(features="points")``, trained on
other frames of the presets), on the full and on the decimated grid.

    python -m experiments.out_of_range [--frames 100] [--steps 2000]

Every detector runs one config everywhere: OES with the soil filter and no sphere (no
radius set per field), so nothing is tuned to the field under test. Writes
``out_of_range``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import protocol, report

MARGIN = 0.03  # the soil filter's margin (docs/results/soil_filter.md)
FEATURES = {"SVM on VFH": "vfh", "point classifier": "points"}
SHIPPED = {"shipped point classifier": False, "shipped, real-time": True}
SEED = 500  # the test fields' seeds: SEED + their index, none a training one


def config(features: str):
    """The one detector config of the experiment, for a feature set."""
    from broccoli_jax.detect import DetectorConfig

    return DetectorConfig(filter_radius=None, soil_margin=MARGIN, features=features)


def run(frames: int, out: Path, *, steps: int = 2000, cache: bool = True,
        progress: bool = True) -> dict:
    import jax

    from broccoli_jax.detect import default_model, fit_classifier
    from broccoli_jax.evaluate import CandidateSet, precision_recall_f1, score_candidates_set
    from broccoli_jax.synth import OUT_OF_RANGE, get_preset, iter_sequence

    folder = protocol.cache_dir(out) if cache else None
    C, gamma = protocol.hyperparameters("oes")
    train = {p: protocol.render(p, frames, progress=progress) for p in protocol.SETS}
    tests = list(protocol.SETS) + list(OUT_OF_RANGE)
    fields = {name: list(iter_sequence(jax.random.key(SEED + i), get_preset(name),
                                       frames=frames, progress=progress))
              for i, name in enumerate(tests)}
    results: dict = {name: {} for name in tests}

    def score(label, model, cfg):
        for i, name in enumerate(tests):
            test = protocol.candidates_for(f"{name}@{SEED + i}", fields[name], cfg,
                                           cache=folder, progress=progress)
            rec = score_candidates_set(test, model)
            p, r, f1 = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
            results[name][label] = {"precision": p, "recall": r, "f1": f1, "n_gt": rec.n_gt}
            report.log(f"{label}, {name}: P {p:.3f} R {r:.3f} F1 {f1:.3f}")

    for label, features in FEATURES.items():
        cfg = config(features)
        sets = [protocol.candidates_for(p, clouds, cfg, cache=folder, progress=progress)
                for p, clouds in train.items()]
        both = CandidateSet.concat(sets)
        keep = both.valid & ~both.ignored
        model = fit_classifier(both.features[keep], (both.iou.max(-1)[keep] >= 0.5).astype(int),
                               features=features, C=C, gamma=gamma, steps=steps)
        score(label, model, cfg)
    for label, realtime in SHIPPED.items():
        model, cfg = default_model("oes", features="points", realtime=realtime)
        score(label, model, cfg)
    labels = list(FEATURES) + list(SHIPPED)
    rows = [[name, "training preset, new field" if name in protocol.SETS else "outside",
             v[next(iter(FEATURES))]["n_gt"]]
            + [" / ".join(report.pct(v[label][k]) for k in ("precision", "recall", "f1"))
               for label in labels]
            for name, v in results.items()]
    text = report.header("Detection on fields outside the training presets' ranges")
    text += (f"\nTrained once on {frames} frames each of {', '.join(protocol.SETS)}; tested "
             f"zero-shot on {frames} frames of a new field of each preset and of each "
             "test-only field (`synth.OUT_OF_RANGE`: high, camera 12 cm higher; low, 9 cm "
             "lower; small, heads 6-9 cm; large, 17-22 cm; dense, 15-20 leaves a plant and "
             "2 over each head; noisy, twice the depth noise and dropouts; tilted, 12 deg). "
             f"One config for every field: OES, the soil filter ({MARGIN:g} m), no radius. "
             f"SVM: Table 3.2's C and gamma. Point classifier: `classify.fit_pointnet`, "
             f"{steps} steps. Shipped: `default_model('oes', features='points')` and its "
             "real-time twin (`scripts/train_default_models.py --features points "
             "--soil-margin 0.03 [--realtime]`: 100 other frames of each preset, seed 1000), "
             "the same filter. Confidence 0.5, IoU 0.5, heads of >= "
             f"{protocol.MIN_GT_POINTS} points.\n\n")
    text += report.md_table(["test field", "kind", "heads"]
                            + [f"{label} P / R / F1" for label in labels], rows)
    report.publish(out, "out_of_range", text, results)
    return results


def main(argv=None) -> int:
    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--steps", type=int, default=2000, help="point classifier training steps")
    return report.field_main(__doc__, run, argv, frames=100, options=own)


if __name__ == "__main__":
    sys.exit(main())
