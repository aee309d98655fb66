"""The test-only fields lie outside the training presets' ranges, each in what it names,
and are the training presets elsewhere."""

import dataclasses

import jax
import numpy as np
import pytest

from broccoli_jax.synth import OUT_OF_RANGE, PRESETS, get_preset, iter_sequence

_BASE = {"high": "uk1", "low": "uk1", "small": "uk1", "large": "uk1", "dense": "spain",
         "noisy": "uk1", "tilted": "uk1"}


def _span(field):
    values = [np.ravel(getattr(p, field)) for p in PRESETS.values()]
    return min(v.min() for v in values), max(v.max() for v in values)


@pytest.mark.parametrize("name", sorted(OUT_OF_RANGE))
def test_each_field_leaves_the_training_ranges_in_what_it_changes(name):
    field, base = get_preset(name), PRESETS[_BASE[name]]
    changed = [f.name for f in dataclasses.fields(field)
               if f.name != "name" and getattr(field, f.name) != getattr(base, f.name)]
    assert changed
    outside = []
    for f in changed:
        lo, hi = _span(f)
        mid = np.mean(getattr(field, f))
        outside.append(bool(mid < lo or mid > hi))
    # Every setting it changes (the middle of a range) lies beyond every training
    # preset's: the soil moves with the camera, the immature heads with the heads.
    assert all(outside), dict(zip(changed, outside, strict=True))


def test_the_camera_fields_see_the_soil_where_they_say():
    for name, shift in (("high", 0.12), ("low", -0.09)):
        far = []
        for preset in ("uk1", name):
            cloud = next(iter_sequence(jax.random.key(3), preset, frames=1))
            z = np.asarray(cloud.xyz)[..., 2]
            far.append(np.nanpercentile(z, 90))
        assert far[1] - far[0] == pytest.approx(shift, abs=0.02)


def test_unknown_names_list_both_sets():
    with pytest.raises(ValueError, match="for testing"):
        get_preset("mars")
