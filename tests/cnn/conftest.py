"""Tiny CNN training data: crops of a synthetic frame (a tiny network learns in seconds)."""

from __future__ import annotations

import numpy as np
import pytest

from broccoli_jax.cnn.infer import CNNDetectorConfig
from broccoli_jax.cnn.model import CNNConfig
from broccoli_jax.synth import get_preset, iter_sequence
from broccoli_jax.types import Cloud

TINY = CNNDetectorConfig(cnn=CNNConfig(width=2, encoder_convs=(1, 1, 1), decoder_convs=1),
                         min_points=20, smoothing_size=4.0)


def crops(n: int, *, seed: int = 5, size=(64, 80)) -> list[Cloud]:
    """``n`` windows of synthetic uk1 frames, each holding part of a head."""
    out = []
    for cloud in iter_sequence(seed, get_preset("uk1"), frames=max(1, n // 3)):
        lab = np.asarray(cloud.label)
        rows, cols = np.nonzero(lab > 0)
        rng = np.random.default_rng(len(out))
        for _ in range(3):
            i = rng.integers(len(rows))
            r0 = int(np.clip(rows[i] - size[0] // 2, 0, lab.shape[0] - size[0]))
            c0 = int(np.clip(cols[i] - size[1] // 2, 0, lab.shape[1] - size[1]))
            sl = (slice(r0, r0 + size[0]), slice(c0, c0 + size[1]))
            out.append(Cloud(xyz=np.asarray(cloud.xyz)[sl], rgb=np.asarray(cloud.rgb)[sl],
                             label=lab[sl]))
    return out[:n]


@pytest.fixture(scope="session")
def tiny_frames() -> list[Cloud]:
    return crops(9)
