"""What the closed loop records at each image frame: the data that `record` (Rerun) and
`report` (figure, summary) consume. Plain arrays, SI units, frames as in docs/design.md. Built with
keywords; the feature vectors follow the run's feature set (`usvs.vision.feature_set`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class FrameRecord:
    """One image frame of the closed loop.

    Attributes:
        index: image frame number, from 0.
        t: simulated time in seconds.
        wMs: (4, 4) true probe pose in the world frame.
        wMo: (4, 4) true organ pose in the world frame (moves only in moving-organ scenes).
        q: (6,) joint angles in radians.
        contour: (N, 2) current section contour in {s}, metres; None when the section is lost.
        s: (k,) current features of the run's feature set, in its order and SI units (the paper's set:
            xg, yg, α, l1, a in m, m, rad, m, m²); NaN when lost.
        error: (k,) feature error s − s* with angles wrapped; NaN when lost.
        error_norm: scaled error norm ‖(s − s*)/scale‖ with the feature set's scales; NaN when lost.
        twist: (6,) commanded probe twist (vx, vy, vz, ωx, ωy, ωz) in {s}, m/s and rad/s.
        measured_twist: (6,) achieved twist over the last frame interval, same units, of the frame the twist is
            commanded for (the probe frame the robot believes in: {s} itself without a calibration error).
        condition: condition number of the L̂ used at this frame (NaN when lost).
        image: (H, W) uint8 B-mode image, or None in geometric mode.
        interaction_error: relative error ‖(L̂ − L)/SCALE‖_F / ‖L/SCALE‖_F of the L̂ used against the
            exact L (boundary form with the true normals), when it was computed (recording on and a
            model other than the exact one); NaN otherwise.
        loop_event: "SPLIT", "MERGE" or "SWITCH" when the followed loop of a multi-loop section changed since
            the last image (this frame's twist is then zero, `usvs.sim.step.LOOP_DISCONTINUITIES`); else None.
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
    loop_event: str | None = None
