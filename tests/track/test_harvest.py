"""Harvest grading over whole tracks, the field map, and the diameters the tracker
carries from the detections it associates."""

from __future__ import annotations

import csv
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from broccoli_jax.track import TrackerConfig, run_sequence, tracker_init
from broccoli_jax.track.harvest import grade, harvest_table, write_field_map_csv, yield_counts


@pytest.mark.parametrize("d, g", [(0.05, "immature"), (0.0999, "immature"),
                                  (0.10, "harvestable"), (0.15, "harvestable"),
                                  (0.1501, "oversized"), (float("nan"), "unknown")])
def test_grade_boundaries(d, g):
    assert grade(d) == g


def _rows():
    # track 1: three frames, one unsized; track 2: one frame (dropped by min_frames=2);
    # track 3: sized once as oversized.
    return [
        {"frame": "a", "track_id": 1, "centroid": [0.10, 0.20, 0.8], "diameter_m": 0.12},
        {"frame": "b", "track_id": 1, "centroid": [0.10, 0.05, 0.8], "diameter_m": None},
        {"frame": "c", "track_id": 1, "centroid": [0.12, -0.10, 0.8], "diameter_m": 0.09},
        {"frame": "b", "track_id": 2, "centroid": [0.0, 0.0, 0.8], "diameter_m": 0.11},
        {"frame": "b", "track_id": 3, "centroid": [-0.2, 0.3, 0.8], "diameter_m": 0.20},
        {"frame": "c", "track_id": 3, "centroid": [-0.2, 0.15, 0.8], "diameter_m": None},
    ]


def test_harvest_table_median_diameter_and_field_position(tmp_path):
    heads = harvest_table(_rows(), frames=["a", "b", "c"], travel_m=0.15)
    assert [h.track_id for h in heads] == [1, 3]
    h1, h3 = heads
    assert h1.frames == 3 and h1.sized == 2
    assert h1.diameter_m == pytest.approx(0.105) and h1.grade == "harvestable"
    # along the row = travel - y: 0 - 0.2, 0.15 - 0.05, 0.30 + 0.10 -> median 0.1
    assert h1.field_y_m == pytest.approx(0.10) and h1.field_x_m == pytest.approx(0.10)
    assert h3.grade == "oversized" and h3.field_y_m == pytest.approx(0.0, abs=1e-9)
    assert yield_counts(heads) == {"immature": 0, "harvestable": 1, "oversized": 1,
                                   "unknown": 0}
    path = write_field_map_csv(tmp_path / "map.csv", heads)
    back = list(csv.DictReader(path.open()))
    assert [int(r["track_id"]) for r in back] == [1, 3]
    assert float(back[0]["diameter_m"]) == pytest.approx(0.105)


def test_harvest_table_per_frame_travel_and_errors():
    heads = harvest_table(_rows(), frames=["a", "b", "c"], travel_m=[0.0, 1.0, 2.0],
                          min_frames=1)
    assert len(heads) == 3 and heads[1].field_y_m == pytest.approx(1.0)
    with pytest.raises(ValueError, match="3 frames"):
        harvest_table(_rows(), frames=["a", "b", "c"], travel_m=[0.0, 1.0])
    with pytest.raises(ValueError, match="'c'"):
        harvest_table(_rows(), frames=["a", "b"], travel_m=0.1)
    unsized = [dict(r, diameter_m=None) for r in _rows()]
    assert all(math.isnan(h.diameter_m) and h.grade == "unknown"
               for h in harvest_table(unsized, frames=["a", "b", "c"], travel_m=0.1))


@pytest.mark.slow
def test_tracker_carries_the_confirming_detections_diameter(moving_domes):
    obs, meas, _, speed = moving_domes
    diam = jnp.broadcast_to(jnp.array([0.11, 0.13, 0.0, 0.30]), meas.valid.shape)
    meas = meas.replace(diameter=diam)
    cfg = TrackerConfig(capacity=4, particles=32, velocity=(speed, 0.0), samples=8,
                        min_window_points=10)
    _, fr = run_sequence(jax.random.key(0), tracker_init(cfg), obs, meas, config=cfg)
    conf, d = np.asarray(fr.confirmed), np.asarray(fr.diameter)
    assert np.isnan(d[~conf]).all()
    assert np.isfinite(d[conf]).all() and conf.sum() > 10
    # dome 1 (0.11 m) is the first track, dome 2 (0.13 m) the second
    ids = np.asarray(fr.id)
    for tid, want in ((0, 0.11), (1, 0.13)):
        got = d[conf & (ids == tid)]
        assert len(got) and np.allclose(got, want)


def test_size_calibration_recovers_a_line_and_is_applied():
    rng = np.random.default_rng(0)
    true = rng.uniform(0.05, 0.17, 200)
    measured = (true - 0.02) / 1.1 + rng.normal(0, 0.002, 200)
    from broccoli_jax.track.harvest import fit_size_calibration

    scale, offset = fit_size_calibration(measured, true, fit_scale=True)
    assert scale == pytest.approx(1.1, rel=0.03) and offset == pytest.approx(0.02, abs=0.003)
    biased = true - 0.02 + rng.normal(0, 0.002, 200)
    biased[:10] = 0.01  # a few clipped segments do not move the median offset
    assert fit_size_calibration(biased, true) == (1.0, pytest.approx(0.02, abs=0.002))
    heads = harvest_table(_rows(), frames=["a", "b", "c"], travel_m=0.1,
                          calibration=(2.0, 0.01))
    assert heads[0].diameter_m == pytest.approx(2 * 0.105 + 0.01) and heads[0].grade == "oversized"
    with pytest.raises(ValueError, match="two distinct"):
        fit_size_calibration([0.1, 0.1], [0.1, 0.12], fit_scale=True)
    with pytest.raises(ValueError, match="one"):
        fit_size_calibration([np.nan], [0.1])


def test_field_position_undoes_the_sensor_tilt():
    """A point fixed in the field, seen by a pitched sensor from two places along the
    row, lands at one field position (camera frame as synth.camera_pose)."""
    from broccoli_jax.synth.render import camera_pose

    class _Pre:
        soil_depth, tilt_deg = 0.9, 6.0

    class _Field:
        preset, camera_y = _Pre, np.array([0.0, 0.25])

    world = np.array([0.05, 0.1, 0.12])
    rows = []
    for f in range(2):
        c, rot = camera_pose(_Field, f)
        cam = rot @ (world - c)
        rows.append({"frame": str(f), "track_id": 1, "centroid": cam.tolist(),
                     "diameter_m": 0.1})
    tilted = harvest_table(rows, frames=["0", "1"], travel_m=[0.0, 0.25], tilt_deg=6.0)[0]
    assert tilted.field_y_m == pytest.approx(0.1, abs=1e-6)
    flat = harvest_table(rows, frames=["0", "1"], travel_m=[0.0, 0.25])[0]
    assert abs(flat.field_y_m - 0.1) > 0.05  # ignoring the tilt misplaces it


def test_measurements_carry_the_size_asked_for_and_the_score():
    from types import SimpleNamespace

    from broccoli_jax.track import Measurements

    det = SimpleNamespace(bbox_px=np.zeros((2, 4), np.int32), centroid=np.zeros((2, 3)),
                          positive=np.array([True, False]),
                          diameter_bbox=np.array([0.11, 0.07]),
                          diameter_hull=np.array([0.09, 0.05]), score=np.array([0.8, 0.3]))
    np.testing.assert_allclose(Measurements.from_detections(det).diameter, [0.11, 0.07])
    np.testing.assert_allclose(Measurements.from_detections(det).score, [0.8, 0.3])
    np.testing.assert_allclose(Measurements.from_detections(det, size="hull").diameter,
                               [0.09, 0.05])
    with pytest.raises(ValueError, match="size must be one of"):
        Measurements.from_detections(det, size="sphere")


def _record(tid, x, y, frames=5, d=0.12):
    from broccoli_jax.track.harvest import HeadRecord

    return HeadRecord(track_id=tid, frames=frames, sized=frames, diameter_m=d, grade=grade(d),
                      field_x_m=x, field_y_m=y)


def test_merge_heads_joins_tracks_of_one_place_and_keeps_neighbours_apart():
    from broccoli_jax.track.harvest import merge_heads

    recs = [_record(1, 0.18, 1.00, frames=20, d=0.12),
            _record(2, 0.18, 1.34, frames=15),           # the next plant: 0.34 m on
            _record(3, 0.15, 1.04, frames=4, d=0.16),     # head 1 again, 5 cm off
            _record(4, -0.18, 1.02, frames=9),            # the other row
            _record(5, float("nan"), float("nan"), frames=30)]  # no position
    heads = merge_heads(recs)
    assert [h.track_id for h in heads] == [1, 2, 4, 5]
    h1 = heads[0]
    assert (h1.tracks, h1.frames, h1.sized) == (2, 24, 24)
    assert h1.diameter_m == pytest.approx(0.14) and h1.grade == "harvestable"
    assert (h1.field_x_m, h1.field_y_m) == (0.18, 1.00)  # the longest track's place
    assert all(h.tracks == 1 for h in heads[1:])
    assert merge_heads(recs, radius=0.0) == recs
    with pytest.raises(ValueError, match="radius"):
        merge_heads(recs, radius=-0.1)


def test_merge_heads_does_not_chain():
    """Three tracks 0.09 m apart in a line: the middle one (most frames) takes both
    neighbours at 0.1 m; with the first the longest, the third stays on its own."""
    from broccoli_jax.track.harvest import merge_heads

    line = [_record(1, 0.0, 0.00, frames=10), _record(2, 0.0, 0.09, frames=5),
            _record(3, 0.0, 0.18, frames=3)]
    assert [h.track_id for h in merge_heads(line)] == [1, 3]
    middle = [_record(1, 0.0, 0.00, frames=3), _record(2, 0.0, 0.09, frames=10),
              _record(3, 0.0, 0.18, frames=5)]
    assert [(h.track_id, h.tracks) for h in merge_heads(middle)] == [(2, 3)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.5, 0.5), st.floats(0.0, 3.0), st.integers(1, 40)),
                min_size=0, max_size=25),
       st.floats(0.0, 0.3))
def test_merge_heads_properties(tracks, radius):
    """Every track is in exactly one head; heads are at least ``radius`` apart (their
    kept places); and a track lies within ``radius`` of the head it joined, which
    ``merge_heads`` does not report: checked by redoing the assignment."""
    from broccoli_jax.track.harvest import merge_heads

    recs = [_record(i, x, y, frames=n) for i, (x, y, n) in enumerate(tracks)]
    heads = merge_heads(recs, radius=radius)
    assert sum(h.tracks for h in heads) == len(recs)
    assert sum(h.frames for h in heads) == sum(r.frames for r in recs)
    pos = np.array([(h.field_x_m, h.field_y_m) for h in heads]).reshape(-1, 2)
    gaps = np.hypot(*(pos[:, None] - pos[None]).transpose(2, 0, 1))
    np.fill_diagonal(gaps, np.inf)
    assert (gaps >= radius).all()
    for r in recs:  # a track that is not a head's own lies within radius of some head
        if r.track_id not in {h.track_id for h in heads}:
            assert np.hypot(pos[:, 0] - r.field_x_m, pos[:, 1] - r.field_y_m).min() < radius


def test_field_heads_count_from_a_tracker_output():
    """``tracking_summary``'s field count: two tracks on one head (one of them a re-born
    id after a gap), one on another head 0.3 m on, with the sensor moving 0.05 m a
    frame; the tracks count 3, the field map 2."""
    from types import SimpleNamespace

    from broccoli_jax.evaluate.tracking import FrameTruth, field_heads, tracking_summary

    frames_n, slots = 8, 3
    travel = 0.05 * np.arange(frames_n)
    reported = np.zeros((frames_n, slots), bool)
    ids = np.zeros((frames_n, slots), np.int32)
    cen = np.full((frames_n, slots, 3), np.nan, np.float32)
    box = np.zeros((frames_n, slots, 4), np.float32)
    for f in range(frames_n):
        for s, (tid, field_y, alive) in enumerate(((0, 1.0, f < 3), (1, 1.0, f >= 5),
                                                   (2, 1.3, True))):
            reported[f, s], ids[f, s] = alive, tid
            cen[f, s] = (0.1, travel[f] - field_y, 0.8)  # along the row = travel - y
    fr = SimpleNamespace(reported=reported, id=ids, centroid=cen, box=box,
                         diameter=np.full((frames_n, slots), 0.12, np.float32))
    heads = field_heads(fr, [0, 1, 2], travel_m=travel)
    assert [(h.track_id, h.tracks) for h in heads] == [(0, 2), (2, 1)]
    for h in heads:
        assert h.field_y_m == pytest.approx(1.3 if h.track_id == 2 else 1.0, abs=1e-6)
    truth = FrameTruth(ids=np.array([7, 8]), boxes=np.zeros((2, 4), np.float32),
                       counted=np.array([True, True]))
    s = tracking_summary(fr, [truth] * frames_n, min_hits=2, travel_m=travel)
    assert s["count"] == {"tracks": 3, "heads": 2, "error": 0.5}
    assert s["field_count"] == {"heads_in_map": 2, "heads": 2, "error": 0.0}
    assert "field_count" not in tracking_summary(fr, [truth] * frames_n, min_hits=2)


def test_the_arrays_and_the_rows_give_the_same_field_map():
    """``ReportedTracks.from_frames`` (the tracker's arrays) and ``from_rows`` (the
    rows ``tracks.jsonl`` holds) feed the grading and the map the same values."""
    import types

    from broccoli_jax.plot.tracks import field_positions
    from broccoli_jax.track.harvest import ReportedTracks

    rng = np.random.default_rng(4)
    f_, t_ = 6, 3
    fr = types.SimpleNamespace(
        reported=rng.random((f_, t_)) < 0.7, id=np.tile(np.arange(t_), (f_, 1)) + 5,
        centroid=rng.normal(size=(f_, t_, 3)), diameter=rng.uniform(0.08, 0.16, (f_, t_)),
        box=np.sort(rng.uniform(0, 100, (f_, t_, 4)), -1), velocity=rng.normal(size=(f_, t_, 2)))
    fr.centroid[1, 0, 2] = np.nan
    fr.diameter[2, 1] = np.nan
    names = [str(i) for i in range(f_)]
    rows = [{"frame": names[f], "track_id": int(fr.id[f, s]),
             "centroid": [None if not np.isfinite(v) else float(v) for v in fr.centroid[f, s]],
             "diameter_m": None if not np.isfinite(fr.diameter[f, s]) else float(fr.diameter[f, s]),
             "bbox": fr.box[f, s].tolist(), "velocity": fr.velocity[f, s].tolist()}
            for f in range(f_) for s in np.flatnonzero(fr.reported[f])]
    arrays = ReportedTracks.from_frames(fr)
    assert harvest_table(arrays, frames=names, travel_m=0.2, min_frames=1) == harvest_table(
        rows, frames=names, travel_m=0.2, min_frames=1)
    a, b = field_positions(arrays, frames=names), field_positions(rows, frames=names)
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    only = ReportedTracks.from_frames(fr, track_ids=[6])
    assert set(only.track_id) == {6}


def test_heads_keep_their_first_and_last_frames_and_stamps():
    from broccoli_jax.track.harvest import merge_heads

    heads = harvest_table(_rows(), frames=["a", "b", "c"], travel_m=0.15, min_frames=1,
                          stamps_ns=[100, 200, 300])
    by_id = {h.track_id: h for h in heads}
    rows = _rows()
    for tid, h in by_id.items():
        seen = sorted("abc".index(r["frame"]) for r in rows if r["track_id"] == tid)
        assert (h.first_frame, h.last_frame) == ("abc"[seen[0]], "abc"[seen[-1]])
        assert (h.first_stamp_ns, h.last_stamp_ns) == (100 * (seen[0] + 1), 100 * (seen[-1] + 1))
    plain = harvest_table(_rows(), frames=["a", "b", "c"], travel_m=0.15, min_frames=1)
    assert all(h.first_stamp_ns is None for h in plain)
    with pytest.raises(ValueError, match="stamps_ns has 2 entries for 3 frames"):
        harvest_table(_rows(), frames=["a", "b", "c"], travel_m=0.15, stamps_ns=[1, 2])
    # A merged head spans its tracks' frames.
    a = _record(1, 0.1, 1.0, frames=5)
    a = dataclasses.replace(a, first_frame="f3", last_frame="f7", first_stamp_ns=3, last_stamp_ns=7)
    b = dataclasses.replace(_record(2, 0.1, 1.02, frames=2), first_frame="f1", last_frame="f9",
                            first_stamp_ns=1, last_stamp_ns=9)
    (m,) = merge_heads([a, b])
    assert (m.first_frame, m.last_frame, m.first_stamp_ns, m.last_stamp_ns) == ("f1", "f9", 1, 9)
