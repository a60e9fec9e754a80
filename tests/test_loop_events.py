"""Loop tracking in the loop: the geometric sensor follows the loop of the desired image on a multi-loop organ,
and a split, merge or switch gives a zero twist for that frame, restarts the convergence streak, and the servo
resumes on the followed loop."""

import numpy as np

from usvs.geometry import inverse, make_pose
from usvs.imaging.organs import ORGAN_KINDS, build_organ_mesh
from usvs.imaging.section import section, section_loops
from usvs.imaging.sensors import IMAGING_MODES, GeometricImaging, Observation
from usvs.imaging.tracking import TrackEvent
from usvs.output.summary import summary, warnings
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop

TWO_LOBES = make_pose(None, (0.0, -0.05, -0.006))
"""oMs of a horizontal cut through the tiny liver's two lobes, the section in front of the probe (y > 0)."""
TINY = SCENES_DIR / "tiny" / "ellipsoid_boundary.yaml"


def test_the_geometric_sensor_follows_the_target_loop_not_the_largest():
    liver = build_organ_mesh(load_scene(TINY, {"organ.type": "liver_tiny", "organ.semi_axes_m": None,
                                               "organ.resolution_m": None}).organ)
    loops = sorted((s for s in section_loops(liver, inverse(TWO_LOBES)) if s.area > 0), key=lambda s: s.area)
    assert len(loops) >= 2
    smaller, largest = loops[0], section(liver, inverse(TWO_LOBES))
    assert np.isclose(largest.area, loops[-1].area) and smaller.area < largest.area
    sensor = GeometricImaging(liver, 0.12, 0.12, target=smaller)
    nudged = TWO_LOBES @ make_pose(None, (0.0005, 0.0, 0.0003))
    first, second = sensor.observe(inverse(TWO_LOBES)), sensor.observe(inverse(nudged))
    assert np.isclose(first.true_section.area, smaller.area) and first.loop_event is TrackEvent.NONE
    assert abs(second.true_section.area - smaller.area) < 0.2 * smaller.area and second.loop_event is TrackEvent.NONE
    assert ORGAN_KINDS.get("liver_tiny").multi_loop and not ORGAN_KINDS.get("heart").multi_loop


class SwitchAtFrame(GeometricImaging):
    """The geometric sensor, with a loop switch reported at one image (as a tracker would on a real switch)."""

    switch_at = 6
    images = 0

    def observe(self, sMo: np.ndarray) -> Observation:
        obs = super().observe(sMo)
        type(self).images += 1
        if type(self).images == self.switch_at + 2:  # +1: the desired image at build time, +1: frames from 0
            return Observation(obs.contour, obs.normals, obs.image, obs.true_section, TrackEvent.SWITCH)
        return obs


def test_a_loop_switch_gives_a_zero_twist_frame_and_the_servo_resumes():
    with IMAGING_MODES.scoped():
        IMAGING_MODES.register("switch_at_frame", SwitchAtFrame)
        SwitchAtFrame.images = 0
        exp = build_experiment(load_scene(TINY, {"imaging.mode": "switch_at_frame", "duration_s": 1.0,
                                                 "convergence.tolerance": 1e-9}), TINY)
        result = run_loop(exp)
    k = SwitchAtFrame.switch_at
    frames = result.frames
    assert frames[k].loop_event == "SWITCH" and np.all(frames[k].twist == 0.0)
    assert np.all(np.isfinite(frames[k].s)) and np.isnan(frames[k].condition)
    assert np.linalg.norm(frames[k - 1].twist) > 0 and np.linalg.norm(frames[k + 1].twist) > 0
    assert all(f.loop_event is None for i, f in enumerate(frames) if i != k)
    out = summary(exp, result)
    assert out["loop_events"] == {"SPLIT": 0, "MERGE": 0, "SWITCH": 1}
    assert any("switch ×1" in w for w in warnings(out))
    assert out["frames"] == len(frames) and result.status == "timeout"
