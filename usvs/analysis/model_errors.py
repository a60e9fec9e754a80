"""The paper's modelling errors of the L̂ model (Section IV-A): semi-axes, organ orientation and position.

The estimated model is (axes·factors, sMo·ΔM), ΔM = (rotation, position) in {o}: the scene's convention
bMo_est = bMo_true·organ_pose_error. Lengths in metres, angles in radians.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from usvs.geometry import make_pose

# 50 % on each semi-axis, 30° between the true and the estimated organ orientation, 1 cm on each of the
# three position axes.
AXIS_ERROR = 0.5
ROTATION_ERROR = np.deg2rad(30.0)
POSITION_ERROR = 0.01
FIXED = "all, fixed (+50 %, 30°, +1 cm)"


def estimated_model(axes: np.ndarray, sMo: np.ndarray, axis_factors: Sequence[float] | np.ndarray = (1.0, 1.0, 1.0),
                    rotation: np.ndarray | None = None,
                    position: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(estimated axes (3,), estimated sMo (4, 4)): axes·factors and sMo·ΔM, ΔM = (rotation (3, 3),
    position (3,) m) in {o}."""
    dM = make_pose(np.eye(3) if rotation is None else rotation, position)
    return axes * np.asarray(axis_factors, float), sMo @ dM


def random_model_errors(rng: np.random.Generator) -> dict[str, dict]:
    """One random draw of each modelling error (kwargs of `estimated_model`): semi-axes each ×(1 ± 50 %),
    a 30° rotation about a random axis, ±1 cm on each position axis of {o}; "all three" combines the three,
    and `FIXED` is the deterministic (+50 %, 30° about (1, 1, 1)/√3, +1 cm) combination."""
    factors = 1.0 + AXIS_ERROR * rng.choice([-1.0, 1.0], size=3)
    axis = rng.normal(size=3)
    rotation = Rotation.from_rotvec(ROTATION_ERROR * axis / np.linalg.norm(axis)).as_matrix()
    position = POSITION_ERROR * rng.choice([-1.0, 1.0], size=3)
    fixed_rotation = Rotation.from_rotvec(ROTATION_ERROR * np.ones(3) / np.sqrt(3.0)).as_matrix()
    return {
        "axes ±50 %": {"axis_factors": factors},
        "rotation 30°": {"rotation": rotation},
        "position ±1 cm/axis": {"position": position},
        "all three": {"axis_factors": factors, "rotation": rotation, "position": position},
        FIXED: {
            "axis_factors": np.full(3, 1.0 + AXIS_ERROR),
            "rotation": fixed_rotation,
            "position": np.full(3, POSITION_ERROR),
        },
    }
