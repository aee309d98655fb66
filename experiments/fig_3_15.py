"""Figure 3.15: per-stage time of the detector for each clustering on a 512x424
synthetic frame (medians of warm, compiled runs), beside the thesis's frame rates.

    python -m experiments.fig_3_15 [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments import protocol, report, thesis


def stage_times(method: str, cloud, *, repeats: int) -> dict:
    import jax

    from broccoli_jax.classify import svm_score
    from broccoli_jax.describe import vfh
    from broccoli_jax.detect import default_model, detect, detector_config_for, segment_sizes
    from broccoli_jax.evaluate.timing import median_ms
    from broccoli_jax.geometry import normals, sphere_filter
    from broccoli_jax.segment import cluster_labels, organized_edges, segment_table

    model, _ = default_model(method, features="vfh")
    config = detector_config_for("uk1", method=method)
    cc = config.cluster
    xyz = sphere_filter(cloud.xyz, config.filter_radius)
    surf = normals(xyz)

    def clustering(x, n, c):
        e = organized_edges(x, n) if method == "oes" else None
        lab = cluster_labels(x, n, c, e, config=cc)
        return segment_table(lab, x, capacity=cc.capacity, min_size=cc.min_size).label

    seg = jax.jit(clustering)(xyz, surf.normals, surf.curvature)
    sig = vfh(xyz, surf.normals, seg, capacity=cc.capacity)
    from broccoli_jax.detect import vfh_features

    feats = vfh_features(sig)
    f = {
        "filter": (jax.jit(lambda x: sphere_filter(x, config.filter_radius)), (cloud.xyz,)),
        "normals": (jax.jit(lambda x: normals(x).normals), (xyz,)),
        "clustering": (jax.jit(clustering), (xyz, surf.normals, surf.curvature)),
        "VFH": (jax.jit(lambda x, n, s: vfh(x, n, s, capacity=cc.capacity)),
                (xyz, surf.normals, seg)),
        "SVM + size": (jax.jit(lambda m, ft, x, s: (svm_score(m, ft), segment_sizes(
            x, s, segment_table(s, x, capacity=cc.capacity).centroid, capacity=cc.capacity))),
            (model, feats, xyz, seg)),
    }
    out = {name: median_ms(fn, *a, repeats=repeats) for name, (fn, a) in f.items()}
    out["whole detector"] = median_ms(lambda c: detect(c, model, config), cloud.xyz,
                                      repeats=repeats)
    return out


def run(out: Path, *, repeats: int = 7, methods=protocol.METHODS, progress=True) -> dict:
    import matplotlib.pyplot as plt

    from broccoli_jax.plot import plot_stage_times

    cloud = protocol.render("uk1", 1, progress=False)[0]
    times = {}
    for m in methods:
        times[m] = stage_times(m, cloud, repeats=repeats)
        report.log(f"{m}: " + ", ".join(f"{k} {v:.1f}" for k, v in times[m].items()))
    parts = {m: {k: v for k, v in t.items() if k != "whole detector"} for m, t in times.items()}
    fig = plot_stage_times(parts, reference_ms={m: 1e3 / thesis.FPS[m] for m in methods})
    fig.savefig(out / "fig_3_15.png", dpi=110)
    plt.close(fig)
    stages = list(next(iter(times.values())))
    rows = [[m.upper()] + [f"{times[m][s]:.1f}" for s in stages] + [f"{1e3 / thesis.FPS[m]:.1f}"]
            for m in methods]
    text = report.header("Figure 3.15: per-stage time per clustering (ms, 512x424)")
    text += (f"\nMedian of {repeats} warm, compiled runs on one synthetic uk1 frame; the "
             "stages run separately; the whole detector is one compiled program. "
             "Thesis: an Intel i7 at 3.7 GHz, PCL.\n\n")
    text += report.md_table(["method"] + stages + ["thesis whole"], rows)
    text += "\n![stage times](fig_3_15.png)\n"
    report.publish(out, "fig_3_15", text, times)
    return times


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--methods", nargs="+", default=list(protocol.METHODS))
    ap.add_argument("--out", type=Path, default=protocol.RESULTS)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    run(args.out, repeats=args.repeats, methods=args.methods)
    return 0


if __name__ == "__main__":
    sys.exit(main())
