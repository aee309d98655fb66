"""scripts/mosd_segment_errors.py's categories on hand-built label maps."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))

import mosd_segment_errors  # noqa: E402


def test_each_category_on_a_hand_built_frame():
    inst = np.zeros((40, 40), np.int32)
    seg = np.zeros((40, 40), np.int32)
    inst[0:10, 0:30] = 1  # matched: its segment is itself plus a sliver
    seg[0:11, 0:30] = 1
    inst[12:22, 0:30] = 2  # split: three segments, the largest a third of it
    seg[12:22, 0:10], seg[12:22, 10:20], seg[12:22, 20:30] = 2, 3, 4
    inst[24:34, 0:20] = 3  # merged with object 4 in one segment
    inst[24:34, 20:40] = 4
    seg[24:35, 0:40] = 5  # and a row of background: IoU 200 / 440 each
    inst[35:40, 0:40] = 6  # unsegmented: 200 points in no segment
    inst[0:5, 35:40] = 7  # 25 points: too small to count
    out = mosd_segment_errors.classify(seg, inst)
    assert out == {"matched": 1, "split": 1, "merged": 2, "unsegmented": 1}


def test_main_on_real_frames(shared_data, capsys):
    assert mosd_segment_errors.main(["--data", str(shared_data / "mosd"), "--methods", "fec",
                                     "--support-plane", "0.01", "--test", "2"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("fec: 2 frames, matched ")
