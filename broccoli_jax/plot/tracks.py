"""Pictures of tracking: the map of tracked heads along the row (with the count), and
a frame with its tracks' boxes and ids."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["field_positions", "plot_track_map", "save_track_map_png", "show_tracks"]


def field_positions(rows: list[dict], *, frames: list[str]) -> dict[int, np.ndarray]:
    """{track id: f32[n, 2] (column, along-row position)} in pixels of travel.

    The field moves under the camera, so a head's along-row position is its box
    centre's row minus the field's travel so far: the sum over frames of the median
    velocity of the tracks reported in each frame (rows of ``tracks.jsonl`` plus
    their ``velocity``)."""
    order = {f: i for i, f in enumerate(frames)}
    per_frame: dict[int, list] = {}
    for r in rows:
        per_frame.setdefault(order[r["frame"]], []).append(r["velocity"][0])
    step = np.array([np.median(per_frame[i]) if i in per_frame else 0.0
                     for i in range(len(frames))])
    travel = np.concatenate([[0.0], np.cumsum(step)[:-1]])
    out: dict[int, list] = {}
    for r in rows:
        b = r["bbox"]
        out.setdefault(r["track_id"], []).append(
            (0.5 * (b[1] + b[3]), 0.5 * (b[0] + b[2]) - travel[order[r["frame"]]]))
    return {k: np.asarray(v, np.float32) for k, v in out.items()}


def plot_track_map(rows: list[dict], *, frames: list[str], min_frames: int = 1, ax=None,
                   title: str | None = None):
    """Every track's path in field coordinates, one dot and id at its mean position;
    the title gives the count of tracks reported on at least ``min_frames`` frames."""
    import matplotlib.pyplot as plt

    pos = {k: v for k, v in field_positions(rows, frames=frames).items() if len(v) >= min_frames}
    if ax is None:
        _, ax = plt.subplots(figsize=(4, 8))
    for k, p in sorted(pos.items()):
        ax.plot(p[:, 0], -p[:, 1], lw=0.8, alpha=0.5)
        m = p.mean(0)
        ax.scatter([m[0]], [-m[1]], s=40, color="tab:green", edgecolor="black", zorder=3)
        ax.annotate(str(k), (m[0], -m[1]), textcoords="offset points", xytext=(5, 3),
                    fontsize=7)
    ax.set(xlabel="image column (px)", ylabel="along the row (px of travel)",
           title=title or f"{len(pos)} heads tracked")
    ax.set_aspect("equal", adjustable="datalim")
    return ax.figure


def save_track_map_png(rows: list[dict], path, *, frames: list[str], min_frames: int = 1,
                       title: str | None = None) -> Path:
    """Writes ``plot_track_map`` to a PNG (atomically)."""
    import matplotlib.pyplot as plt

    from broccoli_jax.io.atomic import atomic_write

    fig = plot_track_map(rows, frames=frames, min_frames=min_frames, title=title)
    path = Path(path)
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def show_tracks(cloud, frame, *, ax=None, title: str | None = None):
    """A frame's depth with its reported tracks (``TrackFrame`` of that frame): solid
    boxes where a detection confirmed the track, dashed where the filter predicted."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 5))
    z = np.asarray(cloud.xyz)[..., 2]
    ax.imshow(z, cmap="gray_r")
    for k in np.flatnonzero(np.asarray(frame.reported)):
        r0, c0, r1, c1 = np.asarray(frame.box[k])
        conf = bool(frame.confirmed[k])
        colour = f"C{int(frame.id[k]) % 10}"
        ax.add_patch(Rectangle((c0, r0), c1 - c0, r1 - r0, fill=False, color=colour, lw=1.5,
                               ls="-" if conf else "--"))
        ax.text(c0, r0 - 3, str(int(frame.id[k])), color=colour, fontsize=8)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    return ax.figure
