"""Cartesian motion limits of the probe in the IK, and the slow-down near arm singularities.

The probe's linear and angular speeds are bounded inside the IK's QP, where the motion is made: with J the
probe-site body Jacobian (6, 6) in {s} (rows v then ω, mink's order) and Δq the joint step of one control
period dt, the probe's twist step J·Δq must stay in the speed balls ‖J_v Δq‖ ≤ v_max·dt and
‖J_ω Δq‖ ≤ ω_max·dt. A ball is not a linear constraint; each is replaced by a polytope inscribed in it,
``|n_i · x| ≤ BALL_INSCRIBED_RATIO · r`` for the 21 directions n_i of a geodesic sphere (the 12 vertices of
an icosahedron and its 30 edge midpoints, up to sign): every vertex of the polytope lies in the ball of
radius r, and the polytope contains the ball of radius 0.934·r, so a twist the servo saturated at 90 % of
the limits is never clipped (its direction is kept), while a catch-up of the IK or a motion near a
singularity is. 42 two-sided rows (`twist_rows`) join the QP: as general constraints of daqp in the
direct backend, as the mink `Limit` `ProbeTwistLimit` in the mink one.

Near a singularity the IK can follow a twist only with fast joints: `SingularityGuard` scales the commanded
twist down (whole, so its direction is kept) as the condition number κ = σ_max/σ_min of J grows past
``slow_down`` towards ``hard_stop`` and stops it there — but only when the twist moves the probe towards
the singularity, like MoveIt Servo's slow-down and hard-stop thresholds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mink
import numpy as np

from usvs.sim import compiled


def _geodesic_directions() -> np.ndarray:
    """(21, 3) unit vectors: an icosahedron's 12 vertices and 30 edge midpoints on the sphere, one per ± pair."""
    p = (1.0 + np.sqrt(5.0)) / 2.0
    vertices = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                         [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    vertices /= np.linalg.norm(vertices, axis=1)[:, None]
    gap = np.linalg.norm(vertices[:, None] - vertices[None], axis=2)
    edge = gap[gap > 0].min()
    i, j = np.nonzero(np.triu(np.isclose(gap, edge)))
    points = np.vstack([vertices, vertices[i] + vertices[j]])
    points /= np.linalg.norm(points, axis=1)[:, None]
    kept: list[np.ndarray] = []
    for x in points:
        if not any(abs(abs(float(x @ y)) - 1.0) < 1e-9 for y in kept):
            kept.append(x)
    return np.array(kept)


BALL_DIRECTIONS = _geodesic_directions()
"""(21, 3) facet normals of the polytope inscribed in a speed ball (each facet pair ±n_i)."""
BALL_INSCRIBED_RATIO = 0.9341723589627156
"""Facet distance / ball radius at which every vertex of the polytope ``|BALL_DIRECTIONS · x| ≤ ratio``
lies on the unit ball (found by enumerating the vertices; tests/test_singularity.py checks it)."""


def twist_rows(jacobian: np.ndarray, dt: float, max_linear: float, max_angular: float) -> tuple[np.ndarray, np.ndarray]:
    """The speed polytopes as QP rows: (A (42, 6), b (42,)) with −b ≤ A·Δq ≤ b.

    Args:
        jacobian: (6, 6) probe-site body Jacobian in {s}, rows (v, ω), per rad of each joint.
        dt: control period, s; max_linear: m/s; max_angular: rad/s (the radii of the balls per second).

    Returns:
        A = [N J_v; N J_ω] with N = `BALL_DIRECTIONS`, and b = ratio · (v_max·dt, …, ω_max·dt, …).
    """
    n = len(BALL_DIRECTIONS)
    A = np.empty((2 * n, jacobian.shape[1]))
    np.matmul(BALL_DIRECTIONS, jacobian[:3], out=A[:n])
    np.matmul(BALL_DIRECTIONS, jacobian[3:], out=A[n:])
    b = np.empty(2 * n)
    b[:n] = BALL_INSCRIBED_RATIO * max_linear * dt
    b[n:] = BALL_INSCRIBED_RATIO * max_angular * dt
    return A, b


class ProbeTwistLimit(mink.Limit):
    """mink limit: the probe twist step J·Δq of one control period inside the speed polytopes (`twist_rows`).

    Args:
        site: the probe site's name; max_linear: m/s; max_angular: rad/s.

    ``jacobian`` holds the (6, 6) probe-site body Jacobian of the last call.
    """

    def __init__(self, site: str, max_linear: float, max_angular: float) -> None:
        if not (max_linear > 0.0 and max_angular > 0.0):
            raise ValueError(f"probe speed limits must be > 0, got {max_linear} m/s, {max_angular} rad/s")
        self.site, self.max_linear, self.max_angular = site, float(max_linear), float(max_angular)
        self.jacobian = np.zeros((6, 6))

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        r"""G·Δq ≤ h with G = [A; −A], h = [b; b] from `twist_rows` at the configuration's probe Jacobian."""
        self.jacobian = configuration.get_frame_jacobian(self.site, "site")
        A, b = twist_rows(self.jacobian, dt, self.max_linear, self.max_angular)
        return mink.Constraint(G=np.vstack([A, -A]), h=np.concatenate([b, b]))


def condition_number(jacobian: np.ndarray) -> float:
    """κ = σ_max/σ_min of the (6, 6) probe Jacobian (m and rad rows as they are; inf when singular).

    The singular values by one-sided Jacobi rotations, compiled (`usvs.sim.compiled.condition_number`: this runs
    every control tick, where LAPACK's dgesdd costs ~7 µs); a non-finite matrix raises ``np.linalg.LinAlgError`` as
    numpy's SVD does."""
    kappa = compiled.jitted(compiled.condition_number)(np.asarray(jacobian, dtype=float))
    if math.isnan(kappa):
        raise np.linalg.LinAlgError("SVD of a matrix with non-finite entries")
    return kappa


@dataclass(frozen=True)
class SingularityGuard:
    """Scale of the commanded twist near a singularity of the arm (MoveIt Servo's thresholds).

    Attributes:
        slow_down: κ above which a twist towards the singularity is slowed down (linearly in κ).
        hard_stop: κ at and above which a twist towards the singularity is stopped (> slow_down).
        probe_step_rad: joint step along the weakest direction used to tell towards from away.
    """

    slow_down: float = 20.0
    hard_stop: float = 40.0
    probe_step_rad: float = 1e-3

    def __post_init__(self) -> None:
        if not 1.0 <= self.slow_down < self.hard_stop:
            raise ValueError(f"need 1 <= slow_down < hard_stop, got {self.slow_down}, {self.hard_stop}")

    def scale(self, jacobian: np.ndarray, twist: np.ndarray, jacobian_at) -> float:
        """Factor in [0, 1] for the twist (6,) (v, ω) in {s} at the configuration of `jacobian` (6, 6).

        1 while κ ≤ slow_down or while the twist leads away from the singularity; else
        (hard_stop − κ)/(hard_stop − slow_down), clipped to [0, 1]. Towards or away: u, the left singular
        vector of σ_min, is the probe direction the arm is losing; a joint step along its right singular
        vector v moves the probe along +u. κ is compared at q ± ``probe_step_rad``·v (``jacobian_at(δq)``
        gives the Jacobian at q + δq; the symmetric test holds even when the step crosses the singularity):
        +u points to the singularity where κ is larger, and the twist approaches it when twist · (±u) > 0.
        On a tie (exactly singular) every twist counts as approaching.
        """
        kappa = condition_number(jacobian)
        if kappa <= self.slow_down:
            return 1.0
        U, _, Vt = np.linalg.svd(jacobian)
        step = self.probe_step_rad * Vt[-1]
        plus, minus = condition_number(jacobian_at(step)), condition_number(jacobian_at(-step))
        if plus != minus and float(twist @ U[:, -1]) * (plus - minus) <= 0.0:
            return 1.0
        return float(np.clip((self.hard_stop - kappa) / (self.hard_stop - self.slow_down), 0.0, 1.0))


class JointAccelerationLimit(mink.Limit):
    """mink limit: the joint step changes by at most a_max·dt² from the last one, |Δq − Δq_last| ≤ a_max·dt².

    Joint speed targets that jump make the position servos respond joint by joint with their own transient,
    so the probe moves in a direction the IK never chose. With ``last_step`` None (at rest after a resync,
    or a static solve) the limit is inactive.

    Args:
        max_acceleration: (nv,) rad/s² per joint (the model's dofs are the arm's hinges).
    """

    def __init__(self, max_acceleration: np.ndarray) -> None:
        self.max_acceleration = np.asarray(max_acceleration, dtype=float)
        if not np.all(self.max_acceleration > 0.0):
            raise ValueError(f"max_acceleration must be > 0 rad/s², got {self.max_acceleration}")
        self.last_step: np.ndarray | None = None

    def bounds(self, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(lower, upper) (nv,) on Δq, or None while inactive."""
        if self.last_step is None:
            return None
        change = self.max_acceleration * dt * dt
        return self.last_step - change, self.last_step + change

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float) -> mink.Constraint:
        r"""G·Δq ≤ h with G = [I; −I], h = [Δq_last + a·dt²; a·dt² − Δq_last]."""
        del configuration  # the bound depends on the last step only
        box = self.bounds(dt)
        if box is None:
            return mink.Constraint()
        eye = np.eye(len(self.max_acceleration))
        return mink.Constraint(G=np.vstack([eye, -eye]), h=np.concatenate([box[1], -box[0]]))
