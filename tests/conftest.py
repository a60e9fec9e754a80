"""Shared test helpers: random oblique probe poses through ellipsoids."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usvs.geometry import inverse, make_pose

PAPER_AXES = np.array([0.01, 0.025, 0.04])  # the paper's simulation A, metres


def random_cut(rng: np.random.Generator, axes, depth: float = 0.7) -> np.ndarray:
    """sMo of a random plane through a random point inside the ellipsoid (scaled by `depth`)."""
    direction = rng.normal(size=3)
    point = direction / np.linalg.norm(direction) * rng.uniform(0.0, depth) * np.asarray(axes)
    R = Rotation.random(random_state=rng).as_matrix()
    # Offset the probe origin in its plane so that image coordinates are not centred on the section.
    offset = R @ np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.03, -0.01), 0.0])
    return inverse(make_pose(R, point + offset))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
