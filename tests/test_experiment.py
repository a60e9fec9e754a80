"""Every shipped scene builds: the model compiles, IK reaches the initial pose, the desired image exists."""

from pathlib import Path

import numpy as np
import pytest

from usvs.geometry import inverse, pose_error
from usvs.output.summary import summary
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.world import probe_pose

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


MENAGERIE_ARM = {
    "robot.model": str(Path(__file__).parent / "data" / "ur5e_menagerie_style.xml"),
    "robot.joints": ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
                     "wrist_3_joint"],
    "robot.flange_site": "attachment_site",
    "robot.home_keyframe": "ready",
    "robot.probe_offset": {"position_m": [0.0, 0.0, 0.15], "rotation_deg": [90.0, 0.0, 0.0]},
}


def test_a_second_arm_with_other_names_runs_the_scene_like_the_default_arm():
    """A Menagerie-named UR5e (no probe site: the scene attaches it to the flange) runs the tiny scene; with
    the same kinematics and gains as the default arm it gives the same run (to 0.1 µm: its actuators are
    listed in another order, so MuJoCo sums in another order)."""
    path = SCENES_DIR / "tiny" / "ellipsoid_boundary.yaml"
    runs = {}
    for name, overrides in (("default", {}), ("menagerie", MENAGERIE_ARM)):
        exp = build_experiment(load_scene(path, {**overrides, "duration_s": 1.0}), path)
        runs[name] = summary(exp, run_loop(exp))
    assert runs["menagerie"]["status"] == runs["default"]["status"]
    assert runs["menagerie"]["frames"] == runs["default"]["frames"]
    assert runs["menagerie"]["error_norm_final"] < 0.5 * runs["menagerie"]["error_norm_initial"]
    np.testing.assert_allclose(runs["menagerie"]["s_final"], runs["default"]["s_final"], rtol=1e-5, atol=1e-7)
