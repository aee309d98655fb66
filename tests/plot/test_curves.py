"""PR-curve and CNN pictures draw what they are given, including nothing."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

from broccoli_jax.evaluate.metrics import DetectionRecord  # noqa: E402
from broccoli_jax.plot import plot_learning_curves, plot_pr_curves, show_probability  # noqa: E402


def test_pr_curves_with_and_without_candidates():
    tp = np.zeros((10, 3), bool)
    tp[:, :2] = True
    full = DetectionRecord(score=np.array([0.9, 0.8, 0.3]), tp=tp, n_gt=4,
                           semantic=np.zeros((2, 2), np.int64))
    empty = DetectionRecord(score=np.zeros(0), tp=np.zeros((10, 0), bool), n_gt=4,
                            semantic=np.zeros((2, 2), np.int64))
    fig = plot_pr_curves({"some": full, "none": empty}, ncols=2)
    a, b = fig.axes[:2]
    # The first panel's IoU-0.5 curve ends at recall 2/4, precision 2/3.
    x, y = a.lines[0].get_data()
    assert x[-1] == 0.5 and abs(y[-1] - 2 / 3) < 1e-12
    assert len(b.lines[0].get_xdata()) == 0 and "AP 0.0" in b.get_legend().get_texts()[0].get_text()


def test_probability_map_marks_the_uncertain_band():
    prob = np.zeros((20, 30), np.float32)
    prob[5:15, 5:15] = 0.9
    prob[5:15, 15:18] = 0.5  # uncertain
    ax = show_probability(prob, truth=prob > 0.4)
    assert "5.0% of pixels" in ax.get_title()  # 30 of 600 pixels
    ax2 = plot_learning_curves({"a": {"loss": [1.0, 0.5], "val_loss": [1.1, 0.7]}})
    assert [tuple(line.get_ydata()) for line in ax2.lines] == [(1.0, 0.5), (1.1, 0.7)]
