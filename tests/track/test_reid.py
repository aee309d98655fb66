"""Re-identification after a long occlusion: the lost track is revived with its id."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from broccoli_jax.evaluate.tracking import box_iou_np, frame_truth
from broccoli_jax.track import TrackerConfig, run_sequence, tracker_init
from tests.track.conftest import domes_sequence

OCCLUDED = range(4, 9)  # frames on which dome 1 is hidden: more than O_top + 1 misses


@pytest.fixture(scope="module")
def occluded_domes():
    obs, meas, labels, speed = domes_sequence(16)
    xyz, nrm = np.array(obs.xyz), np.array(obs.normals)
    valid = np.array(meas.valid)
    for f in OCCLUDED:
        hide = labels[f] == 1
        xyz[f][hide], nrm[f][hide] = np.nan, np.nan
        valid[f, 0] = False
    obs = obs.replace(xyz=jnp.asarray(xyz), normals=jnp.asarray(nrm))
    return obs, meas.replace(valid=jnp.asarray(valid)), labels, speed


def _dome1_ids(frames, labels, span):
    """Ids of the reported tracks on dome 1 (IoU >= 0.5) over frames ``span``."""
    ids = set()
    for f in span:
        t = frame_truth(labels[f])
        if 1 not in t.ids:
            continue
        gt = t.boxes[list(t.ids).index(1)]
        rep = np.flatnonzero(np.asarray(frames.reported[f]))
        for k in rep:
            if box_iou_np(np.asarray(frames.box[f, k]), gt)[0, 0] >= 0.5:
                ids.add(int(frames.id[f, k]))
    return ids


def _run(occluded_domes, **changes):
    obs, meas, labels, speed = occluded_domes
    cfg = TrackerConfig(capacity=6, particles=32, velocity=(speed, 0.0), samples=8,
                        min_window_points=10, **changes)
    tracks, fr = run_sequence(jax.random.key(0), tracker_init(cfg), obs, meas, config=cfg)
    before = _dome1_ids(fr, labels, range(0, OCCLUDED.start))
    after = _dome1_ids(fr, labels, range(OCCLUDED.stop, 12))
    return before, after, int(tracks.next_id), fr


@pytest.mark.slow
def test_without_reid_the_head_gets_a_new_id(occluded_domes):
    before, after, _, _ = _run(occluded_domes)
    assert len(before) == 1 and len(after) == 1 and before != after


def test_reid_revives_the_lost_track(occluded_domes):
    b0, a0, n0, _ = _run(occluded_domes)
    before, after, n, fr = _run(occluded_domes, reid_frames=10)
    assert before == after and len(before) == 1
    assert n == n0 - 1  # one identity fewer handed out
    # while lost, the id is reported on no box
    k = next(iter(before))
    hidden = [f for f in OCCLUDED if f >= OCCLUDED.start + 3]
    assert not any(((np.asarray(fr.id[f]) == k) & np.asarray(fr.reported[f])).any()
                   for f in hidden)


@pytest.mark.slow
def test_reid_needs_the_appearance_and_the_time_window(occluded_domes):
    b0, a0, _, _ = _run(occluded_domes)
    # an appearance bar no window passes: a new id, as without re-identification
    before, after, _, _ = _run(occluded_domes, reid_frames=10, reid_max_chi2=-1.0)
    assert before != after
    # lost for longer than reid_frames: forgotten
    before, after, _, _ = _run(occluded_domes, reid_frames=1)
    assert before != after
