"""Pictures of detections and of the detection metrics (PR curves, stage times)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["show_detections", "save_detections_png", "plot_pr_curves", "plot_stage_times"]


def _overlay(cloud, det, label=None):
    """u8[H, W, 3]: grey depth, candidates dark, detections green (TP with ``label``),
    red (FP), ground-truth heads no detection covers yellow."""
    xyz = np.asarray(cloud.xyz)
    z = xyz[..., 2]
    ok = np.isfinite(z)
    lo, hi = (np.nanpercentile(z, [2, 98]) if ok.any() else (0.0, 1.0))
    grey = np.where(ok, 0.35 + 0.5 * np.clip((hi - z) / max(hi - lo, 1e-6), 0, 1), 1.0)
    img = np.repeat(grey[..., None], 3, -1)
    seg = np.asarray(det.segments)
    pos = np.asarray(det.positive)
    cand = (seg > 0) & ~pos[np.clip(seg - 1, 0, len(pos) - 1)]
    img[cand] *= 0.7
    gt = None if label is None else np.asarray(label) > 0
    for k in np.flatnonzero(pos):
        m = seg == k + 1
        good = gt is None or gt[m].mean() > 0.5
        img[m] = (0.15, 0.85, 0.2) if good else (0.9, 0.15, 0.1)
    if gt is not None:
        covered = np.isin(seg, np.flatnonzero(pos) + 1)
        img[gt & ~covered] = (0.95, 0.85, 0.1)
    return (img * 255).astype(np.uint8)


def show_detections(cloud, det, *, title: str | None = None, ax=None, label=None):
    """Draws a frame's detections with their scores and hull diameters.

    Green: detection (on a head when ``label`` is given); red: detection off the heads;
    yellow: head points no detection covers; darker: candidates the SVM rejected.
    """
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    ax.imshow(_overlay(cloud, det, label))
    for k in np.flatnonzero(np.asarray(det.positive)):
        r0, c0, r1, c1 = np.asarray(det.bbox_px[k])
        ax.text(c0, max(r0 - 3, 8), f"{float(det.score[k]):.2f}  "
                f"{100 * float(det.diameter_hull[k]):.0f} cm", color="white", fontsize=7,
                bbox={"facecolor": "black", "alpha": 0.5, "pad": 1, "edgecolor": "none"})
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    return ax.figure


def save_detections_png(cloud, det, path, *, title: str | None = None, label=None) -> Path:
    import matplotlib.pyplot as plt

    from broccoli_jax.io.atomic import atomic_write

    fig = show_detections(cloud, det, title=title, label=label)
    path = Path(path)
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_pr_curves(records: dict, *, thresholds=(0.5, 0.6, 0.7, 0.8, 0.9, 0.95), ncols=4):
    """Precision-recall curves per IoU threshold (thesis Fig. 3.12).

    Args:
      records: {panel title: DetectionRecord}.
    """
    import matplotlib.pyplot as plt

    from broccoli_jax.evaluate.metrics import average_precision, pr_curve

    n = len(records)
    rows = -(-n // ncols)
    fig, axes = plt.subplots(rows, min(n, ncols), figsize=(3.2 * min(n, ncols), 3.0 * rows),
                             squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, (name, rec) in zip(axes.ravel(), records.items(), strict=False):
        for j, t in enumerate(thresholds):
            tp = rec.tp_at(t)
            p, r, _ = pr_curve(rec.score, tp, rec.n_gt)
            ap = average_precision(rec.score, tp, rec.n_gt)
            # No candidates: no curve, but the legend still says AP 0.
            x, y = (np.r_[0, r], np.r_[p[:1], p]) if len(p) else ([], [])
            ax.step(x, y, where="post", color=cmap(j / max(len(thresholds) - 1, 1)), lw=1.2,
                    label=f"IoU {t:.2f}: AP {100 * ap:.1f}")
        ax.set(xlim=(0, 1.02), ylim=(0, 1.02), xlabel="recall", ylabel="precision")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=6, loc="lower left")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[n:]:
        ax.set_axis_off()
    fig.tight_layout()
    return fig


def plot_stage_times(times: dict, *, reference_ms: dict | None = None):
    """Stacked bars of per-stage milliseconds per method (thesis Fig. 3.15).

    Args:
      times: {method: {stage: ms}}; reference_ms: {method: ms} drawn as markers.
    """
    import matplotlib.pyplot as plt

    methods = list(times)
    stages = list(next(iter(times.values())))
    fig, ax = plt.subplots(figsize=(6, 3.6))
    bottom = np.zeros(len(methods))
    for i, s in enumerate(stages):
        v = np.array([times[m].get(s, 0.0) for m in methods])
        ax.bar(methods, v, bottom=bottom, label=s, color=plt.get_cmap("tab10")(i))
        bottom += v
    if reference_ms:
        ax.scatter(methods, [reference_ms.get(m, np.nan) for m in methods], color="black",
                   marker="_", s=400, zorder=3, label="thesis (i7 3.7 GHz)")
    ax.set_ylabel("ms per 512x424 frame")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig
