"""Stage 2, synthetic broccoli fields: the embedded default data (see presets.py)."""

from broccoli_jax.synth.field import Field, make_field
from broccoli_jax.synth.presets import OUT_OF_RANGE, PRESETS, FieldPreset, get_preset
from broccoli_jax.synth.render import Renderer, camera_pose
from broccoli_jax.synth.sequence import (
    iter_sequence,
    render_sequence,
    scene_metadata,
    write_sequence,
)

__all__ = [
    "OUT_OF_RANGE", "PRESETS", "Field", "FieldPreset", "Renderer", "camera_pose", "get_preset",
    "iter_sequence",
    "make_field", "render_sequence", "scene_metadata", "write_sequence",
]
