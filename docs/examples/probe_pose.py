"""Probe poses oMs for a scene file, from how a sonographer would describe them (docs/your_own_scene.md).

``python docs/examples/probe_pose.py`` prints the desired and initial poses of kidney_phantom.yaml. The probe
first looks straight down into an organ whose frame is world-aligned (rotation_deg [-90, 0, 0]: x_s = x_o,
depth y_s = −z_o, image-plane normal z_s = +y_o, so the image is the organ's x–z plane), then turns about
the organ's vertical axis z_o and tilts about its own lateral axis x_s; its face sits `standoff_m` from the
organ centre along the depth axis, and the image plane is moved `offset_m` along its normal (a plane through
the centre, or a plane of symmetry, leaves out-of-plane rows of L_s at zero and the servo stalls).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

LOOK_DOWN = Rotation.from_rotvec([-90.0, 0.0, 0.0], degrees=True)
# kidney_phantom.yaml's poses, as described in docs/your_own_scene.md (angles in degrees, lengths in metres).
DESIRED = {"turn_deg": 30.0, "tilt_deg": 20.0, "standoff_m": 0.045, "offset_m": 0.004}
INITIAL = {"turn_deg": 38.0, "tilt_deg": 12.0, "standoff_m": 0.047, "offset_m": 0.001, "lateral_m": 0.005}


def probe_pose(turn_deg: float, tilt_deg: float, standoff_m: float, offset_m: float,
               lateral_m: float = 0.0) -> tuple[list[float], list[float]]:
    """oMs as a scene's (position_m, rotation_deg), rounded to 0.1 mm and 0.1°.

    turn_deg: about the organ's z axis; tilt_deg: about the probe's x axis (lateral); standoff_m: the face
    from the organ centre along −y_s (m); offset_m: the image plane from the centre along z_s (m);
    lateral_m: the face moved along x_s (m).
    """
    turn = Rotation.from_euler("z", turn_deg, degrees=True)
    oRs = turn * LOOK_DOWN * Rotation.from_euler("x", tilt_deg, degrees=True)
    x_s, y_s, z_s = oRs.as_matrix().T
    position = -standoff_m * y_s + offset_m * z_s + lateral_m * x_s
    return np.round(position, 4).tolist(), np.round(oRs.as_rotvec(degrees=True), 1).tolist()


if __name__ == "__main__":
    print("desired:", probe_pose(**DESIRED))
    print("initial:", probe_pose(**INITIAL))
