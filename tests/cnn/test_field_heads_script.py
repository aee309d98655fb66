from __future__ import annotations

import numpy as np
import pytest

from experiments import field_heads


def test_heads_are_the_distinct_nonzero_labels():
    class F:
        def __init__(self, lab):
            self.label = np.asarray(lab, np.int32)

    assert field_heads.heads([F([[0, 4], [4, 7]]), F([[7, 9], [0, 0]])]) == {4, 7, 9}
    assert field_heads.heads([F([[0, 0]])]) == set()


@pytest.mark.slow
def test_script_prints_a_row_per_preset(capsys):
    assert field_heads.main(["--frames", "4", "--presets", "uk1"]) == 0
    row = capsys.readouterr().out.splitlines()[1].split()
    assert row[0] == "uk1" and row[1] == "4"
    in_field, fit, in_fit = int(row[2]), int(row[3]), int(row[4])
    assert 0 < in_fit <= in_field and fit == 2
