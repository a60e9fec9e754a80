"""Motion limits measured: the largest probe and joint speeds of runs, each against its limit.

The runs: every shipped scene (for a short duration), two singular starts of the tiny scene (the elbow
straight, q3 = 0; the wrist aligned, q5 = 0) with the organ moved under the probe so the image is the
tiny scene's, and gain sweeps on the tiny scene and (3 s) on ellipsoid_exact. The speeds are the safety
monitor's maxima over every physics step (`usvs.sim.monitor.SafetyMonitor`: probe site velocity in {s},
joint speeds |q̇|), so they are the measured motion, not the commanded one. ``settling`` runs the arm
with a zero twist from its start: the probe must stay at rest.

.. code-block:: python

    from usvs.analysis.limits import measure_all
    rows = measure_all(duration_s=2.0)            # {run name: row}; row["max_probe_speed_m_s"], ...
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from usvs.geometry import inverse, twist_log
from usvs.output.summary import summary
from usvs.resources import SCENES_DIR
from usvs.scene import load_scene
from usvs.sim.driver import ArmDriver
from usvs.sim.experiment import build_experiment
from usvs.sim.loop import run_loop
from usvs.sim.monitor import SafetyMonitor
from usvs.sim.robot import ProbeIK
from usvs.sim.world import build_world

TINY = SCENES_DIR / "tiny" / "ellipsoid_short.yaml"
"""The tiny scene of the singular starts, the gain sweep and the settling."""
ELBOW_STRAIGHT_Q = (-0.5418, -1.3432, 0.0, 1.2821, -1.2039, -1.4306)
"""rad, the start of issue 12 with the elbow straight (q3 = 0: the arm at the edge of its workspace)."""
GAINS = (0.1, 0.5, 1.5, 5.0, 15.0, 50.0)
"""λ (1/s) of the gain sweeps."""
SPEED_KEYS = ("max_probe_speed_m_s", "max_probe_angular_speed_rad_s", "max_joint_speed_rad_s")


def _pose_field(T: np.ndarray) -> dict:
    """A scene `Pose` mapping (position_m, θu rotation_deg) of a (4, 4) pose."""
    xi = twist_log(T)
    return {"position_m": T[:3, 3].tolist(), "rotation_deg": np.degrees(xi[3:]).tolist()}


def start_at_joints(path: str | Path, q0: np.ndarray) -> dict:
    """Overrides starting the scene's arm at joints q0 (6,) rad with the organ moved under the probe.

    The organ pose becomes wMo = wMs(q0) · (oMs_initial)⁻¹, so the probe sees the scene's initial image
    (and the desired pose keeps its place relative to the organ) while the arm starts at q0.
    """
    scene = load_scene(path)
    box = trimesh.creation.box((0.01, 0.01, 0.01))  # the kinematics need a world, not the organ
    world = build_world(box, np.eye(4), scene.robot.arm_config(), physics_dt=scene.rates.physics_dt_s)
    wMs = ProbeIK(world).forward(np.asarray(q0, float))
    wMo = wMs @ inverse(scene.initial.pose.matrix())
    return {"organ.pose": _pose_field(wMo), "initial.pose": None, "initial.joints_rad": [float(x) for x in q0]}


def wrist_aligned_q(path: str | Path = TINY) -> np.ndarray:
    """The scene's IK start with the wrist aligned (q5 = 0): joints 4 and 6 coaxial."""
    exp = build_experiment(load_scene(path), path)
    q = exp.q_initial.copy()
    q[4] = 0.0
    return q


def measure_run(path: str | Path, overrides: dict | None = None) -> dict:
    """One headless run: status, message, the monitor's maxima and counters, and the limits."""
    scene = load_scene(path, {**(overrides or {}), "record.enabled": False})
    exp = build_experiment(scene, path)
    out = summary(exp, run_loop(exp))
    row = {key: out[key] for key in SPEED_KEYS}
    row.update(
        status=out["status"], message=out["message"], sim_time_s=out.get("sim_time_s"),
        convergence_time_s=out.get("convergence_time_s"), error_norm_final=out.get("error_norm_final"),
        limit_linear_m_s=scene.servo.max_linear_speed_m_s, limit_angular_rad_s=scene.servo.max_angular_speed_rad_s,
        limit_joint_rad_s=float(np.max(exp.ik.max_joint_speed)),
        violations=out["speed_limit_violations"] + out["joint_speed_limit_violations"] + out["joint_limit_violations"],
    )
    return row


def settling_speed(path: str | Path = TINY, duration_s: float = 0.5) -> dict:
    """The monitor's maxima while the arm is held from its start with a zero twist (the start at rest)."""
    scene = load_scene(path)
    exp = build_experiment(scene, path)
    monitor = SafetyMonitor(exp.world, scene.servo.max_linear_speed_m_s, scene.servo.max_angular_speed_rad_s,
                            exp.ik.max_joint_speed)
    arm = ArmDriver(exp, monitor)
    stop = None
    for _ in range(round(duration_s * scene.rates.image_hz)):
        stop = arm.hold(np.zeros(6))
        if stop is not None:  # a protective stop while at rest: the row says so
            break
    row = {key: value for key, value in monitor.summary().items() if key in SPEED_KEYS}
    row["status"] = "settled" if stop is None else stop.status
    if stop is not None:
        row["message"] = stop.message
    return row


def measure_all(duration_s: float | None = 2.0, scenes: list[str] | None = None) -> dict[str, dict]:
    """Every row: shipped scenes (`duration_s` each; None: their own), the singular starts, the gain sweep on
    the tiny scene and its settling."""
    rows: dict[str, dict] = {}
    shipped = sorted(SCENES_DIR.glob("*.yaml")) if scenes is None else [SCENES_DIR / f"{s}.yaml" for s in scenes]
    for path in shipped:
        rows[path.stem] = measure_run(path, None if duration_s is None else {"duration_s": duration_s})
    rows["tiny elbow straight (q3 = 0)"] = measure_run(TINY, start_at_joints(TINY, np.array(ELBOW_STRAIGHT_Q)))
    rows["tiny wrist aligned (q5 = 0)"] = measure_run(TINY, start_at_joints(TINY, wrist_aligned_q()))
    for gain in GAINS:
        rows[f"tiny λ = {gain:g}"] = measure_run(TINY, {"servo.gain": gain})
    far = SCENES_DIR / "ellipsoid_exact.yaml"  # a start far from the goal: the servo saturates at high gains
    for gain in GAINS:
        rows[f"ellipsoid_exact λ = {gain:g} (3 s)"] = measure_run(far, {"servo.gain": gain, "duration_s": 3.0})
    rows["tiny settling (zero twist)"] = settling_speed()
    return rows


def print_rows(rows: dict[str, dict]) -> None:
    """One line per run: each maximum against its limit, the violation count and the status."""
    print(f"{'run':<38}{'probe m/s':>18}{'probe rad/s':>16}{'joint rad/s':>16}{'viol':>7}  status (at s, final error)")
    for name, row in rows.items():
        lin = f"{row['max_probe_speed_m_s']:.4f}/{row.get('limit_linear_m_s', float('nan')):.3g}"
        ang = f"{row['max_probe_angular_speed_rad_s']:.3f}/{row.get('limit_angular_rad_s', float('nan')):.3g}"
        joint = f"{row['max_joint_speed_rad_s']:.3f}/{row.get('limit_joint_rad_s', float('nan')):.3g}"
        status = row.get("status", "")
        if row.get("convergence_time_s") is not None:
            status += f" ({row['convergence_time_s']:.2f} s"
            status += f", {row['error_norm_final']:.3g})" if row.get("error_norm_final") is not None else ")"
        print(f"{name:<38}{lin:>18}{ang:>16}{joint:>16}{row.get('violations', ''):>7}  {status}")
