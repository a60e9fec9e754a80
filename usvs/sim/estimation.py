"""The pose estimate the paper's L̂ needs (eq 27): sMo = (bMe·eMs)⁻¹·bMo.

bMe comes from forward kinematics, eMs from the probe calibration (possibly wrong: the scene's
calibration error), and bMo is a rough, constant estimate of the organ pose given in the scene file:
the source of the paper's "pose estimation errors". Optional Gaussian noise on the estimate models a
jittery tracker. The robot base is the world frame here ({b} = {w}).
"""

from __future__ import annotations

import numpy as np

from usvs.geometry import inverse, pose_from_rotvec


class PoseEstimator:
    """sMo estimates from the flange pose (eq 27).

    Args:
        eMs: (4, 4) the probe calibration the estimator believes in.
        bMo: (4, 4) the estimated organ pose in the base frame.
        position_noise_m: std of Gaussian noise on each axis of the estimated position, metres.
        rotation_noise_rad: std of Gaussian noise on each component of a rotation vector applied to
            the estimate, radians.
        rng: random generator for the noise.
    """

    def __init__(
        self,
        eMs: np.ndarray,
        bMo: np.ndarray,
        *,
        position_noise_m: float = 0.0,
        rotation_noise_rad: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.eMs = np.asarray(eMs, float)
        self.bMo = np.asarray(bMo, float)
        self.position_noise_m = float(position_noise_m)
        self.rotation_noise_rad = float(rotation_noise_rad)
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def probe_pose(self, bMe: np.ndarray) -> np.ndarray:
        """Estimated bMs = bMe·eMs (4, 4)."""
        return bMe @ self.eMs

    def sMo(self, bMe: np.ndarray) -> np.ndarray:
        """Estimated organ pose in the probe frame (4, 4), eq 27, with the configured noise."""
        estimate = inverse(self.probe_pose(bMe)) @ self.bMo
        if self.position_noise_m > 0.0 or self.rotation_noise_rad > 0.0:
            noise = pose_from_rotvec(
                self.rng.normal(0.0, self.position_noise_m, 3), self.rng.normal(0.0, self.rotation_noise_rad, 3)
            )
            estimate = estimate @ noise
        return estimate
