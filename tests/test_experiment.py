"""Every shipped scene builds: the model compiles, IK reaches the initial pose, the desired image exists."""

from pathlib import Path

import numpy as np
import pytest

from usvs.geometry import inverse, pose_error
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.world import probe_pose

ROOT = Path(__file__).resolve().parent.parent
from usvs.resources import SCENES_DIR  # noqa: E402

SHIPPED = sorted(SCENES_DIR.glob("**/*.yaml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENES_DIR).as_posix())
def test_shipped_scene_builds_at_its_initial_pose(path):
    scene = load_scene(path)
    exp = build_experiment(scene, path)
    oMs = inverse(scene.organ.pose_at(0.0)) @ probe_pose(exp.world)
    position, angle = pose_error(oMs, scene.initial.pose.matrix())
    assert position < 1e-5 and angle < 1e-4
    assert np.all(np.isfinite(exp.s_star)) and exp.s_star[4] > 0
    # the probe cuts the organ at the initial pose too
    assert exp.imaging.observe(inverse(oMs)).contour.shape[0] >= 10
