"""Synthetic fields: reproducible, hard in the thesis's ways, faithful to the presets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from broccoli_jax import read_pcd
from broccoli_jax.io import list_frames
from broccoli_jax.synth import (
    PRESETS,
    Renderer,
    get_preset,
    iter_sequence,
    make_field,
    write_sequence,
)
from broccoli_jax.synth.render import sensor_effects

FRAMES = 16


@pytest.fixture(scope="module", params=sorted(PRESETS))
def sequence(request):
    preset = get_preset(request.param)
    field = make_field(7, preset, frames=FRAMES)
    clouds = list(iter_sequence(7, preset, field=field))
    return preset, field, clouds


def _best_depth_threshold_f1(clouds):
    """The best pixel F1 any single depth threshold reaches on heads vs everything else."""
    scores = []
    for c in clouds:
        z = np.asarray(c.xyz)[..., 2]
        ok = np.isfinite(z)
        z, head = z[ok], np.asarray(c.label)[ok] > 0
        if head.sum() < 200:
            continue
        best = 0.0
        for th in np.quantile(z, np.linspace(0.0005, 0.6, 300)):
            pred = z < th
            best = max(best, 2 * (pred & head).sum() / (pred.sum() + head.sum()))
        scores.append(best)
    return np.array(scores)


@pytest.mark.slow
def test_shapes_and_types(sequence):
    preset, _, clouds = sequence
    intr = preset.intrinsics
    for c in clouds:
        assert c.xyz.shape == (intr.height, intr.width, 3) and c.xyz.dtype == np.float32
        assert c.rgb.dtype == np.uint8 and c.label.dtype == np.int32


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRESETS))
def test_depth_threshold_cannot_separate_heads(name):
    """Leaves reach above the heads: even the best depth threshold, chosen per frame with
    the ground truth in hand, scores far below what a perfect segmenter scores (F1 = 1).

    Frames are taken every 8th along 128 (10 m of uk1): consecutive frames overlap by
    90-95% and show one stretch of field, too few plants for a median over the preset.
    """
    preset = get_preset(name)
    field = make_field(7, preset, frames=128)
    renderer = Renderer(field)
    clouds = [renderer.frame(7, i) for i in range(0, 128, 8)]
    f1 = _best_depth_threshold_f1(clouds)
    assert len(f1) >= 3
    assert np.median(f1) < 0.6, f1


def test_mean_depth_matches_table_3_1(sequence):
    preset, _, clouds = sequence
    mean = np.mean([np.nanmean(np.asarray(c.xyz)[..., 2]) for c in clouds])
    assert abs(mean - preset.distance) < 0.05, (mean, preset.distance)


def test_sensor_artefacts_present(sequence):
    preset, _, clouds = sequence
    c = clouds[FRAMES // 2]
    xyz, rgb = np.asarray(c.xyz), np.asarray(c.rgb)
    valid = np.isfinite(xyz[..., 2])
    b = preset.band_rows
    # Colourless bands: depth present but no colour, top and bottom.
    for band in (slice(0, b), slice(-b, None)):
        assert valid[band].any() and (rgb[band][valid[band]] == 0).all()
    assert (rgb[b:-b][valid[b:-b]].sum(-1) > 0).mean() > 0.99
    # Invalid borders and holes inside the valid area.
    assert not valid[:, 0].any() and not valid[0].any()
    inner = valid[60:-60, 160:-160]
    assert 0.001 < 1 - inner.mean() < 0.2
    # NaN points carry no label and nothing is labelled outside the valid area.
    assert (np.asarray(c.label)[~valid] == 0).all()
    # Flying pixels: points floating between the two sides of a depth jump.
    z = xyz[..., 2]
    left, mid, right = z[:, :-2], z[:, 1:-1], z[:, 2:]
    jump = np.abs(left - right) > 0.05
    between = (mid > np.fmin(left, right) + 0.01) & (mid < np.fmax(left, right) - 0.01)
    assert (jump & between).sum() > 20


def test_heads_keep_their_id_and_move_with_the_field(sequence):
    preset, field, clouds = sequence
    # Shift of a head's centroid between consecutive frames ~ step * fy / depth pixels.
    rows = {}
    for t, c in enumerate(clouds):
        label = np.asarray(c.label)
        for k in np.unique(label[label > 0]):
            v, u = np.nonzero(label == k)
            if len(v) > 300 and 80 < v.mean() < 340:
                rows.setdefault(int(k), []).append((t, v.mean(), u.mean(),
                                                    np.nanmedian(np.asarray(c.xyz)[v, u, 2])))
    shifts = []
    for track in rows.values():
        for (t0, v0, u0, z0), (t1, v1, u1, _) in zip(track, track[1:], strict=False):
            if t1 == t0 + 1:
                shifts.append((v1 - v0) / (preset.step * preset.intrinsics.fy / z0))
                assert abs(u1 - u0) < 6  # travel is along the image's y axis only
    assert len(shifts) >= 5
    assert 0.75 < np.median(shifts) < 1.25, np.median(shifts)
    assert set(rows) <= set(field.heads["id"].tolist())


def test_field_variety(sequence):
    preset, field, _ = sequence
    h = field.heads
    assert h["immature"].any() and (~h["immature"]).any()
    d = 2 * h["radius"]
    assert d.min() < 0.09 and d.max() > 0.12
    to_row = np.abs(h["x"][:, None] - np.array(preset.rows)[None]).min(1)
    assert to_row.max() < 0.08  # heads stand in the preset's rows
    nearest = np.abs(h["x"][:, None] - np.array(preset.rows)[None]).argmin(1)
    assert len(np.unique(nearest)) == len(preset.rows)


@pytest.mark.slow
def test_heads_cut_by_the_border():
    preset = get_preset("uk1")
    clouds = list(iter_sequence(3, preset, frames=30))
    cut = 0
    for c in clouds:
        label, valid = np.asarray(c.label), np.isfinite(np.asarray(c.xyz)[..., 2])
        rows_valid = np.flatnonzero(valid.any(1))
        top, bottom = rows_valid[0], rows_valid[-1]
        edge = np.unique(np.concatenate([label[top:top + 2].ravel(), label[bottom - 1:bottom + 1].ravel()]))
        cut += int((edge > 0).sum())
    assert cut >= 3


@pytest.mark.slow
def test_reproducible_from_key():
    import jax

    preset = get_preset("uk2")
    a = list(iter_sequence(jax.random.key(5), preset, frames=3))
    b = list(iter_sequence(jax.random.key(5), preset, frames=3))
    c = list(iter_sequence(jax.random.key(6), preset, frames=3))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x.xyz), np.asarray(y.xyz))
        np.testing.assert_array_equal(np.asarray(x.label), np.asarray(y.label))
    assert not np.array_equal(np.asarray(a[1].xyz), np.asarray(c[1].xyz), equal_nan=True)


def test_depth_noise_grows_with_square_of_range():
    preset = get_preset("uk1").replace(flying_fraction=0.0, dropout_blobs=0.0)
    rng = np.random.default_rng(0)
    h, w = preset.intrinsics.height, preset.intrinsics.width
    stds = []
    for z in (0.6, 1.2):
        flat = np.full((h, w), z, np.float32)
        noisy, _, _ = sensor_effects(rng, flat, np.zeros((h, w, 3), np.uint8),
                                     np.zeros((h, w), np.int32), preset)
        stds.append(np.nanstd(noisy - z))
    assert stds[0] == pytest.approx(preset.depth_noise * (0.6 / 0.75) ** 2, rel=0.05)
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=0.08)


@pytest.mark.slow
def test_write_sequence_folder(tmp_path):
    out = write_sequence(tmp_path / "uk1", 2, "uk1", frames=4, progress=False)
    frames = list_frames(out)
    assert [p.name for p in frames] == [f"frame_{i:06d}.pcd" for i in range(4)]
    meta = json.loads((out / "scene.json").read_text())
    assert meta["frames"] == 4 and meta["intrinsics"]["width"] == 512
    assert meta["preset"]["overlap"] == 0.95 and len(meta["heads"]) > 5
    first = next(iter_sequence(2, "uk1", frames=1))
    back = read_pcd(frames[0])
    np.testing.assert_array_equal(np.asarray(back.xyz), np.asarray(first.xyz))
    np.testing.assert_array_equal(np.asarray(back.label), np.asarray(first.label))
    with pytest.raises(FileExistsError, match="exists and is not empty"):
        write_sequence(out, 2, "uk1", frames=2, progress=False)


def test_write_sequence_leaves_nothing_on_crash(tmp_path, monkeypatch):
    import broccoli_jax.io.pcd as pcd

    calls = {"n": 0}
    real = pcd.write_pcd

    def flaky(path, cloud, **kw):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(path, cloud, **kw)

    monkeypatch.setattr(pcd, "write_pcd", flaky)
    with pytest.raises(KeyboardInterrupt):
        write_sequence(tmp_path / "seq", 0, "uk1", frames=5, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_renderer_leaves_no_pinholes():
    """Dense sampling: inside a leaf or head, no pixel shows the soil behind it."""
    preset = get_preset("spain")
    field = make_field(4, preset, frames=4)
    depth, _, _ = Renderer(field).geometry(2)
    nb = np.stack([depth[:-2, 1:-1], depth[2:, 1:-1], depth[1:-1, :-2], depth[1:-1, 2:]])
    pinhole = (depth[1:-1, 1:-1] - nb.max(0) > 0.02)  # deeper than all four neighbours
    assert pinhole.mean() < 1e-3, pinhole.sum()
