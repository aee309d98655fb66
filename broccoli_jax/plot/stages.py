"""Pictures of the chapter-3 stages on one frame: normals, curvature, edges, clusterings."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from broccoli_jax.plot.frame import label_colours, save_png
from broccoli_jax.types import Cloud

__all__ = ["normal_map", "edge_map", "stage_arrays", "show_stages", "save_stages_png"]

_EDGE_COLOURS = {1: (0.6, 0.6, 0.6), 2: (0.9, 0.1, 0.1), 4: (0.1, 0.3, 0.9), 8: (0.1, 0.7, 0.2)}


def normal_map(normals) -> np.ndarray:
    """f32[H, W, 3] in [0, 1]: each normal component as a colour channel, white where NaN."""
    n = np.asarray(normals, np.float32)
    rgb = np.clip((n + 1.0) * 0.5, 0.0, 1.0)  # unit normals round to just past +-1
    return np.where(np.isfinite(n), rgb, 1.0)


def edge_map(edges) -> np.ndarray:
    """f32[H, W, 3]: NaN boundary grey, occluding red, occluded blue, high curvature green."""
    e = np.asarray(edges)
    out = np.ones(e.shape + (3,), np.float32)
    for bit, colour in _EDGE_COLOURS.items():
        out[(e & bit) > 0] = colour
    return out


def stage_arrays(cloud: Cloud, *, min_size: int = 200) -> dict:
    """Runs the chapter-3 stages on one cloud, with the detector's clustering settings
    (``detect.METHOD_DEFAULTS``); returns the arrays the figure shows."""
    from broccoli_jax.detect.config import METHOD_DEFAULTS
    from broccoli_jax.geometry import normals
    from broccoli_jax.segment import METHODS, cluster_labels, organized_edges, segment_table

    xyz = np.asarray(cloud.xyz)
    surf = normals(xyz)
    edges = organized_edges(xyz, surf.normals)
    out = {"normals": np.asarray(surf.normals), "curvature": np.asarray(surf.curvature),
           "edges": np.asarray(edges)}
    for m in METHODS:
        # The detector's own settings: one source of clustering defaults.
        label = cluster_labels(xyz, surf.normals, surf.curvature, edges,
                               config=METHOD_DEFAULTS[m])
        out[m] = np.asarray(segment_table(label, xyz, capacity=256, min_size=min_size).label)
    return out


def show_stages(cloud: Cloud, *, title: str | None = None, arrays: dict | None = None):
    """A 2 x 4 figure: colour, normals, curvature, edges; FEC, EAC, ORGS, OES segments."""
    import matplotlib.pyplot as plt

    a = arrays if arrays is not None else stage_arrays(cloud)
    fig, axes = plt.subplots(2, 4, figsize=(16, 6.4), constrained_layout=True)
    axes[0, 0].imshow(np.asarray(cloud.rgb))
    axes[0, 0].set_title("colour")
    axes[0, 1].imshow(normal_map(a["normals"]))
    axes[0, 1].set_title("normals (x, y, z as r, g, b)")
    curv = np.where(np.isfinite(a["curvature"]), a["curvature"], np.nan)
    im = axes[0, 2].imshow(curv, cmap="magma", vmin=0, vmax=np.nanpercentile(curv, 99)
                           if np.isfinite(curv).any() else 1)
    fig.colorbar(im, ax=axes[0, 2], fraction=0.046, pad=0.02)
    axes[0, 2].set_title("curvature l0 / (l0 + l1 + l2)")
    axes[0, 3].imshow(edge_map(a["edges"]))
    axes[0, 3].set_title("edges: NaN grey, occluding red,\noccluded blue, curvature green")
    for ax, m in zip(axes[1], ("fec", "eac", "orgs", "oes"), strict=True):
        lab = a[m]
        ax.imshow(np.where((lab > 0)[..., None], label_colours(lab) / 255.0, 0.92))
        ax.set_title(f"{m.upper()}: {len(np.unique(lab[lab > 0]))} segments of >= 200 points")
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    return fig


def save_stages_png(cloud: Cloud, path, *, title: str | None = None, dpi: int = 90) -> Path:
    """Writes ``show_stages``'s picture to ``path`` (PNG)."""
    return save_png(lambda: show_stages(cloud, title=title), path, dpi=dpi)
