"""Frame pictures."""

from __future__ import annotations

import numpy as np
import pytest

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


@pytest.mark.slow
def test_stage_pictures(tmp_path, test_data):
    from broccoli_jax import read_pcd
    from broccoli_jax.plot import edge_map, normal_map, save_stages_png, stage_arrays

    full = read_pcd(test_data / "mosd" / "test30.pcd")
    crop = Cloud.from_xyz(np.asarray(full.xyz)[180:340, 200:420],
                          np.asarray(full.rgb)[180:340, 200:420])
    arrays = stage_arrays(crop, min_size=50)
    assert {"normals", "curvature", "edges", "fec", "eac", "orgs", "oes"} <= set(arrays)
    nm = normal_map(arrays["normals"])
    assert nm.shape == (160, 220, 3) and 0 <= nm.min() and nm.max() <= 1
    em = edge_map(np.array([[0, 1, 2], [4, 8, 6]]))
    assert (em[0, 0] == 1).all() and np.allclose(em[0, 2], (0.9, 0.1, 0.1))
    assert int(arrays["oes"].max()) >= 1
    path = save_stages_png(crop, tmp_path / "stages.png", title="crop")
    assert path.stat().st_size > 20_000
