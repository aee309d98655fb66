"""The broccoli-jax command line."""

from __future__ import annotations

import subprocess
import sys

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


def test_show_real_frame(tmp_path, test_data):
    png = tmp_path / "mosd.png"
    assert main(["show", str(test_data / "mosd" / "test30.pcd"), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000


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


def test_demo_runs_every_stage(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "4", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "read PCD" in text and "distinct heads seen" in text
    assert (tmp_path / "frame.png").is_file()
    assert read_pcd(tmp_path / "frames" / "frame_000003.pcd").shape == (424, 512)


def test_console_script_installed():
    exe = __import__("pathlib").Path(sys.executable).with_name("broccoli-jax")
    if not exe.exists():
        pytest.skip("not running from the project's .venv")
    res = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True)
    assert "synth" in res.stdout and "show" in res.stdout and "demo" in res.stdout


def test_bench_small_frame(tmp_path, test_data, capsys):
    import json

    from broccoli_jax import Cloud, write_pcd

    full = read_pcd(test_data / "mosd" / "test30.pcd")
    crop = Cloud.from_xyz(np.asarray(full.xyz)[200:296, 240:368],
                          np.asarray(full.rgb)[200:296, 240:368])
    path = write_pcd(tmp_path / "crop.pcd", crop)
    out = tmp_path / "bench.json"
    assert main(["bench", str(path), "--repeats", "1", "--batch", "2", "--json", str(out),
                 "--render", "--render-frames", "2", "--render-repeats", "1", "--presets",
                 "uk2", "--io", "--quiet"]) == 0
    report = json.loads(out.read_text())
    stages = report["128x96"]
    for key in ("filter", "normals_covariance", "edges", "fec_clusters", "oes_clusters",
                "vfh_all_clusters", "chain", "chain_vmap_fps"):
        assert stages[key] > 0, key
    text = capsys.readouterr().out
    assert "synthetic field rendering" in text and "binary_compressed" in text
