"""Pictures of tracking: the map of tracked heads along the row (with the count), and
a frame with its tracks' boxes and ids."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["field_positions", "plot_track_map", "save_track_map_png", "show_tracks"]


def field_positions(tracks, *, frames: list) -> dict[int, np.ndarray]:
    """{track id: f32[n, 2] (column, along-row position)} in pixels of travel.

    The field moves under the camera, so a head's along-row position is its box
    centre's row minus the field's travel so far: the sum over frames of the median
    velocity of the tracks reported in each frame. ``tracks``: ``ReportedTracks``, a
    stacked TrackFrame, or ``tracks.jsonl`` rows (with ``bbox`` and ``velocity``)."""
    from broccoli_jax.track.harvest import _reported

    t = _reported(tracks, frames)
    step = np.array([np.median(t.velocity[t.frame == i, 0]) if (t.frame == i).any() else 0.0
                     for i in range(len(frames))])
    travel = np.concatenate([[0.0], np.cumsum(step)[:-1]])
    col = 0.5 * (t.box[:, 1] + t.box[:, 3])
    along = 0.5 * (t.box[:, 0] + t.box[:, 2]) - travel[t.frame]
    return {int(k): np.stack([col[t.track_id == k], along[t.track_id == k]], -1
                             ).astype(np.float32) for k in np.unique(t.track_id)}


def plot_track_map(tracks, *, frames: list, min_frames: int = 1, ax=None,
                   title: str | None = None):
    """Every track's path in field coordinates, one dot and id at its mean position;
    the title gives the count of tracks reported on at least ``min_frames`` frames."""
    import matplotlib.pyplot as plt

    pos = {k: v for k, v in field_positions(tracks, frames=frames).items() if len(v) >= min_frames}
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


def save_track_map_png(tracks, path, *, frames: list, min_frames: int = 1,
                       title: str | None = None) -> Path:
    """Writes ``plot_track_map`` to a PNG (atomically)."""
    import matplotlib.pyplot as plt

    from broccoli_jax.io.atomic import atomic_write

    fig = plot_track_map(tracks, frames=frames, min_frames=min_frames, title=title)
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
