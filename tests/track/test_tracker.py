"""Algorithm 5.1 end to end on the moving-domes scene (tests/track/conftest.py)."""

from __future__ import annotations

import chex
import jax
import numpy as np
import pytest

from broccoli_jax.evaluate.tracking import box_iou_np, frame_truth, tracking_summary
from broccoli_jax.track import (
    Measurements,
    TrackerConfig,
    run_sequence,
    stack_frames,
    tracker_init,
    tracker_step,
)
from broccoli_jax.track.tracker import data_region

CFG = TrackerConfig(capacity=6, particles=50)


@pytest.fixture(scope="module")
def tracked(moving_domes):
    obs, meas, labels, speed = moving_domes
    tracks, frames = run_sequence(jax.random.key(0), tracker_init(CFG), obs, meas, config=CFG)
    return jax.device_get(tracks), jax.device_get(frames), labels, speed


def test_one_track_per_head_with_stable_ids(tracked):
    _, fr, labels, _ = tracked
    truths = [frame_truth(lab) for lab in labels]
    ids_of_head = {}
    for f, t in enumerate(truths):
        rep = fr.reported[f]
        m = box_iou_np(fr.box[f][rep], t.boxes)
        for a, tid in enumerate(fr.id[f][rep]):
            if m.shape[1] and m[a].max() >= 0.5:
                ids_of_head.setdefault(int(t.ids[m[a].argmax()]), set()).add(int(tid))
    assert ids_of_head == {1: {0}, 2: {1}}  # each head keeps the one id it was born with
    s = tracking_summary(fr, truths, min_hits=CFG.min_hits)
    assert s["count"] == {"tracks": 2, "heads": 2, "error": 0.0}
    assert s["num_switches"] == 0 and s["idf1"] > 0.9


def test_missed_detections_are_bridged_by_the_filter(tracked):
    """The detector misses head 1 on frames 7 and 8: the filter still reports it there,
    on the head (IoU >= 0.5), unconfirmed."""
    _, fr, labels, _ = tracked
    for f in (7, 8):
        slot = int(np.nonzero(fr.id[f] == 0)[0][0])
        assert fr.reported[f, slot] and not fr.confirmed[f, slot]
        truth = frame_truth(labels[f])
        iou = box_iou_np(fr.box[f, slot][None], truth.boxes[truth.ids == 1])[0, 0]
        assert iou >= 0.5, (f, iou)


def test_false_positive_starts_a_tentative_track_that_dies(tracked):
    _, fr, _, _ = tracked
    assert 2 in fr.id[9] and fr.reported[9][fr.id[9] == 2].all()  # born, reported once
    assert 2 not in fr.id[10]  # deleted at its first miss (hits < min_hits)
    assert not (fr.id[10:] == 2).any()


def test_velocity_is_learned_and_tracks_leave_at_the_border(tracked):
    tracks, fr, _, speed = tracked
    # Started at 0 px/frame (the config's default); the associations teach the speed.
    assert abs(float(tracks.field_velocity[0]) - speed) < 2.0
    slot = int(np.nonzero(fr.id[11] == 1)[0][0])
    assert abs(fr.velocity[11, slot, 0] - speed) < 2.0
    # Head 1 leaves through the bottom: its track is gone by the last frame.
    assert 0 in fr.id[12] and 0 not in fr.id[-1]
    region = np.asarray(data_region(np.zeros((120, 96, 3), np.float32)))
    assert (fr.box[fr.alive][:, 2] <= region[2]).all()  # reported boxes stay on the data


@pytest.mark.slow
def test_scan_equals_stepping_and_compiles_once(moving_domes, tracked):
    obs, meas, _, _ = moving_domes
    _, fr_scan, _, _ = tracked
    chex.clear_trace_counter()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(key, tr, o, m):
        return tracker_step(key, tr, o, m, config=CFG)

    tracks = tracker_init(CFG)
    keys = jax.random.split(jax.random.key(0), obs.xyz.shape[0])
    outs = []
    for f in range(obs.xyz.shape[0]):
        tracks, out = step(keys[f], tracks, jax.tree.map(lambda x, f=f: x[f], obs),
                           jax.tree.map(lambda x, f=f: x[f], meas))
        np.testing.assert_array_equal(np.asarray(out.id), fr_scan.id[f])
        np.testing.assert_allclose(np.asarray(out.box), fr_scan.box[f], atol=1e-3)
        outs.append(jax.device_get(out))
    # The stepped frames, stacked, are the scan's frames, field by field.
    stacked = stack_frames(outs, device=False)
    for name in ("id", "reported", "confirmed", "score"):
        np.testing.assert_array_equal(getattr(stacked, name), getattr(fr_scan, name), err_msg=name)
    assert isinstance(stacked.box, np.ndarray) and stacked.box.shape == fr_scan.box.shape
    with pytest.raises(ValueError, match="at least one frame"):
        stack_frames([])


def test_randomness_only_from_the_key(moving_domes):
    obs, meas, _, _ = moving_domes
    a = run_sequence(jax.random.key(3), tracker_init(CFG), obs, meas, config=CFG)[1]
    b = run_sequence(jax.random.key(3), tracker_init(CFG), obs, meas, config=CFG)[1]
    c = run_sequence(jax.random.key(4), tracker_init(CFG), obs, meas, config=CFG)[1]
    np.testing.assert_array_equal(np.asarray(a.box), np.asarray(b.box))
    assert not np.array_equal(np.asarray(a.box), np.asarray(c.box))


def test_frames_without_detection_only_predict(moving_domes):
    """Detector on every second frame: misses are not counted in between, so no track
    dies for lack of detections, and the heads are still followed."""
    obs, meas, labels, _ = moving_domes
    every2 = np.arange(obs.xyz.shape[0]) % 2 == 0
    m2 = Measurements(box=meas.box, centroid=meas.centroid,
                      valid=np.asarray(meas.valid) & every2[:, None], detected=every2)
    tracks, fr = run_sequence(jax.random.key(0), tracker_init(CFG), obs, m2, config=CFG)
    fr = jax.device_get(fr)
    assert not fr.confirmed[~every2].any()
    assert set(fr.id[9][fr.reported[9]]) >= {0, 1}  # predicted through the odd frames
    truths = [frame_truth(lab) for lab in labels]
    assert tracking_summary(fr, truths, min_hits=CFG.min_hits)["recall"] > 0.7


@pytest.mark.slow
def test_capacity_bounds_births():
    """More detections than free slots: the table fills, nothing overflows."""
    import jax.numpy as jnp

    from broccoli_jax.geometry import normals
    from broccoli_jax.track import Observation
    from tests.track.conftest import dome_scene

    cfg = TrackerConfig(capacity=2, particles=8)
    xyz, _, boxes = dome_scene([(30, 20), (30, 70), (90, 20), (90, 70)])
    obs = Observation(xyz=jnp.asarray(xyz), normals=normals(xyz).normals)
    meas = Measurements(box=jnp.asarray(boxes), centroid=jnp.zeros((4, 3)),
                        valid=jnp.ones(4, bool), detected=jnp.asarray(True))
    tracks, out = tracker_step(jax.random.key(0), tracker_init(cfg), obs, meas, config=cfg)
    assert np.asarray(tracks.alive).all() and sorted(np.asarray(tracks.id)) == [0, 1]
    assert int(tracks.next_id) == 2


def test_report_score_reports_a_track_once_a_confident_detection_confirms_it(moving_domes):
    """``report_score``: dome 2 is detected at 0.55 until frame 10 and at 0.8 after, the
    false positive of frame 9 scores 0.6. At 0.7 dome 2's track is reported from frame 10
    on (frames 12 and 13 included, whose detections score 0.55 again), the false
    positive never; the tracks themselves (ids, alive, boxes) are those of the thesis's
    rule, and without scores every track counts as certain."""
    obs, meas, _, _ = moving_domes
    n = obs.xyz.shape[0]
    score = np.full((n, 4), 0.9, np.float32)
    score[:, 1] = np.where((np.arange(n) >= 10) & (np.arange(n) < 12), 0.8, 0.55)
    score[:, 3] = 0.6
    scored = meas.replace(score=score)
    run = {}
    for name, m, s in (("plain", meas, 0.0), ("scored 0", scored, 0.0), ("scored 0.7", scored, 0.7),
                       ("unscored 0.7", meas, 0.7)):
        cfg = CFG.replace(report_score=s)
        run[name] = jax.device_get(run_sequence(jax.random.key(0), tracker_init(cfg), obs, m,
                                                config=cfg)[1])
    for name in run:
        for leaf in ("id", "alive", "box", "confirmed"):
            np.testing.assert_array_equal(getattr(run[name], leaf), getattr(run["plain"], leaf))
    np.testing.assert_array_equal(run["scored 0"].reported, run["plain"].reported)
    np.testing.assert_array_equal(run["unscored 0.7"].reported, run["plain"].reported)
    fr, plain = run["scored 0.7"], run["plain"]

    def reported_ids(f, r=fr):
        return set(r.id[f][r.reported[f]].tolist())

    assert all(0 in reported_ids(f) for f in range(12))  # dome 1, always confident
    assert all(1 not in reported_ids(f) for f in range(10))  # dome 2 before 0.8
    assert all(1 in reported_ids(f) for f in range(10, 14))  # and after, at 0.55 too
    fp = plain.id[9][plain.confirmed[9] & ~np.isin(plain.id[9], [0, 1])]
    assert fp.size == 1 and plain.reported[9][plain.id[9] == fp[0]].all()
    assert not (fr.reported & (fr.id == fp[0])).any()
    with pytest.raises(ValueError, match="report_score"):
        TrackerConfig(report_score=1.5)


def test_config_round_trips_and_reads_the_old_chunk_field():
    cfg = TrackerConfig(capacity=4, particles=50, velocity=(3.0, 0.0), window_batch=200)
    assert TrackerConfig.from_dict(cfg.to_dict()) == cfg
    # Written before window_batch: a batch counted in tracks (older results JSON).
    old = {k: v for k, v in cfg.to_dict().items() if k != "window_batch"}
    assert TrackerConfig.from_dict({**old, "chunk": 3}).window_batch == 150
    assert TrackerConfig.from_dict({**old, "chunk": None}).window_batch is None
    with pytest.raises(ValueError, match="window_batch"):
        TrackerConfig(window_batch=0)
