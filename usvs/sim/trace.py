"""What the closed loop records at each image frame: the data that `record` (Rerun) and
`report` (figure, summary) consume. Plain arrays, SI units, frames as in DESIGN.md."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameRecord:
    """One image frame of the closed loop.

    Attributes:
        index: image frame number, from 0.
        t: simulated time in seconds.
        wMs: (4, 4) true probe pose in the world frame.
        wMo: (4, 4) true organ pose in the world frame (moves only in moving-organ scenes).
        q: (6,) joint angles in radians.
        contour: (N, 2) current section contour in {s}, metres; None when the section is lost.
        s: (5,) current features (xg, yg, α, l1, a) in m, m, rad, m, m²; NaN when lost.
        error: (5,) feature error s − s* with α wrapped; NaN when lost.
        error_norm: scaled error norm of the features the servo uses (DESIGN.md SCALE, and
            `usvs.vision.features6.SCALE6` with the sixth feature); NaN when lost.
        twist: (6,) commanded probe twist (vx, vy, vz, ωx, ωy, ωz) in {s}, m/s and rad/s.
        measured_twist: (6,) achieved probe twist over the last frame interval, same units.
        condition: condition number of the L̂ used at this frame (NaN when lost).
        image: (H, W) uint8 B-mode image, or None in geometric mode.
        sixth_error: error χ − χ* of the sixth feature (dimensionless) when the servo uses it, else NaN.
        interaction_error: relative error ‖(L̂ − L)/SCALE‖_F / ‖L/SCALE‖_F of the L̂ used against the
            exact L (boundary form with the true normals), when it was computed (recording on and a
            model other than the exact one); NaN otherwise.
    """

    index: int
    t: float
    wMs: np.ndarray
    wMo: np.ndarray
    q: np.ndarray
    contour: np.ndarray | None
    s: np.ndarray
    error: np.ndarray
    error_norm: float
    twist: np.ndarray
    measured_twist: np.ndarray
    condition: float
    image: np.ndarray | None = None
    interaction_error: float = float("nan")
    sixth_error: float = float("nan")
