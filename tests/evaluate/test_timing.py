"""``stream_times``: latency split by frame kind, and memory drift that tells a leak
from pools filling once."""
import time

import numpy as np
import pytest

from broccoli_jax.evaluate.timing import stream_times


class _Online:
    """Steps like an OnlineTracker: slow on detecting frames; optionally keeps memory."""

    def __init__(self, detect_every, leak_mb=0):
        self.detect_every, self.leak_mb, self.frame, self.kept = detect_every, leak_mb, 0, []

    def step(self, cloud):
        time.sleep(0.02 if self.frame % self.detect_every == 0 else 0.002)
        if self.leak_mb:
            self.kept.append(np.ones(self.leak_mb << 17))  # leak_mb MB of float64, touched
        self.frame += 1
        return np.zeros(1)


def test_detecting_and_predicting_frames_are_timed_apart():
    s = stream_times(_Online(2), range(12), warmup=2, every=2)
    assert s["frames"] == 12
    assert s["detect_median_ms"] > 15 > 5 > s["predict_median_ms"]
    assert s["predict_median_ms"] <= s["median_ms"] <= s["detect_median_ms"]


def test_memory_drift_second_half_sees_a_leak():
    flat = stream_times(_Online(1), range(20), warmup=2, every=2)
    leaky = stream_times(_Online(1, leak_mb=8), range(20), warmup=2, every=2)
    assert leaky["rss_mb_drift_second_half"] > 40  # ~9 frames x 8 MB
    assert abs(flat["rss_mb_drift_second_half"]) < 20
    assert leaky["rss_mb_drift"] >= leaky["rss_mb_drift_second_half"]


def test_too_short_a_run_is_an_error():
    with pytest.raises(ValueError, match="more than 2 frames"):
        stream_times(_Online(1), range(2), warmup=2)
