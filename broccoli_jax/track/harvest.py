"""Harvest grading and the field map (past the thesis; its chapter 6 asks for size
and yield): each tracked head's diameter over its whole track, its grade, and its
place along the row in field coordinates.

Works on the tracker's output as arrays (``ReportedTracks``: every reported track of
every frame, from a stacked ``TrackFrame``), numpy, after tracking; the rows of
``tracks.jsonl`` convert to the same arrays.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["GRADES", "HARVEST_RANGE", "MERGE_RADIUS", "grade", "HeadRecord", "ReportedTracks",
           "harvest_table",
           "merge_heads", "yield_counts", "fit_size_calibration", "write_field_map_csv"]

GRADES = ("immature", "harvestable", "oversized")
HARVEST_RANGE = (0.10, 0.15)  # metres: the harvestable diameter (Blok 2020, thesis §1)
# metres: two heads' centres are at least the sum of their radii apart, and a head smaller
# than the harvestable 0.10 m is one a count may merge with its neighbour (``merge_heads``)
MERGE_RADIUS = 0.10


@dataclasses.dataclass(frozen=True)
class ReportedTracks:
    """Every (frame, track) the tracker reported, as flat arrays (N rows).

    Attributes:
      frame: i64[N] frame index; track_id: i64[N].
      centroid: f64[N, 3] sensor frame, metres (NaN unknown).
      diameter: f64[N] metres (NaN unknown).
      box: f64[N, 4] (row0, col0, row1, col1) px; velocity: f64[N, 2] px/frame.
    """

    frame: np.ndarray
    track_id: np.ndarray
    centroid: np.ndarray
    diameter: np.ndarray
    box: np.ndarray
    velocity: np.ndarray

    @classmethod
    def from_frames(cls, frames, *, track_ids=None) -> ReportedTracks:
        """From a TrackFrame with [F, T, ...] leaves: its reported slots (of the tracks
        ``track_ids`` only, when given), in frame then slot order."""
        reported, ids = np.asarray(frames.reported), np.asarray(frames.id)
        if track_ids is not None:
            reported = reported & np.isin(ids, np.asarray(sorted(track_ids), np.int64))
        f, s = np.nonzero(reported)

        def leaf(name, width):  # NaN where the frames do not carry it
            v = getattr(frames, name, None)
            return (np.full((len(f), width), np.nan) if v is None
                    else np.asarray(v, np.float64)[f, s].reshape(len(f), width))

        return cls(frame=f.astype(np.int64), track_id=ids[f, s].astype(np.int64),
                   centroid=leaf("centroid", 3), diameter=leaf("diameter", 1)[:, 0],
                   box=leaf("box", 4), velocity=leaf("velocity", 2))

    @classmethod
    def from_rows(cls, rows: Sequence[dict], *, frames: Sequence[str]) -> ReportedTracks:
        """From ``tracks.jsonl`` rows (``frame`` names in ``frames``; ``centroid``,
        ``diameter_m``, ``bbox`` and ``velocity`` where given, None for unknown)."""
        order = {f: i for i, f in enumerate(frames)}
        for r in rows:
            if r["frame"] not in order:
                raise ValueError(f"row for frame {r['frame']!r}, which is not in frames")

        def col(key, width):
            return np.array([[np.nan] * width if r.get(key) is None else
                             [np.nan if v is None else v for v in r[key]] for r in rows],
                            np.float64).reshape(len(rows), width)

        return cls(frame=np.array([order[r["frame"]] for r in rows], np.int64),
                   track_id=np.array([int(r["track_id"]) for r in rows], np.int64),
                   centroid=col("centroid", 3),
                   diameter=np.array([np.nan if r.get("diameter_m") is None
                                      else r["diameter_m"] for r in rows], np.float64),
                   box=col("bbox", 4), velocity=col("velocity", 2))


def _reported(tracks, frames) -> ReportedTracks:
    """ReportedTracks of a ReportedTracks, a stacked TrackFrame or tracks.jsonl rows."""
    if isinstance(tracks, ReportedTracks):
        return tracks
    if hasattr(tracks, "reported"):
        return ReportedTracks.from_frames(tracks)
    return ReportedTracks.from_rows(list(tracks), frames=frames)


def grade(diameter_m: float, *, harvest: tuple[float, float] = HARVEST_RANGE) -> str:
    """'immature' below harvest[0], 'oversized' above harvest[1], else 'harvestable';
    'unknown' for a NaN diameter."""
    if not np.isfinite(diameter_m):
        return "unknown"
    lo, hi = harvest
    return GRADES[0] if diameter_m < lo else GRADES[2] if diameter_m > hi else GRADES[1]


@dataclasses.dataclass(frozen=True)
class HeadRecord:
    """One tracked head.

    Attributes:
      track_id: the tracker's id.
      frames: frames on which the track was reported; sized: of them, frames with a
        detection diameter.
      diameter_m: median of those diameters (NaN if none); grade: from it.
      field_x_m: across the row (the sensor's x), field_y_m: along the row (the
        travel), metres; medians over the track's frames.
      tracks: how many tracks this head stands for (``merge_heads``; 1 for one track,
        whose id ``track_id`` is).
      first_frame, last_frame: the names of the first and last frames it was reported
        on; first_stamp_ns, last_stamp_ns: their stamps (ns) when the frames have them
        (a ROS bag), else None.
    """

    track_id: int
    frames: int
    sized: int
    diameter_m: float
    grade: str
    field_x_m: float
    field_y_m: float
    tracks: int = 1
    first_frame: str = ""
    last_frame: str = ""
    first_stamp_ns: int | None = None
    last_stamp_ns: int | None = None


def fit_size_calibration(measured, true, *, fit_scale: bool = False) -> tuple[float, float]:
    """(scale, offset), metres, such that true ~ scale * measured + offset.

    A detection sees the top of a head, cut by leaves and by the segmentation's edges,
    so measured diameters are biased; fit this on a field with known sizes (for
    example a synthetic development field) and pass it to ``harvest_table``.

    By default only the offset is fitted, as the median of true - measured (robust to
    the odd merged or clipped segment). ``fit_scale`` fits the least-squares line
    instead; with noisy measurements of a narrow range of sizes its slope shrinks
    toward 0 (regression dilution) and pulls every grade toward the mean size.
    """
    m, t = np.asarray(measured, np.float64).ravel(), np.asarray(true, np.float64).ravel()
    ok = np.isfinite(m) & np.isfinite(t)
    if not fit_scale:
        if not ok.any():
            raise ValueError("a size calibration needs at least one (measured, true) pair")
        return 1.0, float(np.median(t[ok] - m[ok]))
    if ok.sum() < 2 or np.ptp(m[ok]) == 0:
        raise ValueError(f"a size calibration needs at least two distinct measured sizes, "
                         f"got {int(ok.sum())} pairs")
    scale, offset = np.polyfit(m[ok], t[ok], 1)
    return float(scale), float(offset)


def harvest_table(tracks, *, frames: Sequence, travel_m,
                  min_frames: int = 2, harvest: tuple[float, float] = HARVEST_RANGE,
                  calibration: tuple[float, float] = (1.0, 0.0),
                  tilt_deg: float = 0.0, stamps_ns: Sequence[int] | None = None
                  ) -> list[HeadRecord]:
    """Every track reported on at least ``min_frames`` frames, graded and placed.

    Args:
      tracks: ``ReportedTracks`` (``ReportedTracks.from_frames`` of the tracker's
        output), a stacked TrackFrame, or ``tracks.jsonl`` rows.
      frames: the frames in time order (their names, for rows).
      travel_m: the sensor's travel along the row at each frame, metres (f[len(frames)]),
        or one float, the travel per frame. The sensor looks down with image y
        against the travel (the synthetic fields' and the thesis's rig), so a point's
        position along the row is travel - y (travel - (y cos t + z sin t) for a
        sensor pitched by ``tilt_deg`` = t about its x axis, as ``synth.camera_pose``).
      calibration: (scale, offset) applied to the track's median diameter before
        grading (``fit_size_calibration``); the default leaves it as measured.
      stamps_ns: the frames' stamps (ns), for each head's first and last.
    """
    t = _reported(tracks, frames)
    if stamps_ns is not None and len(stamps_ns) != len(frames):
        raise ValueError(f"stamps_ns has {len(stamps_ns)} entries for {len(frames)} frames")
    travel = np.asarray(travel_m, np.float64)
    travel = travel * np.arange(len(frames)) if travel.ndim == 0 else travel
    if len(travel) != len(frames):
        raise ValueError(f"travel_m has {len(travel)} entries for {len(frames)} frames")
    ct, st = np.cos(np.deg2rad(tilt_deg)), np.sin(np.deg2rad(tilt_deg))
    out = []
    for tid in np.unique(t.track_id):
        rows = np.flatnonzero(t.track_id == tid)
        if len(rows) < min_frames:
            continue
        d = t.diameter[rows]
        d = d[np.isfinite(d)]
        c = t.centroid[rows]
        known = np.isfinite(c).all(-1)
        xy = np.stack([c[known, 0], travel[t.frame[rows][known]]
                       - (c[known, 1] * ct + c[known, 2] * st)], -1)
        dm = (calibration[0] * float(np.median(d)) + calibration[1]) if len(d) else float("nan")
        fx, fy = (np.median(xy, 0) if len(xy) else (np.nan, np.nan))
        first, last = int(t.frame[rows].min()), int(t.frame[rows].max())
        out.append(HeadRecord(track_id=int(tid), frames=len(rows), sized=len(d), diameter_m=dm,
                              grade=grade(dm, harvest=harvest), field_x_m=float(fx),
                              field_y_m=float(fy), first_frame=str(frames[first]),
                              last_frame=str(frames[last]),
                              first_stamp_ns=None if stamps_ns is None else int(stamps_ns[first]),
                              last_stamp_ns=None if stamps_ns is None else int(stamps_ns[last])))
    return out


def merge_heads(records: Sequence[HeadRecord], *, radius: float = MERGE_RADIUS,
                harvest: tuple[float, float] = HARVEST_RANGE) -> list[HeadRecord]:
    """One record per head in the field: tracks whose field positions lie within
    ``radius`` metres of each other are taken for the same head (past the thesis).

    The tracker starts a new id for a head it lost for longer than O_top, and for a
    second segment of a head it already tracks (a head split by a leaf). Both land at
    the head's place in the field, which the tracks' medians put within 1-2 cm of the
    true centre on the synthetic fields, while two heads' centres are at least the sum
    of their radii apart. Their frames may overlap: two tracks at one place at one time
    are one head seen twice.

    Greedy, without chaining: the tracks seen on most frames come first, and each
    other track joins the first kept head within ``radius`` of it, else becomes a head.
    A merged head keeps the position and id of its first track, the frame counts
    summed, and the median of its tracks' diameters (regraded). Tracks without a field
    position (no finite centroid) stay heads of their own. ``radius`` 0 merges nothing.

    Args:
      records: ``harvest_table``'s records.
    Returns:
      the heads, in the order of ``records``' first track of each.
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0 metres, got {radius}")
    order = sorted(range(len(records)), key=lambda i: (-records[i].frames, i))
    members: dict[int, list[int]] = {}  # each head's first track (in ``order``) -> its tracks
    for i in order:
        r = records[i]
        home = next((s for s in members
                     if np.hypot(records[s].field_x_m - r.field_x_m,
                                 records[s].field_y_m - r.field_y_m) < radius), i)
        members.setdefault(home, []).append(i)
    out = []
    for s in sorted(members, key=lambda i: min(members[i])):
        group = [records[i] for i in members[s]]
        d = np.array([g.diameter_m for g in group], float)
        d = d[np.isfinite(d)]
        dm = float(np.median(d)) if len(d) else float("nan")
        # The frames' stamps order them where they exist, else their names (zero-padded).
        first = min(group, key=lambda g: (g.first_stamp_ns or 0, g.first_frame))
        last = max(group, key=lambda g: (g.last_stamp_ns or 0, g.last_frame))
        out.append(dataclasses.replace(
            records[s], frames=sum(g.frames for g in group), sized=sum(g.sized for g in group),
            diameter_m=dm, grade=grade(dm, harvest=harvest),
            tracks=sum(g.tracks for g in group), first_frame=first.first_frame,
            first_stamp_ns=first.first_stamp_ns, last_frame=last.last_frame,
            last_stamp_ns=last.last_stamp_ns))
    return out


def yield_counts(records: Sequence[HeadRecord]) -> dict[str, int]:
    """Heads per grade (and 'unknown' for heads never sized)."""
    counts = {g: 0 for g in (*GRADES, "unknown")}
    for r in records:
        counts[r.grade] += 1
    return counts


def write_field_map_csv(path, records: Sequence[HeadRecord]) -> Path:
    """Writes the records as CSV (one head per line, metres), atomically."""
    from broccoli_jax.io.atomic import atomic_write

    buf = io.StringIO()
    fields = [f.name for f in dataclasses.fields(HeadRecord)]
    w = csv.DictWriter(buf, fieldnames=fields)
    w.writeheader()
    for r in records:
        d = dataclasses.asdict(r)
        w.writerow({k: (round(v, 4) if isinstance(v, float) else v) for k, v in d.items()})
    path = Path(path)
    with atomic_write(path) as f:
        f.write(buf.getvalue().encode())
    return path
