"""Whole synthetic sequences: render them, stack them, write them to a folder."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from broccoli_jax.synth.field import Field, make_field
from broccoli_jax.synth.presets import FieldPreset, get_preset
from broccoli_jax.synth.render import Renderer
from broccoli_jax.types import Cloud

__all__ = ["iter_sequence", "render_sequence", "scene_metadata", "write_sequence"]

SCENE_FILE = "scene.json"


def _preset(preset) -> FieldPreset:
    return get_preset(preset) if isinstance(preset, str) else preset


def iter_sequence(key, preset, *, frames: int | None = None, field: Field | None = None,
                  progress: bool = False) -> Iterator[Cloud]:
    """Yields the frames of a synthetic sequence one by one.

    Args:
      key: JAX PRNG key or int seed: the same key gives the same field and frames.
      preset: a FieldPreset or the name of one (``uk1``, ``uk2``, ``spain``).
      frames: how many frames (default: the preset's 300).
      field: an already laid-out field to film (then ``frames`` defaults to its own).
      progress: show a progress bar.
    """
    preset = _preset(preset)
    if field is None:
        field = make_field(key, preset, frames=frames)
    n = field.n_frames if frames is None else int(frames)
    if n > field.n_frames:
        raise ValueError(f"the field was laid out for {field.n_frames} frames, {n} asked")
    renderer = Renderer(field)
    it = range(n)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"render {preset.name}", unit="frame")
    for i in it:
        yield renderer.frame(key, i)


def render_sequence(key, preset, *, frames: int | None = None,
                    progress: bool = False) -> tuple[Cloud, Field]:
    """Renders a sequence into one stacked Cloud with a leading time axis.

    Returns ``(clouds, field)``: ``clouds.xyz`` is f32[T, H, W, 3]; ``field`` holds the
    ground truth (head table, camera track).
    """
    preset = _preset(preset)
    field = make_field(key, preset, frames=frames)
    clouds = list(iter_sequence(key, preset, field=field, progress=progress))
    stacked = Cloud(xyz=np.stack([c.xyz for c in clouds]), rgb=np.stack([c.rgb for c in clouds]),
                    label=np.stack([c.label for c in clouds]))
    return stacked, field


def scene_metadata(field: Field, *, key_repr: str = "") -> dict:
    """The JSON-ready description of a field: preset, intrinsics, camera track, heads."""
    pre = field.preset
    return {
        "format": "broccoli-jax synthetic sequence v1",
        "preset": pre.to_dict(),
        "intrinsics": pre.intrinsics.to_dict(),
        "key": key_repr,
        "frames": field.n_frames,
        "frame_times_s": (np.arange(field.n_frames) / pre.fps).round(6).tolist(),
        "camera_y_m": field.camera_y.round(6).tolist(),
        "heads": field.head_table(),
        "frame_files": [frame_name(i) for i in range(field.n_frames)],
    }


def frame_name(i: int) -> str:
    return f"frame_{i:06d}.pcd"


def write_sequence(out, key, preset, *, frames: int | None = None,
                   data: str = "binary_compressed", overwrite: bool = False,
                   progress: bool = True) -> Path:
    """Renders a sequence and writes it as a folder of organised PCD files.

    The folder holds ``frame_000000.pcd …`` (fields x y z rgb label) and
    ``scene.json`` (see ``scene_metadata``). It is built under a temporary name and
    moved into place when complete (``io.outputs.OutputFolder``), so an interrupted
    run leaves nothing behind.

    Raises FileExistsError when ``out`` exists and is not empty, unless ``overwrite``;
    even then only the files an earlier ``write_sequence`` wrote there are replaced,
    and a user's other files are kept.
    """
    from broccoli_jax.io.outputs import OutputFolder
    from broccoli_jax.io.pcd import write_pcd

    out = Path(out)
    preset = _preset(preset)
    with OutputFolder(out, overwrite=overwrite, replace_own=False) as tmp:
        field = make_field(key, preset, frames=frames)
        for i, cloud in enumerate(iter_sequence(key, preset, field=field, progress=progress)):
            write_pcd(tmp / frame_name(i), cloud, data=data)
        meta = scene_metadata(field, key_repr=repr(key))
        (tmp / SCENE_FILE).write_text(json.dumps(meta, indent=1))
    return out
