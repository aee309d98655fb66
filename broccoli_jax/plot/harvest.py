"""The field map: every tracked head along the row, coloured by grade, with the yield
count per grade."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from broccoli_jax.track.harvest import GRADES, yield_counts

__all__ = ["plot_field_map", "save_field_map_png"]

COLOURS = {"immature": "tab:olive", "harvestable": "tab:green", "oversized": "tab:red",
           "unknown": "lightgray"}


def plot_field_map(records, *, ax=None, title: str | None = None):
    """Heads at (across, along the row) metres; marker area ~ diameter^2, colour =
    grade; the legend gives the count per grade."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(3.5, 8))
    counts = yield_counts(records)
    for g in (*GRADES, "unknown"):
        rs = [r for r in records if r.grade == g and np.isfinite(r.field_y_m)]
        if not rs and g == "unknown":
            continue
        d = np.array([r.diameter_m if np.isfinite(r.diameter_m) else 0.05 for r in rs])
        ax.scatter([r.field_x_m for r in rs], [r.field_y_m for r in rs], s=(d * 100) ** 2 * 0.8,
                   color=COLOURS[g], edgecolor="black", lw=0.5, label=f"{g}: {counts[g]}")
        for r in rs:
            ax.annotate(str(r.track_id), (r.field_x_m, r.field_y_m), fontsize=6,
                        xytext=(6, -2), textcoords="offset points")
    ax.set(xlabel="across the row (m)", ylabel="along the row (m)",
           title=title or f"{len(records)} heads")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="upper right", markerscale=0.5)
    return ax.figure


def save_field_map_png(records, path, *, title: str | None = None) -> Path:
    """Writes ``plot_field_map`` to a PNG (atomically)."""
    import matplotlib.pyplot as plt

    from broccoli_jax.io.atomic import atomic_write

    fig = plot_field_map(records, title=title)
    path = Path(path)
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
