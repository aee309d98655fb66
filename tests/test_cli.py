"""The broccoli-jax command line."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from broccoli_jax import read_pcd
from broccoli_jax.cli import main


def test_synth_then_show(tmp_path, capsys):
    out = tmp_path / "field"
    assert main(["synth", "--preset", "spain", "--frames", "3", "--out", str(out), "--quiet"]) == 0
    assert "wrote 3 frames of spain" in capsys.readouterr().out
    frames = sorted(out.glob("*.pcd"))
    assert len(frames) == 3 and (out / "scene.json").is_file()
    png = tmp_path / "f.png"
    assert main(["show", str(frames[1]), "--out", str(png)]) == 0
    img = np.asarray(Image.open(png))
    assert img.shape[0] > 200 and img.shape[1] > 600 and img.std() > 10


def test_show_real_frame(tmp_path, test_data, capsys):
    png = tmp_path / "mosd.png"
    assert main(["show", str(test_data / "mosd" / "test30.pcd"), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    # With the table removed the frame keeps under a tenth of its points.
    assert main(["show", str(test_data / "mosd" / "test30.pcd"), "--out", str(png),
                 "--filter-radius", "1.2", "--support-plane", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "removed with everything beyond it" in out
    valid = [float(m) for m in re.findall(r"([0-9.]+)% valid", out)]
    assert len(valid) == 2 and valid[1] < 0.1 * valid[0]


def test_errors_are_reported_not_raised(tmp_path, capsys):
    assert main(["show", str(tmp_path / "missing.pcd")]) == 2
    err = capsys.readouterr().err
    assert "missing.pcd: no such file" in err and "Traceback" not in err
    assert main(["synth", "--preset", "mars", "--out", str(tmp_path / "x")]) == 2
    assert "unknown preset 'mars'" in capsys.readouterr().err
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    assert main(["synth", "--frames", "1", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    assert main(["detect", str(tmp_path / "missing.pcd"), "--model", "m.npz", "--classifier",
                 "points", "--out", str(tmp_path / "d")]) == 2
    assert "--classifier picks a shipped model; --model gives one" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_runs_every_stage(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "4", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "read PCD" in text and "distinct heads seen" in text
    assert re.search(r"count: \d+ tracks for \d+ heads \([+-]\d+\.\d%\); field map: \d+ heads", text)
    assert (tmp_path / "frame.png").is_file()
    assert read_pcd(tmp_path / "frames" / "frame_000003.pcd").shape == (424, 512)


def test_console_script_installed():
    exe = Path(sys.executable).with_name("broccoli-jax")
    if not exe.exists():
        pytest.skip("not running from the project's .venv")
    res = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True)
    assert "synth" in res.stdout and "show" in res.stdout and "demo" in res.stdout


# The bench's method groups as separate tests, so that the run's two workers can share
# them; each key must be reported for both frames, and no other group's key at all.
_BENCH_STAGES = ("filter", "support_plane", "normals_covariance", "edges", "fec_clusters",
                 "oes_clusters", "vfh_all_clusters", "chain", "chain_vmap_fps")
_BENCH_GROUPS = {
    "kernels+oes+shape": (["kernels", "oes", "shape"], _BENCH_STAGES + (
        "detect_oes", "detect_oes_vmap_fps", "detect_oes_map_fps", "oes_features_vfh",
        "oes_features_vfh+shape", "oes_features_points", "oes_points_classifier")),
    "cnn+track": (["cnn", "track"], (
        "cnn_w8_network", "detect_cnn_w8", "detect_cnn_w8_vmap_fps", "detect_cnn_w8_map_fps",
        "track_step_8x100", "track_filter_8x100", "track_filter_loop_8x100",
        "track_loop_ratio")),
    "realtime": (["realtime"], (
        "detect_realtime", "detect_realtime_vmap_fps", "track_realtime", "track_every2",
        "detect_points", "detect_realtime_points", "track_realtime_points")),
}


@pytest.mark.slow
@pytest.mark.parametrize("group", list(_BENCH_GROUPS))
def test_bench_small_frame(group, tmp_path, test_data, capsys):
    import json

    from broccoli_jax import Cloud, write_pcd

    full = read_pcd(test_data / "mosd" / "test30.pcd")
    crop = Cloud.from_xyz(np.asarray(full.xyz)[200:296, 240:368],
                          np.asarray(full.rgb)[200:296, 240:368])
    path = write_pcd(tmp_path / "crop.pcd", crop)
    other = tmp_path / "other" / "crop.pcd"  # same size and name: both must be reported
    other.parent.mkdir()
    write_pcd(other, Cloud.from_xyz(np.asarray(full.xyz)[100:196, 240:368],
                                    np.asarray(full.rgb)[100:196, 240:368]))
    out = tmp_path / "bench.json"
    methods, keys = _BENCH_GROUPS[group]
    extra = (["--render", "--render-frames", "2", "--render-repeats", "1", "--presets", "uk2",
              "--io"] if group == "kernels+oes+shape" else [])
    assert main(["bench", str(path), str(other), "--repeats", "1", "--batch", "2",
                 "--json", str(out), *extra, "--methods", *methods, "--quiet"]) == 0
    report = json.loads(out.read_text())
    stages = report["128x96"]
    for key in keys:
        assert stages[key] > 0, key
        per_frame = [stages["frames"][str(p)][key] for p in (path, other)]
        assert stages[key] == pytest.approx(np.median(per_frame), abs=1e-3), key
    others = {k for _, ks in _BENCH_GROUPS.values() for k in ks} - set(keys)
    assert not others & set(stages), others & set(stages)  # only what was asked for
    if extra:
        text = capsys.readouterr().out
        assert "synthetic field rendering" in text and "binary_compressed" in text


@pytest.fixture(scope="module")
def labelled_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "uk1"
    assert main(["synth", "--preset", "uk1", "--frames", "6", "--out", str(out), "--quiet"]) == 0
    return out


@pytest.mark.slow
def test_train_detect_evaluate(labelled_folder, tmp_path, capsys):
    import json

    frames = sorted(labelled_folder.glob("*.pcd"))
    # A bad frame among the good ones is reported by name, skipped and counted.
    bad = tmp_path / "in"
    bad.mkdir()
    for f in frames:
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "frame_000002.pcd").write_bytes(frames[2].read_bytes()[:3000])
    model = tmp_path / "m.npz"
    assert main(["train", str(bad), "--features", "vfh", "--out", str(model), "--quiet"]) == 0
    out = capsys.readouterr()
    assert "frame_000002.pcd" in out.err and "5 frames read, 1 unreadable and skipped" in out.out
    assert model.is_file()

    det_dir = tmp_path / "det"
    assert main(["detect", str(bad), "--model", str(model), "--out", str(det_dir),
                 "--quiet"]) == 0
    out = capsys.readouterr()
    assert "1 unreadable and skipped" in out.out and "frame_000002.pcd" in out.err
    lines = [json.loads(x) for x in (det_dir / "detections.jsonl").read_text().splitlines()]
    assert {"frame", "id", "score", "centroid", "diameter_m", "diameter_hull_m", "points",
            "bbox", "touches_filter"} <= set(lines[0])
    n_default = sum(x["touches_filter"] for x in lines)
    # A filter short of the heads cuts more of them, and the command says so (the same
    # program: the radius is a traced value).
    assert main(["detect", str(labelled_folder), "--model", str(model), "--out",
                 str(tmp_path / "near"), "--filter-radius", "0.7", "--quiet"]) == 0
    near = capsys.readouterr().err
    cut = [json.loads(x) for x in (tmp_path / "near" / "detections.jsonl").read_text().splitlines()]
    n = sum(x["touches_filter"] for x in cut)
    assert n > n_default and n / len(cut) > 0.5
    assert f"warning: {n} of the {len(cut)} detections reach the sphere filter's radius" in near
    assert main(["detect", str(labelled_folder), "--model", str(model), "--out",
                 str(tmp_path / "nothing"), "--filter-radius", "0.2", "--quiet"]) == 0
    assert "kept under 5% of the points of 6 frame(s)" in capsys.readouterr().err
    # The soil filter instead of the sphere: the heads stay, none reaches its cut.
    assert main(["detect", str(labelled_folder), "--model", str(model), "--out",
                 str(tmp_path / "soil"), "--filter-radius", "0", "--soil-margin", "0.03",
                 "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err
    soil = [json.loads(x) for x in (tmp_path / "soil" / "detections.jsonl").read_text()
            .splitlines()]
    assert len(soil) >= 0.8 * len(lines) and not any(x["touches_filter"] for x in soil)
    # One meaning for diameter_m everywhere: the x extent, as tracks.jsonl's; the hull
    # estimate has its own name and runs smaller on these heads.
    assert "diameter_bbox_m" not in lines[0]
    assert np.median([x["diameter_hull_m"] / x["diameter_m"] for x in lines]) < 1.0
    labels = sorted(det_dir.glob("*.labels.npy"))
    assert [p.name.split(".")[0] for p in labels] == [f.stem for f in frames if f.stem != "frame_000002"]
    for p in labels:
        lab = np.load(p, allow_pickle=False)
        assert lab.dtype == np.int32 and lab.shape == (424, 512)
        mine = [x for x in lines if x["frame"] == p.name.split(".")[0]]
        assert lab.max() == len(mine) and [x["id"] for x in mine] == list(range(1, len(mine) + 1))
        for x in mine:
            r0, c0, r1, c1 = x["bbox"]
            rows, cols = np.nonzero(lab == x["id"])
            assert (rows.min(), cols.min(), rows.max(), cols.max()) == (r0, c0, r1, c1)
            assert len(rows) == x["points"] and 0 <= x["score"] <= 1
    assert not list(det_dir.glob(".*.tmp"))

    js = tmp_path / "eval.json"
    assert main(["evaluate", str(labelled_folder), "--model", str(model), "--json", str(js),
                 "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "AP@0.5" in out and "mAP" in out
    figures = json.loads(js.read_text())
    assert 0 <= figures["precision"] <= 1 and figures["n_gt"] > 0


@pytest.mark.slow
def test_train_says_so_and_fails_when_the_model_finds_nothing(labelled_folder, tmp_path,
                                                               capsys, monkeypatch):
    from broccoli_jax.detect import training

    monkeypatch.setattr(training, "training_fit",
                        lambda *a: {"train_recall": 0.0, "train_precision": 0.0})
    model = tmp_path / "m.npz"
    assert main(["train", str(labelled_folder), "--features", "vfh", "--out", str(model),
                 "--quiet"]) == 1
    out = capsys.readouterr()
    assert "recall 0.000" in out.out and "error: the model scores none of the" in out.err
    assert "it finds no broccoli" in out.err


@pytest.mark.slow
def test_train_with_shape_features_and_detect_with_them(labelled_folder, tmp_path, capsys):
    from broccoli_jax.classify import load_model

    model = tmp_path / "shape.npz"
    assert main(["train", str(labelled_folder), "--features", "vfh+shape", "--out", str(model),
                 "--quiet"]) == 0
    m = load_model(model)
    assert m.n_features == 269 and m.meta["detector_config"]["features"] == "vfh+shape"
    assert "trained a oes model with VFH + size and shape features on" in capsys.readouterr().out
    # detect reads the feature set from the model file, as it reads the clustering.
    out = tmp_path / "det"
    assert main(["detect", str(labelled_folder / "frame_000001.pcd"), "--model", str(model),
                 "--out", str(out), "--quiet"]) == 0
    assert (out / "frame_000001.labels.npy").is_file()
    assert "(" + str(model) + ", oes, VFH + size and shape features" in capsys.readouterr().out


def test_detect_refuses_a_model_of_another_method(labelled_folder, tmp_path, capsys):
    assert main(["detect", str(labelled_folder), "--method", "fec", "--model",
                 str(labelled_folder / "nothing.npz"), "--out", str(tmp_path / "o")]) == 2
    assert "nothing.npz: no such model file" in capsys.readouterr().err


def test_cnn_train_head_crops_need_crops(labelled_folder, tmp_path, capsys):
    model = tmp_path / "cnn.npz"
    assert main(["train", "--method", "cnn", str(labelled_folder), "--out", str(model),
                 "--head-crops", "0.5", "--crop", "0", "--quiet"]) == 2
    assert "needs crop" in capsys.readouterr().err and not model.exists()


@pytest.mark.parametrize("argv, want", [
    ([], {"learning_rate": 1e-3, "decay_every": 8, "crop": 256, "batch_norm": True,
          "instance_balance": 1.0}),
    (["--recipe", "thesis"], {"learning_rate": 1e-4, "decay_every": 200, "crop": None,
                              "batch_norm": False, "instance_balance": 0.0}),
    (["--recipe", "thesis", "--lr", "3e-4", "--batch-norm"],
     {"learning_rate": 3e-4, "decay_every": 200, "batch_norm": True}),
    (["--crop", "0", "--no-batch-norm"], {"learning_rate": 1e-3, "crop": None, "batch_norm": False}),
])
def test_cnn_train_recipes(labelled_folder, tmp_path, monkeypatch, capsys, argv, want):
    """The CNN trains with the best CPU recipe unless told otherwise; --recipe thesis is
    the thesis's schedule; a flag given beats either."""
    import dataclasses

    import broccoli_jax.cnn.train as train

    seen = {}

    class Prepared(list):
        def take(self, idx):
            return [self[i] for i in idx]

    def fake(key, fit, val, *, config, tc, **kw):
        seen.update(dataclasses.asdict(tc))
        raise SystemExit(7)  # stop before the model is evaluated and written

    # Neither the frames' normals nor a training step: only the settings are checked.
    monkeypatch.setattr(train, "prepare", lambda clouds, **k: Prepared(range(len(clouds))))
    monkeypatch.setattr(train, "train_cnn", fake)
    with pytest.raises(SystemExit, match="7"):
        main(["train", "--method", "cnn", str(labelled_folder), "--out", str(tmp_path / "m.npz"),
              "--quiet", *argv])
    assert {k: seen[k] for k in want} == want


@pytest.mark.slow
def test_cnn_train_that_learns_nothing_exits_1(labelled_folder, tmp_path, monkeypatch, capsys):
    import broccoli_jax.cnn.train as train

    real = train.train_cnn

    def no_learning(*a, **k):
        model, rec = real(*a, **k)
        return model, dict(rec, best_val_iou=0.0)

    monkeypatch.setattr(train, "train_cnn", no_learning)
    model = tmp_path / "cnn.npz"
    assert main(["train", "--method", "cnn", str(labelled_folder), "--out", str(model),
                 "--width", "2", "--crop", "64", "--epochs", "1", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "validation IoU stayed 0.000 for 1 epochs: the model finds no broccoli" in err
    assert model.is_file()  # kept for a look, but the run failed


@pytest.mark.slow
def test_cnn_train_resume_detect_evaluate(labelled_folder, tmp_path, capsys):
    import json

    from broccoli_jax.cnn.train import checkpoint_budget

    model = tmp_path / "cnn.npz"
    args = ["train", "--method", "cnn", str(labelled_folder), "--out", str(model), "--width",
            "2", "--crop", "64", "--lr", "3e-3", "--decay-every", "5", "--instance-balance",
            "0.5", "--batch-norm", "--quiet"]
    rc = main(args + ["--epochs", "1"])
    out = capsys.readouterr().out
    assert "3 train, 1 validation, 2 test frames" in out and "for 1 epochs" in out
    # A run whose validation IoU stays 0 says so and exits 1 (the model is still written).
    assert rc == (0 if float(re.search(r"validation IoU (\d\.\d+)", out).group(1)) > 0 else 1)
    ckpt = tmp_path / "cnn.npz.ckpt" / "checkpoint.msgpack"
    assert model.is_file() and ckpt.is_file()
    assert checkpoint_budget(ckpt.parent) == {"epochs": 1, "minutes": None}
    # The same command with more epochs resumes from the checkpoint.
    rc = main(args + ["--epochs", "2"])
    out = capsys.readouterr().out
    assert "for 2 epochs" in out
    assert rc == (0 if float(re.search(r"validation IoU (\d\.\d+)", out).group(1)) > 0 else 1)
    assert checkpoint_budget(ckpt.parent) == {"epochs": 2, "minutes": None}
    assert checkpoint_budget(tmp_path) is None
    # Fewer epochs than the checkpoint's run would return the longer run's model: refused.
    assert main(args + ["--epochs", "1"]) == 2
    assert "larger budget" in capsys.readouterr().err
    meta = json.loads(bytes(np.load(model)["meta_json"]).decode())
    assert meta["epochs_run"] == 2 and len(meta["history"]["loss"]) == 2
    assert len(meta["test_frames"]) == 2 and "f1" in meta["test"]
    assert meta["train_config"]["decay_every"] == 5
    assert meta["train_config"]["instance_balance"] == 0.5
    assert meta["train_config"]["batch_norm"] is True

    det_dir = tmp_path / "det"
    # The model file says it is a CNN: no --method needed.
    assert main(["detect", str(labelled_folder), "--model", str(model), "--out", str(det_dir),
                 "--quiet"]) == 0
    assert ", cnn" in capsys.readouterr().out
    labels = sorted(det_dir.glob("*.labels.npy"))
    assert len(labels) == 6 and (det_dir / "detections.jsonl").is_file()
    assert np.load(labels[0], allow_pickle=False).shape == (424, 512)
    assert main(["evaluate", str(labelled_folder), "--method", "cnn", "--model", str(model),
                 "--tta", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "mIoU" in out and "(cnn + tta)" in out
    assert main(["evaluate", str(labelled_folder), "--method", "oes", "--tta"]) == 2
    assert "--tta is for --method cnn, not oes" in capsys.readouterr().err
    # A CNN file given to the feature-based detector, and the CNN without a model, say why.
    assert main(["detect", str(labelled_folder), "--method", "oes", "--model", str(model),
                 "--out", str(tmp_path / "o")]) == 2
    assert "a CNN model; use it with --method cnn" in capsys.readouterr().err
    assert main(["detect", str(labelled_folder), "--method", "cnn", "--out",
                 str(tmp_path / "o")]) == 2
    assert "--method cnn needs --model" in capsys.readouterr().err


@pytest.mark.slow
def test_realtime_train_detect_and_track(labelled_folder, tmp_path, capsys):
    """``--realtime``: the model trained with it carries the decimated grid and detects
    with it without the flag; a full-grid model is refused with it; the shipped real-time
    model detects and tracks; outputs are on the full grid."""
    import json

    from broccoli_jax.classify import load_model

    model = tmp_path / "rt.npz"
    assert main(["train", str(labelled_folder), "--out", str(model), "--realtime",
                 "--features", "vfh", "--quiet"]) == 0
    assert load_model(model).meta["detector_config"]["decimate"] == 2
    capsys.readouterr()
    assert main(["detect", str(labelled_folder), "--model", str(model), "--out",
                 str(tmp_path / "det"), "--quiet"]) == 0
    lines = [json.loads(x) for x in (tmp_path / "det" / "detections.jsonl").read_text()
             .splitlines()]
    assert lines and all(0 <= x["bbox"][2] < 424 and 0 <= x["bbox"][3] < 512 for x in lines)
    lab = np.load(sorted((tmp_path / "det").glob("*.labels.npy"))[0], allow_pickle=False)
    assert lab.shape == (424, 512)
    from importlib import resources

    full = resources.files("broccoli_jax.detect") / "models" / "oes.npz"  # shipped, full grid
    capsys.readouterr()
    assert main(["detect", str(labelled_folder), "--model", str(full), "--realtime",
                 "--out", str(tmp_path / "refused"), "--quiet"]) == 2
    assert "trained on the full grid; --realtime needs" in capsys.readouterr().err
    assert not (tmp_path / "refused").exists()
    assert main(["track", str(labelled_folder), "--realtime", "--out", str(tmp_path / "trk"),
                 "--detect-every", "2", "--quiet"]) == 0
    assert "default oes real-time point classifier model" in capsys.readouterr().out
    assert (tmp_path / "trk" / "tracks.jsonl").read_text().strip()


@pytest.mark.slow
def test_track_folder_writes_tracks_and_map(labelled_folder, tmp_path, capsys):
    import json
    import shutil

    folder = tmp_path / "frames"
    shutil.copytree(labelled_folder, folder)
    (folder / "frame_000003b.pcd").write_bytes(b"not a pcd")  # a bad frame in the folder
    out = tmp_path / "tracks"
    assert main(["track", str(folder), "--out", str(out), "--particles", "20",
                 "--capacity", "12", "--velocity", "21", "0", "--quiet"]) == 0
    text = capsys.readouterr()
    assert "frame_000003b.pcd" in text.err and "1 unreadable and skipped" in text.out
    lines = [json.loads(x) for x in (out / "tracks.jsonl").read_text().splitlines()]
    assert lines, "no tracks on a labelled uk1 sequence"
    frames = sorted(p.stem for p in labelled_folder.glob("*.pcd"))
    for r in lines:
        assert set(r) >= {"frame", "track_id", "bbox", "centroid", "confirmed"}
        assert r["frame"] in frames and len(r["bbox"]) == 4 and len(r["centroid"]) == 3
        assert r["bbox"][0] <= r["bbox"][2] and r["bbox"][1] <= r["bbox"][3]
    assert (out / "tracks.png").stat().st_size > 1000
    assert "with the filter" in text.out and "count:" in text.out and "heads counted" in text.out
    # The synthetic folder's scene.json gives the travel: a graded field map.
    import csv

    heads = list(csv.DictReader((out / "field_map.csv").open()))
    assert heads and set(heads[0]) >= {"track_id", "diameter_m", "grade", "field_y_m"}
    assert {h["grade"] for h in heads} <= {"immature", "harvestable", "oversized", "unknown"}
    confirmed = [r for r in lines if r["confirmed"]]
    assert all(r["diameter_m"] is None or 0.01 < r["diameter_m"] < 0.5 for r in confirmed)
    assert any(r["diameter_m"] for r in confirmed)
    assert (out / "field_map.png").stat().st_size > 1000 and "yield per grade" in text.out
    # One line per head: counted tracks at one place along the row are merged.
    n_counted = int(text.out.split(" heads counted")[0].split("\n")[-1])
    assert sum(int(h["tracks"]) for h in heads) == n_counted
    # The command's count and the summary's are one definition (counted_tracks).
    assert f"count: {n_counted} tracks for" in text.out
    assert f"{len(heads)} heads in the field map ({n_counted} tracks" in text.out
    assert f"field map: {len(heads)} heads for" in text.out
    # Detector every second frame: the odd frames' tracks are never confirmed. Without
    # scene.json nor --travel there is no field map, and the output says so.
    plain = tmp_path / "plain"
    shutil.copytree(labelled_folder, plain)
    (plain / "scene.json").unlink()
    # Into the first run's folder: it is replaced whole, so no earlier field map stays
    # beside tracks it was not made from.
    assert main(["track", str(plain), "--out", str(out), "--particles", "20",
                 "--detect-every", "2", "--quiet"]) == 0
    rows = [json.loads(x) for x in (out / "tracks.jsonl").read_text().splitlines()]
    assert not any(r["confirmed"] for r in rows if frames.index(r["frame"]) % 2 == 1)
    assert all(r["diameter_m"] is None for r in rows if frames.index(r["frame"]) % 2 == 1)
    text = capsys.readouterr().out
    assert "no field map" in text and not (out / "field_map.csv").exists()
    assert not (out / "field_map.png").exists() and "replaced the 4 files of an earlier run" in text


def test_track_errors(labelled_folder, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["track", str(labelled_folder), "--out", str(tmp_path / "file")]) == 2
    assert "not a folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["track", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()  # nothing half-written
    with pytest.raises(SystemExit) as e:
        main(["track", str(labelled_folder), "--out", str(tmp_path / "o"),
              "--merge-radius", "-1"])
    assert e.value.code == 2
    assert "--merge-radius: must be >= 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_demo_and_synth_never_delete_a_users_files(tmp_path, capsys):
    demo = tmp_path / "demo"
    (demo / "frames").mkdir(parents=True)
    (demo / "frames" / "notes.txt").write_text("mine")
    assert main(["demo", "--out", str(demo), "--frames", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "this tool did not write (frames)" in err and "Traceback" not in err
    assert (demo / "frames" / "notes.txt").read_text() == "mine"
    field = tmp_path / "field"
    assert main(["synth", "--frames", "1", "--out", str(field), "--quiet"]) == 0
    assert main(["synth", "--frames", "1", "--out", str(field), "--quiet"]) == 2
    assert "earlier run" in capsys.readouterr().err
    (field / "keep").mkdir()
    (field / "keep" / "a.txt").write_text("mine")
    assert main(["synth", "--frames", "2", "--out", str(field), "--overwrite", "--quiet"]) == 0
    assert (field / "keep" / "a.txt").read_text() == "mine"
    assert len(list(field.glob("*.pcd"))) == 2
    assert oct(field.stat().st_mode & 0o777) != oct(0o700)  # the umask's mode, not mkdtemp's


def test_detect_out_holds_one_whole_run(tmp_path, test_data, capsys):
    from broccoli_jax import Cloud, write_pcd

    full = read_pcd(test_data / "mosd" / "test30.pcd")

    def crop(path, r0):
        return write_pcd(path, Cloud.from_xyz(np.asarray(full.xyz)[r0:r0 + 96, 240:368]))

    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir()
    second.mkdir()
    crop(first / "a.pcd", 200), crop(first / "b.pcd", 100), crop(second / "c.pcd", 150)
    out = tmp_path / "det"
    assert main(["detect", str(first), "--out", str(out), "--quiet"]) == 0
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == {
        "a.labels.npy", "b.labels.npy", "detections.jsonl"}
    (out / "notes.txt").write_text("mine")
    assert main(["detect", str(second), "--out", str(out), "--quiet"]) == 2
    assert "did not write (notes.txt)" in capsys.readouterr().err
    assert main(["detect", str(second), "--out", str(out), "--quiet", "--overwrite"]) == 0
    assert "replaced the 3 files of an earlier run" in capsys.readouterr().out
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == {
        "c.labels.npy", "detections.jsonl", "notes.txt"}
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.pcd").write_text("not a point cloud\n")
    assert main(["detect", str(bad), "--out", str(tmp_path / "none"), "--quiet"]) == 2
    assert "no frame could be read" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_train_checks_its_out_before_training_and_version(tmp_path, capsys):
    assert main(["train", str(tmp_path), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "a folder; --out names a file" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and "broccoli-jax " in capsys.readouterr().out


@pytest.mark.parametrize("argv,message", [
    (["detect", "x", "--out", "y", "--threshold", "2"], "--threshold: must be in [0, 1], got 2"),
    (["detect", "x", "--out", "y", "--filter-radius", "-1"], "--filter-radius: must be >= 0"),
    (["detect", "x", "--out", "y", "--soil-margin", "-0.1"], "--soil-margin: must be >= 0"),
    (["evaluate", "x", "--batch", "0"], "--batch: must be >= 1, got 0"),
    (["bench", "--repeats", "0"], "--repeats: must be >= 1, got 0"),
    (["track", "x", "--out", "y", "--particles", "ten"], "--particles: 'ten' is not a number"),
])
def test_option_ranges_are_checked_as_the_line_is_read(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.slow
def test_frames_without_labels_are_named_by_evaluate_and_train(tmp_path, test_data, capsys):
    import json

    from broccoli_jax import Cloud, write_pcd

    full = read_pcd(test_data / "mosd" / "test30.pcd")
    folder = tmp_path / "plain"
    folder.mkdir()
    for i, r0 in enumerate((100, 200)):
        write_pcd(folder / f"f{i}.PCD", Cloud.from_xyz(np.asarray(full.xyz)[r0:r0 + 96, 240:368]))
    (folder / "bad.pcd").write_text("nonsense")
    out = tmp_path / "e.json"
    assert main(["evaluate", str(folder), "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "carries instance labels" in err
    assert "evaluating 3 frames (the first batch compiles the detector" in err
    s = json.loads(out.read_text())
    assert s["frames"] == 2 and len(s["skipped"]) == 1 and "masks" in s["matching"]
    assert main(["train", str(folder), "--out", str(tmp_path / "m.npz"), "--quiet"]) == 2
    assert "train needs labelled frames" in capsys.readouterr().err


def test_show_adds_png_and_names_the_file_it_wrote(tmp_path, test_data, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    frame = str(test_data / "mosd" / "test30.pcd")
    assert main(["show", frame, "--out", "pic"]) == 0
    assert (tmp_path / "pic.png").is_file() and capsys.readouterr().out.strip().endswith("pic.png")
    assert main(["show", frame]) == 0  # default: the current folder, not beside the data
    assert (tmp_path / "test30.png").is_file()
    assert not (test_data / "mosd" / "test30.png").exists()


# Interrupted while importing; while compiling or detecting (the check tier).
@pytest.mark.parametrize("after_s", [1.5, pytest.param(5.0, marks=pytest.mark.slow),
                                     pytest.param(10.0, marks=pytest.mark.slow)])
def test_ctrl_c_ends_a_command_within_a_second_with_nothing_written(tmp_path, test_data,
                                                                    after_s):
    import signal
    import time
    from pathlib import Path

    exe = Path(sys.executable).with_name("broccoli-jax")
    if not exe.exists():
        pytest.skip("not running from the project's .venv")
    frames = tmp_path / "in"
    frames.mkdir()
    for i in range(60):  # long enough to be running still, even with a warm XLA cache
        (frames / f"f{i:02d}.pcd").symlink_to(test_data / "mosd" / "test30.pcd")
    out = tmp_path / "det"
    # A shell's background job ignores SIGINT, and a child inherits that: give the
    # command the terminal's default, as a user's Ctrl-C meets it.
    p = subprocess.Popen([str(exe), "detect", str(frames), "--out", str(out), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(after_s)
    assert p.poll() is None, "the command ended before the interrupt"
    t0 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert time.perf_counter() - t0 < 3.0  # one second's grace, and the exit
    assert err.strip() == "broccoli-jax detect: interrupted; nothing written"
    assert [q.name for q in tmp_path.iterdir()] == ["in"]  # no output, no temporary folder


def test_evaluate_checks_its_json_path_first(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path), "--json", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "a folder; --json names a file" in err and "Traceback" not in err


def test_read_only_outputs_are_refused_before_any_work(tmp_path, test_data, capsys,
                                                       monkeypatch):
    import os

    # Root writes anywhere, so the folder's permission is simulated: os.access says no.
    real = os.access
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode: False if str(p).startswith(str(ro))
                        else real(p, mode))
    frame = str(test_data / "mosd" / "test30.pcd")
    for argv in (["detect", frame, "--out", str(ro / "det")],
                 ["synth", "--frames", "1", "--out", str(ro / "f")],
                 ["show", frame, "--out", str(ro / "p.png")],
                 ["evaluate", frame, "--json", str(ro / "e.json")],
                 ["train", frame, "--out", str(ro / "m.npz")]):
        assert main(argv + ["--quiet"] if argv[0] != "show" else argv) == 2, argv
        err = capsys.readouterr().err
        assert "not writable" in err and "Traceback" not in err, (argv, err)
    assert list(ro.iterdir()) == []


def test_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["track", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "most tracks at once (default: 32)" in text
    assert "per track (thesis: 100) (default: 100)" in text
    assert "(default: None)" not in text


@pytest.fixture(scope="module")
def labelled_bag(labelled_folder, tmp_path_factory):
    """The labelled frames as a ROS 2 bag of PointCloud2 (rosbags' own writer)."""
    pytest.importorskip("rosbags")
    from tests.io.bagmaker import cloud_bag

    clouds = [read_pcd(p) for p in sorted(labelled_folder.glob("*.pcd"))]
    return cloud_bag(tmp_path_factory.mktemp("bag") / "uk1", clouds, layout="shuffled")


def _without_stamps(path):
    import json

    rows = [json.loads(x) for x in path.read_text().splitlines()]
    stamps = {r.pop("stamp_ns", None) for r in rows}
    return rows, stamps


@pytest.mark.slow
def test_detect_and_track_on_a_bag_equal_the_pcd_frames(labelled_folder, labelled_bag, tmp_path,
                                                        capsys):
    for cmd, extra in (("detect", []), ("track", ["--particles", "20", "--capacity", "12",
                                                  "--velocity", "21", "0", "--travel", "0.02"])):
        name = "detections.jsonl" if cmd == "detect" else "tracks.jsonl"
        a, b = tmp_path / f"{cmd}_pcd", tmp_path / f"{cmd}_bag"
        assert main([cmd, str(labelled_folder), "--out", str(a), "--quiet", *extra]) == 0
        assert main([cmd, str(labelled_bag), "--out", str(b), "--quiet", *extra]) == 0
        rows_a, none = _without_stamps(a / name)
        rows_b, stamps = _without_stamps(b / name)
        assert rows_a and rows_a == rows_b  # frames named frame_{index:06d} in both
        assert none == {None} and None not in stamps and min(stamps) >= 1_700_000_000 * 10**9
        if cmd == "detect":
            for p in sorted(a.glob("*.labels.npy")):
                np.testing.assert_array_equal(np.load(p), np.load(b / p.name))
        else:  # the same field map; the bag's heads also say when they were first and last seen
            import csv

            ma = list(csv.DictReader((a / "field_map.csv").open()))
            mb = list(csv.DictReader((b / "field_map.csv").open()))
            stamp = ("first_stamp_ns", "last_stamp_ns")
            assert ma and [{k: v for k, v in r.items() if k not in stamp} for r in mb] == [
                {k: v for k, v in r.items() if k not in stamp} for r in ma]
            assert all(r["first_stamp_ns"] == "" for r in ma)
            assert all(int(r["first_stamp_ns"]) <= int(r["last_stamp_ns"]) for r in mb)
    capsys.readouterr()
    assert main(["detect", str(labelled_bag), "--topic", "/nope", "--out",
                 str(tmp_path / "x"), "--quiet"]) == 2
    assert "uk1: no topic '/nope' (its topics: /kinect2/sd/points" in capsys.readouterr().err
    assert main(["detect", str(labelled_folder), "--topic", "/kinect2/sd/points", "--out",
                 str(tmp_path / "y"), "--quiet"]) == 2
    assert "names a topic of a ROS bag" in capsys.readouterr().err
    png = tmp_path / "f.png"
    assert main(["show", str(labelled_bag), "--index", "2", "--out", str(png)]) == 0
    assert png.stat().st_size > 1000 and "uk1 frame_000002" in capsys.readouterr().out


@pytest.mark.slow
def test_mot_file_scores_as_the_library_through_motmetrics(labelled_folder, tmp_path, capsys,
                                                            monkeypatch):
    """The MOTChallenge file of a run, read by py-motmetrics' own reader and scored by its
    own IoU matching, gives the library's MOTA and IDF1 (every head counted)."""
    import motmetrics as mm

    # motmetrics' iou_matrix still calls np.asfarray, which numpy 2 removed.
    monkeypatch.setattr(np, "asfarray", lambda a: np.asarray(a, np.float64), raising=False)

    from broccoli_jax.evaluate.tracking import frame_truth, mot_truth_lines, tracking_summary
    from broccoli_jax.track import TrackerConfig, stack_frames, track_frames

    mot = tmp_path / "tracks.txt"
    assert main(["track", str(labelled_folder), "--out", str(tmp_path / "t"), "--particles", "20",
                 "--capacity", "12", "--velocity", "21", "0", "--min-gt-points", "1",
                 "--mot", str(mot), "--quiet"]) == 0
    assert f"wrote {mot} (MOTChallenge" in capsys.readouterr().out
    clouds = [read_pcd(p) for p in sorted(labelled_folder.glob("*.pcd"))]
    truths = [frame_truth(np.asarray(c.label), min_gt_points=1) for c in clouds]
    gt = tmp_path / "gt.txt"
    gt.write_text("".join(line + "\n" for line in mot_truth_lines(truths)))
    acc = mm.utils.compare_to_groundtruth(mm.io.loadtxt(gt, fmt="mot15-2D"),
                                          mm.io.loadtxt(mot, fmt="mot15-2D"), "iou", distth=0.5)
    theirs = mm.metrics.create().compute(acc, metrics=["mota", "idf1"], name="seq")
    import jax

    import broccoli_jax as bj

    detector = bj.default_detector("oes")
    cfg = TrackerConfig(capacity=12, particles=20, velocity=(21.0, 0.0))
    frames = stack_frames([f for f, _ in track_frames(jax.random.key(0), clouds, detector,
                                                       config=cfg)], device=False)
    ours = tracking_summary(frames, truths, min_hits=cfg.min_hits)
    assert ours["mota"] == pytest.approx(float(theirs["mota"].iloc[0]), abs=1e-9)
    assert ours["idf1"] == pytest.approx(float(theirs["idf1"].iloc[0]), abs=1e-9)
    assert np.isfinite(ours["mota"]) and ours["idf1"] > 0


def test_the_demo_runs_each_shipped_classifier_with_its_own_filter():
    from broccoli_jax.cli.demo import _demo_detector
    from broccoli_jax.detect import default_model, detector_config_for

    for realtime in (False, True):
        svm = _demo_detector("spain", realtime=realtime, features="vfh")
        want = detector_config_for("spain")
        assert svm.config == (want.realtime() if realtime else want)
        points = _demo_detector("spain", realtime=realtime, features="points")
        assert points.config == default_model("oes", features="points", realtime=realtime)[1]
        assert points.config.filter_radius is None and points.config.soil_margin == 0.03
