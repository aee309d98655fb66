"""A small synthetic training set and model shared by the detector tests."""

from __future__ import annotations

import jax
import pytest

from broccoli_jax.detect import detector_config_for, train_detector
from broccoli_jax.synth import iter_sequence


@pytest.fixture(scope="session")
def uk1_frames():
    return list(iter_sequence(jax.random.key(7), "uk1", frames=10))


@pytest.fixture(scope="session")
def oes_config():
    return detector_config_for("uk1")


@pytest.fixture(scope="session")
def small_model(uk1_frames, oes_config):
    return train_detector(uk1_frames[:6], config=oes_config)
