"""No ground truth in the servo path (B-mode and estimated modes; geometric mode is an oracle sensor).

- The probe motion the estimated L̂ and the drift term use is the robot's own estimate (flange kinematics ×
  the estimated calibration): a calibration error changes an estimated-mode run, none leaves it as it was.
"""

import numpy as np

from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.world import probe_pose

TINY = SCENES_DIR / "tiny"
CALIBRATION_ERROR = {"position_m": [0.005, 0.0, 0.0], "rotation_deg": [10.0, 0.0, 0.0]}


def _twists(name: str, overrides: dict, *, true_probe_motion: bool = False) -> np.ndarray:
    """The commanded twists (frames, 6) of a tiny run; true_probe_motion: the servo measures the probe's motion
    on the true probe site (the ground truth the robot does not have) instead of its own estimate."""
    path = TINY / name
    exp = build_experiment(load_scene(path, overrides), path)
    if true_probe_motion:
        exp.estimated_probe_pose = lambda: probe_pose(exp.world)
    return np.array([f.twist for f in run_loop(exp).frames])


def test_estimated_interaction_measures_the_probe_motion_with_the_estimated_calibration():
    estimated = {"servo.interaction": "estimated", "duration_s": 0.6, "convergence.tolerance": 1e-9}
    exact_calibration = _twists("ellipsoid_short.yaml", estimated)
    on_true_site = _twists("ellipsoid_short.yaml", estimated, true_probe_motion=True)
    np.testing.assert_allclose(exact_calibration, on_true_site, atol=1e-9)  # no calibration error: unchanged
    wrong = {**estimated, "probe.calibration_error": CALIBRATION_ERROR}
    believed = _twists("ellipsoid_short.yaml", wrong)
    true_site = _twists("ellipsoid_short.yaml", wrong, true_probe_motion=True)
    np.testing.assert_allclose(true_site, exact_calibration, atol=1e-9)  # the true site ignores the belief
    assert np.abs(believed - true_site).max() > 1e-4  # the robot's belief reaches L̂
