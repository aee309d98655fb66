"""Conventions of the public API (after dm_pix's api_test)."""

from __future__ import annotations

import inspect

import jax
import numpy as np

import broccoli_jax
from broccoli_jax import Cloud


def test_all_names_exist():
    for name in broccoli_jax.__all__:
        assert hasattr(broccoli_jax, name), name
    assert len(set(broccoli_jax.__all__)) == len(broccoli_jax.__all__)


def test_randomness_comes_first_as_key_and_options_are_keyword_only():
    from broccoli_jax import synth

    for fn in (synth.make_field, synth.iter_sequence, synth.render_sequence):
        params = list(inspect.signature(fn).parameters.values())
        assert params[0].name == "key", fn
        for p in params[2:]:
            assert p.kind is p.KEYWORD_ONLY, (fn, p.name)
    from broccoli_jax import cnn

    for fn in (cnn.augment, cnn.train_cnn):
        params = list(inspect.signature(fn).parameters.values())
        assert params[0].name == "key", fn
        assert all(p.kind is p.KEYWORD_ONLY for p in params if p.default is not p.empty), fn
    from broccoli_jax import track
    from broccoli_jax.classify.mlp import fit_mlp
    from broccoli_jax.track.learn import fit_tracker, sequence_loss

    for fn in (track.tracker_step, track.run_sequence, track.track_frames, track.OnlineTracker,
               track.propagate,
               track.systematic_resample, sequence_loss, fit_tracker, fit_mlp):
        params = list(inspect.signature(fn).parameters.values())
        assert params[0].name == "key", fn
        assert all(p.kind is p.KEYWORD_ONLY for p in params if p.default is not p.empty), fn
    for fn in (broccoli_jax.cloud_from_depth,):
        params = list(inspect.signature(fn).parameters.values())
        assert all(p.kind is p.KEYWORD_ONLY for p in params[2:]), fn


def test_cloud_is_a_pytree():
    c = Cloud.from_xyz(np.zeros((2, 3, 4, 3)))
    leaves = jax.tree_util.tree_leaves(c)
    assert len(leaves) == 3
    doubled = jax.tree_util.tree_map(lambda a: a * 2, c)
    assert isinstance(doubled, Cloud) and doubled.shape == (3, 4)
    valid = jax.vmap(lambda cl: cl.valid)(c)
    assert valid.shape == (2, 3, 4)


def test_kernel_options_are_keyword_only():
    from broccoli_jax.describe import vfh, vfh_points
    from broccoli_jax.geometry import normals, quadratic_filter
    from broccoli_jax.segment import cluster, label_components, organized_edges, segment_table
    from broccoli_jax.track import particle_weights, window_features

    data_args = {normals: 1, organized_edges: 2, vfh: 3, cluster: 4, label_components: 3,
                 segment_table: 2, quadratic_filter: 4, vfh_points: 3, particle_weights: 4,
                 window_features: 3}
    for fn, n_data in data_args.items():
        params = list(inspect.signature(fn).parameters.values())
        assert all(p.kind is p.POSITIONAL_OR_KEYWORD for p in params[:n_data]), fn
        assert all(p.kind is p.KEYWORD_ONLY for p in params[n_data:]), fn


def test_state_types_print_their_shapes_not_their_values():
    import numpy as np

    import broccoli_jax as bj
    from broccoli_jax.track import Measurements, TrackerConfig, tracker_init

    cloud = bj.Cloud.from_xyz(np.zeros((424, 512, 3), np.float32))
    assert repr(cloud) == "Cloud(xyz=f4[424, 512, 3], rgb=u1[424, 512, 3], label=i4[424, 512])"
    tracks = repr(tracker_init(TrackerConfig(capacity=4, particles=10)))
    assert tracks.startswith("Tracks(particles=f4[4, 10, 6], weights=f4[4, 10]")
    assert len(tracks) < 400
    assert repr(Measurements.empty(8)).startswith("Measurements(box=f4[8, 4]")
