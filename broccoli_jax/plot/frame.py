"""Pictures of single frames: depth, colour and labels side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from broccoli_jax.types import Cloud

__all__ = ["label_colours", "show_frame", "save_frame_png"]


def label_colours(label: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """u8[H, W, 3]: a distinct colour per label, black for 0 (background)."""
    label = np.asarray(label)
    ids = np.unique(label[label > 0])
    rng = np.random.default_rng(seed)
    table = np.zeros((int(ids.max(initial=0)) + 1, 3), np.uint8)
    hues = rng.permutation(len(ids)) / max(len(ids), 1)
    import matplotlib.colors as mcolors

    hsv = np.stack([hues, np.full(len(ids), 0.85), np.full(len(ids), 0.95)], -1)
    table[ids] = (mcolors.hsv_to_rgb(hsv) * 255).astype(np.uint8) if len(ids) else table[ids]
    return table[np.clip(label, 0, None)]


def show_frame(cloud: Cloud, *, title: str | None = None, axes=None, depth_range=None):
    """Draws depth, colour and labels of one cloud on three matplotlib axes.

    Returns the figure. NaN depth (no return) shows as white; labels are overlaid on
    a grey depth image so unlabelled context stays visible.
    """
    import matplotlib.pyplot as plt

    xyz = np.asarray(cloud.xyz)
    if xyz.ndim != 3:
        raise ValueError(f"show_frame takes one cloud (H, W, 3), got {xyz.shape}")
    depth = xyz[..., 2]
    valid = np.isfinite(depth)
    label = np.asarray(cloud.label)
    if axes is None:
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.9), constrained_layout=True)
    else:
        fig = axes[0].figure
    lo, hi = depth_range or (np.nanpercentile(depth, 1), np.nanpercentile(depth, 99)) \
        if valid.any() else (0.0, 1.0)
    cmap = plt.get_cmap("viridis_r").with_extremes(bad="white")
    im = axes[0].imshow(np.where(valid, depth, np.nan), cmap=cmap, vmin=lo, vmax=hi)
    fig.colorbar(im, ax=axes[0], fraction=0.046, pad=0.02, label="depth z (m)")
    axes[0].set_title(f"depth ({valid.mean():.0%} valid)")
    axes[1].imshow(np.asarray(cloud.rgb))
    axes[1].set_title("colour")
    grey = np.where(valid, (depth - lo) / max(hi - lo, 1e-6), 1.0)
    grey = np.repeat((1 - 0.6 * np.clip(grey, 0, 1))[..., None], 3, -1)
    overlay = np.where((label > 0)[..., None], label_colours(label) / 255.0, grey)
    axes[2].imshow(overlay)
    n = len(np.unique(label[label > 0]))
    axes[2].set_title(f"labels ({n} instance{'s' if n != 1 else ''})")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    return fig


def save_png(draw, path, *, dpi: int) -> Path:
    """Writes the figure ``draw()`` returns to ``path`` (PNG, atomically) and closes it."""
    import matplotlib.pyplot as plt

    from broccoli_jax.io.atomic import atomic_write

    path = Path(path)
    fig = draw()
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=dpi)
    plt.close(fig)
    return path


def save_frame_png(cloud: Cloud, path, *, title: str | None = None, dpi: int = 110) -> Path:
    """Writes ``show_frame``'s picture to ``path`` (PNG)."""
    return save_png(lambda: show_frame(cloud, title=title), path, dpi=dpi)
