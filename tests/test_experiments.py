"""Each experiment's small setting, end to end (the full runs are in results/)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from experiments import protocol, report, table_3_2, table_3_3

# The check tier (``make check``): each runs an experiment at its small setting.
pytestmark = pytest.mark.slow


def _percent_cells(md: str) -> list[float]:
    return [float(x) for x in re.findall(r"\| (\d+\.\d) ", md)]


def test_table_3_2_small(tmp_path):
    res = table_3_2.run(8, ["oes"], tmp_path, cache=False, progress=False)
    assert set(res) == {f"oes {c}" for c in protocol.COMBOS}
    md = (tmp_path / "table_3_2.md").read_text()
    assert "| OES | UK v Spain |" in md and "| 98.9 | 86.8 | 92.5 |" in md  # thesis beside ours
    assert all(0.0 <= v <= 100.0 for v in _percent_cells(md))
    for v in res.values():
        assert 0 <= v["f1"] <= 1 and v["n_gt"] > 0
    assert json.loads((tmp_path / "table_3_2.json").read_text()) == json.loads(json.dumps(res))


def test_table_3_2_shape_features_small(tmp_path, monkeypatch):
    monkeypatch.setitem(protocol.SHAPE_HYPERPARAMETERS, "oes", (5.0, 10.0))
    args = ["--frames", "6", "--methods", "oes", "--out", str(tmp_path), "--quiet"]
    assert table_3_2.main(args) == 0 and table_3_2.main(args + ["--features", "vfh+shape"]) == 0
    assert table_3_2.main(args + ["--realtime"]) == 0
    md = (tmp_path / "table_3_2_shape.md").read_text()
    assert "VFH + shape features" in md and "| OES | UK v UK |" in md
    rt = (tmp_path / "table_3_2_realtime.md").read_text()
    assert "real-time detector" in rt and "| OES | UK v UK |" in rt
    # Each feature set and grid is cached under its own name; the VFH sets keep the
    # names they had before the options existed (fields at their defaults are left out
    # of their digest).
    names = sorted(p.name for p in (tmp_path / "cache").glob("*.npz"))
    assert len(names) == 9
    from broccoli_jax.evaluate import CandidateSet

    grids = [CandidateSet.load(tmp_path / "cache" / n).decimate for n in names]
    assert sorted(grids) == [1] * 6 + [2] * 3  # a set records its grid
    from broccoli_jax.detect import detector_config_for

    frames = protocol.render("uk1", 6, progress=False)
    old = detector_config_for("uk1").to_dict()
    for later in ("features", "support_plane", "decimate", "soil_margin"):  # none existed then
        del old[later]
    digest = protocol.cache_digest({"name": "uk1", "n": 6, "config": old, "scheme": [1, 1],
                                  "min_gt": protocol.MIN_GT_POINTS}, frames)
    assert f"uk1_oes_6_{digest}.npz" in names
    # experiments.classifier_ceiling reads those caches: its SVM is Table 3.2's, and no
    # classifier's recall passes the perfect one's (the segmentation's ceiling).
    from experiments import classifier_ceiling

    ceiling = classifier_ceiling.run(tmp_path / "cache", combos=("UK v UK",))
    assert set(ceiling) == {"vfh UK v UK", "vfh+shape UK v UK"}
    for features, name in (("vfh", "table_3_2"), ("vfh+shape", "table_3_2_shape")):
        row = ceiling[f"{features} UK v UK"]
        table = json.loads((tmp_path / f"{name}.json").read_text())["oes UK v UK"]
        assert row["svm"] == pytest.approx((table["precision"], table["recall"], table["f1"]))
        assert row["perfect"][0] == 1.0
        assert all(row[w][1] <= row["perfect"][1] for w in classifier_ceiling.WAYS)
    # Two disjoint segments cannot both overlap one head by IoU >= 0.5: the SVM's hits
    # are its true positives.
    misses = ceiling["vfh+shape UK v UK"]["misses"]
    n_gt = json.loads((tmp_path / "table_3_2_shape.json").read_text())["oes UK v UK"]["n_gt"]
    assert misses["hits"]["n"] == round(ceiling["vfh+shape UK v UK"]["svm"][1] * n_gt)
    monkeypatch.delitem(protocol.SHAPE_HYPERPARAMETERS, "fec", raising=False)
    with pytest.raises(ValueError, match="no C and gamma for fec"):
        protocol.hyperparameters("fec", features="vfh+shape")


def test_table_3_3_small_and_its_cache(tmp_path):
    res = table_3_3.run(8, ["oes"], tmp_path, cache=True, progress=False)
    assert len(res["ap50"]) == 9 and all(0 <= v <= 1 for v in res["map"].values())
    md = (tmp_path / "table_3_3.md").read_text()
    assert "(99.3)" in md  # the thesis's OES uk1 v uk1 AP, beside ours
    assert (tmp_path / "fig_3_12.png").stat().st_size > 20_000
    cached = sorted((tmp_path / "cache").glob("*.npz"))
    assert len(cached) == 3
    again = table_3_3.run(8, ["oes"], tmp_path, cache=True, progress=False)
    assert again["ap50"] == res["ap50"]  # the cache gives the same candidates


def test_fig_3_15_small(tmp_path):
    from experiments import fig_3_15

    times = fig_3_15.run(tmp_path, repeats=1, methods=["oes"], progress=False)
    assert set(times["oes"]) >= {"filter", "normals", "clustering", "VFH", "whole detector"}
    assert all(v > 0 for v in times["oes"].values())
    assert (tmp_path / "fig_3_15.png").is_file() and "OES" in (tmp_path / "fig_3_15.md").read_text()


@pytest.mark.parametrize("support_plane", [None, 0.01])
def test_mosd_small(tmp_path, shared_data, support_plane):
    from experiments import mosd

    res = mosd.run(shared_data / "mosd", ["oes"], tmp_path, learn=8, test=3, progress=False,
                   support_plane=support_plane)
    oes = res["oes"]
    assert 0 <= oes["f1"] <= 1 and oes["n_gt"] > 0
    # A detection counted as a true positive is a candidate at IoU >= 0.5.
    assert oes["recall"] <= oes["reachable_recall"] + 1e-9
    name = "mosd" if support_plane is None else "mosd_plane"
    text = (tmp_path / f"{name}.md").read_text()
    assert "mOSD" in text and ("table plane removed" in text) == (support_plane is not None)


def test_synthetic_main_passes_an_experiments_own_options(capsys):
    import argparse

    seen = {}

    def run(frames, methods, out, **kw):
        seen.update(frames=frames, methods=methods, **kw)

    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--reid-frames", type=int, default=0)
    report.synthetic_main("doc", run, ["--frames", "7", "--reid-frames", "20", "--features",
                                       "vfh+shape", "--methods", "oes"],
                          features=True, options=own)
    assert seen == {"frames": 7, "methods": ["oes"], "cache": True, "progress": True,
                    "features": "vfh+shape", "reid_frames": 20}
    with pytest.raises(SystemExit):
        report.synthetic_main("doc", run, ["--help"], options=own)
    assert "--reid-frames" in capsys.readouterr().out


def test_split_is_the_thesis_75_25():
    tr, te = protocol.split(300)
    assert len(tr) == 225 and len(te) == 75 and not set(tr) & set(te)
    with pytest.raises(KeyError):
        protocol.render("mars", 1)


def test_table_4_small(tmp_path):
    from experiments import table_4

    res = table_4.main(["--frames", "8", "--minutes", "0.05", "--width", "2", "--crop", "64",
                        "--tta", "--out", str(tmp_path), "--quiet"])
    assert res == 0
    cells = json.loads((tmp_path / "table_4.json").read_text())
    assert len(cells) == 18 and all(0 <= v["map"] <= 1 and 0 <= v["iou"] <= 1
                                    for v in cells.values())
    md = (tmp_path / "table_4.md").read_text()
    assert "(94.8)" in md and "(95.1)" in md  # the thesis's CNN mAP and mIoU beside ours
    assert "test-time augmentation" in md
    for fig in ("fig_4_5.png", "fig_4_8.png", "fig_4_learning.png"):
        assert (tmp_path / fig).stat().st_size > 10_000, fig
    assert len(list((tmp_path / "cache").glob("cnn_*.npz"))) == 3


def test_cnn_pooled_small(tmp_path):
    """One CNN fitted on exactly the three presets' Table-4 training splits, tested on
    each preset's test split."""
    import glob

    from broccoli_jax.cnn.infer import load_cnn
    from experiments import cnn_pooled

    assert cnn_pooled.main(["--frames", "8", "--minutes", "0.05", "--width", "2", "--crop", "64",
                            "--out", str(tmp_path), "--quiet"]) == 0
    cells = json.loads((tmp_path / "cnn_pooled.json").read_text())
    assert set(cells) == {"uk1", "uk2", "spain"}  # no --tta: one row
    assert all(0 <= v["f1"] <= 1 and v["heads"] > 0 for v in cells.values())
    (path,) = glob.glob(str(tmp_path / "cache" / "cnn_pooled_*.npz"))
    meta = load_cnn(path).meta
    seen = set(meta["train_frames"]) | set(meta["val_frames"])
    train = {f"{p} frame {i}" for p in ("uk1", "uk2", "spain") for i in protocol.split(8)[0]}
    assert seen == train and not set(meta["train_frames"]) & set(meta["val_frames"])
    assert "18 frames of 8 per preset" in (tmp_path / "cnn_pooled.md").read_text()


def test_table_4_cache_names_every_setting(tmp_path):
    """A cached CNN is reused only by a run with the same settings, budget included."""
    import types

    frames = [types.SimpleNamespace(xyz=np.ones((2, 2, 3), np.float32))] * 4

    def path(*argv, frames=frames, tr=(0, 1, 2)):
        return protocol.cnn_settings("uk1", frames, list(tr), protocol.cnn_parser().parse_args(argv),
                                    tmp_path)[2]

    base = path()
    assert base == path() and base.parent == tmp_path / "cache"
    assert path("--tta") == base  # how a model is tested does not retrain it
    others = [path("--minutes", "5"), path("--lr", "1e-4"), path("--crop", "128"),
              path("--instance-balance", "0"), path("--no-batch-norm"), path("--width", "4"),
              path("--head-crops", "0.5"),
              path(tr=(0, 1, 3)),
              path(frames=[types.SimpleNamespace(xyz=np.zeros((2, 2, 3), np.float32))] * 4)]
    assert len({base, *others}) == len(others) + 1


def test_table_4_checkpoint_is_named_without_the_budget(tmp_path):
    """A larger --minutes or --epochs finds the checkpoint of the shorter run and extends
    it; any setting that changes the training names another."""
    import types

    frames = [types.SimpleNamespace(xyz=np.ones((2, 2, 3), np.float32))] * 4

    def ckpt(*argv):
        return protocol.cnn_settings("uk1", frames, [0, 1, 2], protocol.cnn_parser().parse_args(argv),
                                    tmp_path)[3]

    base = ckpt()
    assert ckpt("--minutes", "40") == base == ckpt("--epochs", "10") == ckpt("--tta")
    assert base.parent == tmp_path / "cache" and base.suffix == ".ckpt"
    assert len({base, ckpt("--lr", "1e-4"), ckpt("--no-batch-norm"), ckpt("--width", "4")}) == 4


@pytest.mark.parametrize("budget, resumes", [({"epochs": 400, "minutes": 10.0}, True),
                                             ({"epochs": 400, "minutes": 60.0}, False)])
def test_table_4_resumes_only_a_shorter_run(tmp_path, monkeypatch, budget, resumes):
    """Without a cached model, a checkpoint of a shorter run is extended; one of a longer
    run is left alone and the CNN trained without it."""
    import types

    import broccoli_jax.cnn.infer as infer
    import broccoli_jax.cnn.train as train

    frames = [types.SimpleNamespace(xyz=np.ones((2, 2, 3), np.float32))] * 4
    args = protocol.cnn_parser().parse_args(["--quiet", "--minutes", "20"])
    path, ckpt = protocol.cnn_settings("uk1", frames, [0, 1, 2], args, tmp_path)[2:]
    calls = []
    monkeypatch.setattr(train, "checkpoint_budget", lambda d: budget if d == ckpt else None)
    monkeypatch.setattr(infer, "save_cnn", lambda p, m: calls.append(("save", p)))
    monkeypatch.setattr(train, "prepare", lambda *a, **k: types.SimpleNamespace(take=lambda i: i))
    monkeypatch.setattr(train, "train_cnn", lambda key, fit, val, **k: (
        calls.append(("train", k["checkpoint_dir"])) or ("trained", None)))
    assert protocol.cnn_model("uk1", frames, [0, 1, 2], args, tmp_path) == "trained"
    assert calls == [("train", ckpt if resumes else None), ("save", path)]


@pytest.mark.parametrize("no_cache", [False, True])
def test_table_4_no_cache_retrains_the_cnn(tmp_path, monkeypatch, no_cache):
    """--no-cache ignores a cached CNN and its checkpoints; without it the cache is read."""
    import types

    import broccoli_jax.cnn.infer as infer
    import broccoli_jax.cnn.train as train

    frames = [types.SimpleNamespace(xyz=np.ones((2, 2, 3), np.float32))] * 4
    argv = ["--no-cache"] if no_cache else []
    args = protocol.cnn_parser().parse_args(argv + ["--quiet"])
    path = protocol.cnn_settings("uk1", frames, [0, 1, 2], args, tmp_path)[2]
    path.parent.mkdir(parents=True)
    path.write_bytes(b"cached")
    calls = []
    monkeypatch.setattr(infer, "load_cnn", lambda p: calls.append(("load", p)) or "cached")
    monkeypatch.setattr(infer, "save_cnn", lambda p, m: calls.append(("save", p)))
    monkeypatch.setattr(train, "prepare", lambda *a, **k: types.SimpleNamespace(take=lambda i: i))
    monkeypatch.setattr(train, "train_cnn", lambda key, fit, val, **k: (
        calls.append(("train", k["checkpoint_dir"])) or ("trained", None)))
    model = protocol.cnn_model("uk1", frames, [0, 1, 2], args, tmp_path)
    if no_cache:
        assert model == "trained" and calls == [("train", None), ("save", path)]
    else:
        assert model == "cached" and calls == [("load", path)]


def test_table_5_small(tmp_path):
    from experiments import table_5

    res = table_5.run(12, ["oes"], tmp_path, cache=True, progress=False)
    assert len(res) == 9
    for v in res.values():
        assert 0 <= v["det"]["f1"] <= 1 and 0 <= v["pf"]["f1"] <= 1
        assert {"mota", "idf1", "num_switches", "count", "field_count"} <= set(v["pf"])
        # the field map merges tracks: never more heads than tracks
        assert v["pf"]["field_count"]["heads_in_map"] <= v["pf"]["count"]["tracks"]
        assert v["pf"]["field_count"]["heads"] == v["pf"]["count"]["heads"]
    md = (tmp_path / "table_5.md").read_text()
    assert "Table 5.1: OES" in md and "(98.1 / 98.5 / 98.3)" in md  # thesis PF uk1 v uk1
    assert "PF improves F1 in" in md and "count error" in md and "field map count error" in md
    assert "report_score 0.65" in md  # TrackerConfig's default
    every = table_5.run(12, ["oes"], tmp_path, cache=True, progress=False, report_score=0.0)
    assert "report_score 0.0" in (tmp_path / "table_5_score0.md").read_text()
    for k, v in every.items():  # the same detections; only what the filter reports moves
        assert v["det"] == res[k]["det"]
        assert v["pf"]["count"]["tracks"] >= res[k]["pf"]["count"]["tracks"]


def test_fig_5_5_small(tmp_path):
    from experiments import fig_5_5

    assert fig_5_5.main(["--frames", "12", "--particles", "10", "40", "--seeds", "2",
                         "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "fig_5_5.json").read_text())
    assert set(res["sweep"]) == {"10", "40"} and res["plateau"] in (10, 40)
    assert all(len(v["f1"]) == 2 and v["ms_per_frame"] > 0 for v in res["sweep"].values())
    assert (tmp_path / "fig_5_5.png").stat().st_size > 10_000


def test_tracker_speed_small(tmp_path):
    from experiments import tracker_speed

    assert tracker_speed.main(["--repeats", "1", "--tracks", "1", "2", "--particles", "10",
                               "--loop-tracks", "2", "--sequence-frames", "3", "--out", str(tmp_path),
                               "--window-batch", "15", "--quiet"]) == 0  # both ways of batching
    res = json.loads((tmp_path / "tracker_speed.json").read_text())
    assert set(res["grid"]) == {"1x10", "2x10"}
    assert all(v > 0 for v in res["grid"].values()) and res["loop"]["2"]["loop_ratio"] > 0
    assert (tmp_path / "tracker_speed.png").is_file()
    assert len(res["sequence"]) == 3 and all(v > 0 for v in res["sequence"].values())


def test_fit_tracker_small(tmp_path):
    from experiments import fit_tracker

    assert fit_tracker.main(["--frames", "28", "--windows", "2", "--window", "8", "--steps", "3",
                             "--seeds", "1", "--fields", "1", "--field-frames", "10",
                             "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "fit_tracker.json").read_text())
    assert len(res["fit"]["losses"]) == 3 and all(0 < v < 1 for v in res["fit"]["losses"])
    assert set(res["held_out"]) == {"thesis eq. 5.10 (fit start)",
                                    "hand-set (TrackerConfig defaults)", "fitted by gradient"}
    assert set(res["held_out"]["fitted by gradient"]) == {"frames 21-27", "field seed 2000"}
    assert len(res["paired"]["hand-set (TrackerConfig defaults)"]["idf1"]) == 2
    assert res["configs"]["fitted by gradient"]["position_noise"] != 3.0
    assert (tmp_path / "fit_tracker.png").stat().st_size > 10_000


def test_harvest_small(tmp_path):
    from experiments import harvest

    # The variant (hull sizes, a fitted line) covers the default's code and its switches.
    assert harvest.main(["--frames", "12", "--presets", "uk1", "--diameter", "hull",
                         "--fit-scale", "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "harvest_hull_line.json").read_text())["uk1"]
    assert res["tracks"] > 0 and res["calibration"][0] != 1.0
    assert sum(res["calibrated"]["yield"].values()) == res["tracks"]
    assert 0 <= res["calibrated"]["grade_accuracy"] <= 1
    assert (tmp_path / "harvest_hull_line.png").stat().st_size > 10_000
    assert (tmp_path / "harvest_hull_line_uk1.csv").read_text().startswith("track_id,")
    assert "(a " in (tmp_path / "harvest_hull_line.md").read_text()  # the line's scale


def test_reid_small(tmp_path):
    from experiments import reid

    assert reid.main(["--frames", "32", "--presets", "uk1", "--seeds", "1",
                      "--appearance-frames", "12", "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "reid.json").read_text())
    assert len(res["results"]) == 2 and set(res["appearance"]) == {"uk1", "spain"}
    assert all(v["heads"] > 0 for v in res["results"].values())
    assert (tmp_path / "reid.png").stat().st_size > 10_000


def test_soft_head_small(tmp_path):
    from experiments import soft_head

    assert soft_head.main(["--frames", "8", "--steps", "300", "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "soft_head.json").read_text())
    assert len(res) == 4 * 5 and all(0 <= v["f1"] <= 1 for v in res.values())
    assert "MLP (soft VFH)" in (tmp_path / "soft_head.md").read_text()
    assert "AdamW 300 full-batch steps" in (tmp_path / "soft_head.md").read_text()


def test_motion3d_small(tmp_path):
    from experiments import motion3d

    assert motion3d.main(["--frames", "8", "--seeds", "1", "--out", str(tmp_path),
                          "--quiet"]) == 0
    res = json.loads((tmp_path / "motion3d.json").read_text())
    assert len(res) == 8 and all(0 <= v["loss"] <= 1 for v in res.values())
    assert (tmp_path / "motion3d.png").stat().st_size > 10_000


def test_soil_filter_small(tmp_path):
    from experiments import soil_filter

    assert soil_filter.main(["--frames", "4", "--out", str(tmp_path), "--quiet"]) == 0
    res = json.loads((tmp_path / "soil_filter.json").read_text())
    depth = {"uk1": 0.86, "uk2": 0.86, "spain": 0.91}
    assert set(res) == {f"{p}{s}" for p in depth for s in ("", "+0.05", "-0.05")}
    for name, v in res.items():
        base = name.split("+")[0].split("-")[0]
        shift = float(name[len(base):] or 0)
        assert v["soil_depth"] == pytest.approx(depth[base] + shift)
        # The same frames under either filter: the same heads to find.
        assert v["sphere"]["n_gt"] == v["soil"]["n_gt"]
        assert all(0 <= v[k]["f1"] <= 1 for k in ("sphere", "soil"))
    md = (tmp_path / "soil_filter.md").read_text()
    assert "| uk1+0.05 | 0.91 |" in md and "Reproduce:" in md


def test_a_training_setting_added_later_names_a_model_only_when_set():
    """Models cached before ``head_crops``, ``support_plane``, ``decimate`` and
    ``soil_margin`` existed keep their names."""
    import dataclasses
    import types

    from broccoli_jax.cnn.infer import CNNDetectorConfig
    from broccoli_jax.cnn.train import TrainConfig, trained_settings

    frames = [types.SimpleNamespace(xyz=np.ones((2, 2, 3), np.float32))]
    config, tc = CNNDetectorConfig(), TrainConfig(crop=64)
    s = trained_settings(config.to_dict(), dataclasses.asdict(tc))
    before = {k: v for k, v in s["train_config"].items() if k != "head_crops"}
    det = {k: v for k, v in s["detector_config"].items()
           if k not in ("support_plane", "decimate", "soil_margin")}
    old = protocol.cache_digest({"config": det, "train": before}, frames)
    assert protocol.cnn_cache_digest(config, tc, frames) == old
    assert protocol.cnn_cache_digest(config, dataclasses.replace(tc, head_crops=0.5), frames) != old
    assert protocol.cnn_cache_digest(config.replace(support_plane=0.01), tc, frames) != old
    assert protocol.cnn_cache_digest(config.replace(soil_margin=0.03), tc, frames) != old


def test_out_of_range_small(tmp_path):
    from broccoli_jax.synth import OUT_OF_RANGE
    from experiments import out_of_range

    assert out_of_range.main(["--frames", "2", "--steps", "20", "--out", str(tmp_path),
                              "--quiet"]) == 0
    res = json.loads((tmp_path / "out_of_range.json").read_text())
    assert list(res) == list(protocol.SETS) + list(OUT_OF_RANGE)
    for v in res.values():
        # One segmentation for both classifiers: the same heads to find.
        assert {c["n_gt"] for c in v.values()} == {v["SVM on VFH"]["n_gt"]}
        assert set(v) == set(out_of_range.FEATURES) | set(out_of_range.SHIPPED)
    # The shipped classifier trained with the experiment's one config: its segments.
    from broccoli_jax.detect import default_model

    assert default_model("oes", features="points")[1] == out_of_range.config("points")
    md = (tmp_path / "out_of_range.md").read_text()
    assert f"| high | outside | {res['high']['SVM on VFH']['n_gt']} |" in md
