"""Frame pictures."""

from __future__ import annotations

import numpy as np

from broccoli_jax import Cloud
from broccoli_jax.plot import label_colours, save_frame_png


def test_label_colours_distinct_and_black_background():
    label = np.array([[0, 1, 2], [2, 7, 0]])
    rgb = label_colours(label)
    assert (rgb[label == 0] == 0).all()
    colours = {tuple(rgb[label == k][0]) for k in (1, 2, 7)}
    assert len(colours) == 3 and (0, 0, 0) not in colours


def test_save_frame_png_all_nan(tmp_path):
    c = Cloud.from_xyz(np.full((8, 10, 3), np.nan))
    path = save_frame_png(c, tmp_path / "nan.png")
    assert path.stat().st_size > 1000
