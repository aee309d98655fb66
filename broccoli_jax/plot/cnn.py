"""Pictures of the CNN: its broccoli probability and the uncertain band around the
heads' contours (thesis Fig. 4.8), and its learning curves."""

from __future__ import annotations

import numpy as np

__all__ = ["show_probability", "plot_learning_curves"]


def show_probability(prob, *, truth=None, uncertain=(0.25, 0.75), ax=None, title=None):
    """Broccoli probability f32[H, W] as a colour map, the 0.5 contour (the instance
    mask's edge) in white, the pixels with probability inside ``uncertain`` hatched in
    magenta, and the ground-truth heads' outline (bool[H, W] ``truth``) in cyan."""
    import matplotlib.pyplot as plt

    prob = np.asarray(prob, np.float32)
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    im = ax.imshow(prob, cmap="viridis", vmin=0.0, vmax=1.0, interpolation="nearest")
    band = (prob > uncertain[0]) & (prob < uncertain[1])
    ax.imshow(np.ma.masked_where(~band, band), cmap="spring", alpha=0.8,
              interpolation="nearest")
    ax.contour(prob, levels=[0.5], colors="white", linewidths=0.8)
    if truth is not None:
        ax.contour(np.asarray(truth).astype(float), levels=[0.5], colors="cyan",
                   linewidths=0.8, linestyles="dashed")
    ax.set_axis_off()
    ax.set_title(title or f"broccoli probability; magenta: {uncertain[0]} < p < "
                 f"{uncertain[1]} ({band.mean():.1%} of pixels)", fontsize=8)
    ax.figure.colorbar(im, ax=ax, fraction=0.04)
    return ax


def plot_learning_curves(histories: dict, *, ax=None):
    """Training and validation loss per epoch; ``histories`` {name: record["history"]}."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    for name, h in histories.items():
        epochs = np.arange(1, len(h["loss"]) + 1)
        line, = ax.plot(epochs, h["loss"], lw=1, label=f"{name} train")
        ax.plot(epochs, h["val_loss"], lw=1.5, ls="--", color=line.get_color(),
                label=f"{name} validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("weighted cross-entropy")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return ax
