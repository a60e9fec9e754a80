"""Shared test helpers: random oblique probe poses through ellipsoids."""

from __future__ import annotations

import numpy as np
import pytest

from usvs.analysis.cuts import random_cut  # noqa: F401 (the tests import it from here)

PAPER_AXES = np.array([0.01, 0.025, 0.04])  # the paper's simulation A, metres


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
