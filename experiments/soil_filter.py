"""The fixed sphere filter against one that finds the soil, when the camera rides higher
or lower than the field it was set for (issue: "no hand-set radius that silently drops
heads").

The SVM is trained on UK (uk1 + uk2) with Table 3.2's features, once per filter: the
thesis's sphere set 2 cm short of each preset's soil, and the soil filter
(``DetectorConfig.soil_margin``: the soil found in each frame, points within the margin
above it dropped) with no radius. Each is tested on fields of every preset, rendered as
set and with the camera ``--shift`` metres higher and lower (fields of their own: other
seeds than the training fields'). The sphere
keeps the radius of the field it was set for, as a robot's shipped model would; the
soil filter has nothing to set.

    python -m experiments.soil_filter [--frames 100] [--shift 0.05] [--margin 0.03]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import protocol, report


def _shifted(preset: str, dz: float):
    """The preset with its camera ``dz`` metres higher (soil and scene farther)."""
    from broccoli_jax.synth import get_preset

    p = get_preset(preset)
    if dz == 0:
        return p
    return p.replace(name=f"{preset}{dz:+.2f}", soil_depth=p.soil_depth + dz,
                     distance=p.distance + dz)


def _configs(preset: str, margin: float) -> dict:
    from broccoli_jax.detect import detector_config_for

    sphere = detector_config_for(preset)
    return {"sphere": sphere, "soil": sphere.replace(filter_radius=None, soil_margin=margin)}


def run(frames: int, out: Path, *, cache: bool = True, progress: bool = True,
        shift: float = 0.05, margin: float = 0.03) -> dict:
    import jax

    from broccoli_jax.evaluate import CandidateSet, precision_recall_f1, score_candidates_set
    from broccoli_jax.synth import iter_sequence

    folder = protocol.cache_dir(out) if cache else None
    C, gamma = protocol.hyperparameters("oes")
    models = {}
    for kind in ("sphere", "soil"):
        train = [protocol.candidates_for(p, protocol.render(p, frames, progress=progress),
                                         _configs(p, margin)[kind], cache=folder,
                                         progress=progress) for p in ("uk1", "uk2")]
        models[kind] = protocol.fit(CandidateSet.concat(train), C=C, gamma=gamma)
    results = {}
    for preset in protocol.SETS:
        for dz in (0.0, shift, -shift):
            field = _shifted(preset, dz)
            # Seeds of their own: no test field is a training one.
            seed = protocol.SEEDS[preset] + 100 + int(round(1000 * dz))
            clouds = list(iter_sequence(jax.random.key(seed), field, frames=frames,
                                        progress=progress))
            row = {"soil_depth": field.soil_depth}
            for kind, config in _configs(preset, margin).items():
                test = protocol.candidates_for(field.name, clouds, config, cache=folder,
                                               progress=progress)
                rec = score_candidates_set(test, models[kind])
                p, r, f1 = precision_recall_f1(rec.score, rec.tp[0], rec.n_gt)
                row[kind] = {"precision": p, "recall": r, "f1": f1, "n_gt": rec.n_gt}
            results[field.name] = row
            report.log(f"{field.name}: sphere F1 {row['sphere']['f1']:.3f}, soil F1 "
                       f"{row['soil']['f1']:.3f}")
    rows = [[name, f"{v['soil_depth']:.2f}", v["sphere"]["n_gt"],
             " / ".join(report.pct(v["sphere"][k]) for k in ("precision", "recall", "f1")),
             " / ".join(report.pct(v["soil"][k]) for k in ("precision", "recall", "f1"))]
            for name, v in results.items()]
    text = report.header("The sphere filter against the soil filter, camera higher and lower")
    text += (f"\nOES + SVM (Table 3.2's features, C and gamma) trained on {frames} frames each "
             f"of uk1 and uk2, once per filter; tested on {frames} frames of each preset as "
             f"set and with the camera {shift:g} m higher (+) and lower (-), on fields of "
             f"their own (other seeds). "
             f"Sphere: 2 cm short of the soil of the field it was set for (the thesis's "
             f"rule), kept when the camera moves. Soil filter: the soil found in each frame "
             f"(`geometry.soil_filter`), points within {margin:g} m above it dropped, no "
             f"radius. Confidence 0.5, IoU 0.5, heads of >= {protocol.MIN_GT_POINTS} "
             "points.\n\n")
    text += report.md_table(["test field", "soil depth (m)", "heads", "sphere P / R / F1",
                             "soil filter P / R / F1"], rows)
    report.publish(out, "soil_filter", text, results)
    return results


def main(argv=None) -> int:
    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--shift", type=float, default=0.05, help="camera shift, metres")
    own.add_argument("--margin", type=float, default=0.03, help="soil filter margin, metres")
    return report.field_main(__doc__, run, argv, frames=100, options=own)


if __name__ == "__main__":
    sys.exit(main())
