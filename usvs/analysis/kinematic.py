"""The kinematic servo of the benchmarks: the moment-based control law on a mesh with no robot.

The probe is moved exactly by the commanded twist: sMo ← exp(−v·dt)·sMo (v in {s}, m/s and rad/s), with
v = −λ·L̂⁺·(s − s*) from `usvs.vision.servo.control_twist` and L̂ the mean of the current and the desired
interaction matrices (both exact, from the true normals). Used to map the convergence domain of a feature
set without the arm's dynamics.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from usvs.geometry import twist_exp
from usvs.imaging.section import section
from usvs.vision.features import feature_error, wrap_half_pi
from usvs.vision.servo import ServoLaw, control_twist

#: (contour (N, 2) m, normals (N, 3)) → (features s (k,), interaction matrix L (k, 6)).
FeatureModel = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class KinematicServo:
    """law: the control law (eq 28); dt_s: image period (s); steps: images at most; converged: the scaled
    error norm ‖e/scale‖ at which the servo stops."""

    law: ServoLaw = field(default_factory=lambda: ServoLaw(gain=2.0, inverse="pinv"))
    dt_s: float = 0.04  # 25 Hz
    steps: int = 250  # 10 s
    converged: float = 1e-6


def servo_error(s: np.ndarray, s_star: np.ndarray, angle_sixth: bool = False) -> np.ndarray:
    """s − s* (5,) or (6,) with α wrapped modulo π, and the sixth feature wrapped too when it is an angle
    defined modulo π (`angle_sixth`)."""
    e = np.append(feature_error(s[:5], s_star[:5]), s[5:] - s_star[5:])
    if angle_sixth:
        e[5] = wrap_half_pi(float(e[5]))
    return e


def kinematic_servo(mesh: trimesh.Trimesh, sMo: np.ndarray, s_star: np.ndarray, L_star: np.ndarray,
                    model: FeatureModel, scale: np.ndarray, *, angle_sixth: bool = False,
                    servo: KinematicServo | None = None) -> tuple[np.ndarray, float]:
    """Run the kinematic closed loop from sMo (4, 4) towards the features s_star (desired L: L_star).

    model: features and L of a section; scale: (k,) feature scales (convergence test and row scaling).
    Returns (final sMo, final scaled error norm; inf when the section was lost or split)."""
    servo = servo or KinematicServo()
    norm = math.inf
    for _ in range(servo.steps):
        sec = section(mesh, sMo)
        if sec is None or sec.n_loops != 1:
            return sMo, math.inf
        s, L = model(sec.contour, sec.normals)
        e = servo_error(s, s_star, angle_sixth)
        norm = float(np.linalg.norm(e / scale))
        if norm < servo.converged:
            break
        out = control_twist(0.5 * (L + L_star), e, servo.law, scale=scale)
        sMo = twist_exp(-out.twist * servo.dt_s) @ sMo
    return sMo, norm
