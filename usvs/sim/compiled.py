"""The control tick's small-matrix arithmetic: written once, as plain Python loops, and compiled by numba for the loop.

Every control tick (250 Hz) runs a few dozen operations on 6-vectors and 6 × 6 matrices: the IK's QP terms and its
Cholesky fast path (`usvs.sim.robot.ProbeIK.step`), the probe's body Jacobian, the condition number of the
singularity guard (`usvs.sim.motion_limits.condition_number`), the safety check of every physics step
(`usvs.sim.monitor.SafetyMonitor`). As numpy calls, each costs its ~1 µs of call overhead, far more than its
arithmetic; compiled, the whole set costs a few µs.

Each kernel here is one plain function (loops on float64 numpy arrays, no numpy calls but ``math``): `jitted`
returns it compiled by ``numba.njit(cache=True)`` (numba is imported then, on the first tick, not at ``import
usvs`` nor before the first frame; the machine code is cached next to this file, so later processes load it in
milliseconds). The same function also runs uncompiled where a compile would not pay (the static IK at build time,
a handful of solves): without fast-math both give the same floats, bit for bit (tests/test_compiled.py).

Layouts: vectors (6,) float64, matrices (6, 6) C-ordered, rows (v, ω) for twists and Jacobians (mink's order).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

QP_INFEASIBLE, QP_NEEDS_SOLVER = 0, 1
"""`qp_terms`' answers: the bounds contradict each other (lower > upper for some joint), or the QP is assembled."""
_DAMPING = 1e-12
"""mink.solve_ik's default global damping, added to the QP's diagonal."""

_JITTED: dict[Callable, Callable] = {}


def jitted(kernel: Callable) -> Callable:
    """`kernel` (one of this module's functions) compiled by ``numba.njit(cache=True)``: compiled, or loaded from
    numba's cache, on the first call with a new argument type; numba is imported on the first use."""
    compiled = _JITTED.get(kernel)
    if compiled is None:
        import numba  # (here: importing numba costs ~0.3 s, only the loop needs it)

        compiled = _JITTED[kernel] = numba.njit(cache=True)(kernel)
    return compiled


def numba_loaded() -> bool:
    """Whether `jitted` has imported numba already in this process (then a compile costs only its cache load)."""
    return bool(_JITTED)


def compiled_if_loaded(kernel: Callable) -> Callable:
    """`kernel` compiled (`jitted`) once numba is loaded, else `kernel` itself (the same floats either way)."""
    return jitted(kernel) if numba_loaded() else kernel


def body_jacobian(world_jacobian: np.ndarray, xmat: np.ndarray, out: np.ndarray) -> None:
    """out (6, 6) ← the frame's body Jacobian: both row blocks of MuJoCo's jacobian (6, nv=6; rows linear, angular,
    world-aligned, as ``mj_jacSite`` gives them) rotated into the frame, Rᵀ·J_v and Rᵀ·J_ω, with R = xmat (9,)
    row-major (mink's ``Configuration.get_frame_jacobian``: the adjoint of the inverse rotation)."""
    for block in (0, 3):
        for i in range(3):
            for j in range(6):
                out[block + i, j] = (xmat[i] * world_jacobian[block, j] + xmat[3 + i] * world_jacobian[block + 1, j]
                                     + xmat[6 + i] * world_jacobian[block + 2, j])


def qp_terms(q: np.ndarray, jacobian: np.ndarray, jlog: np.ndarray, error: np.ndarray, frame_cost: np.ndarray,
             frame_gain: float, frame_lm: float, posture_cost: np.ndarray, posture_target: np.ndarray,
             posture_gain: float, posture_lm: float, limit_gain: float, box: np.ndarray, H: np.ndarray,
             vectors: np.ndarray) -> int:
    """The differential IK's QP min ½ΔqᵀHΔq + cᵀΔq, lower ≤ Δq ≤ upper, as ``mink.solve_ik`` stacks it (hinges).

    Frame task (mink ``FrameTask``): Jacobian −jlog·J, error e (its residual by mink's Lie operations: J (6, 6) the
    body Jacobian, jlog (6, 6) = ``se3_jlog(target⁻¹·frame)``, e (6,) = ``se3_rminus(target, frame)``), cost w_f
    (6,), gain g_f, LM damping λ_f: W = w_f ⊙ (−jlog·J), ẽ = w_f ⊙ (−g_f·e), μ = λ_f·‖ẽ‖². Posture task
    (``PostureTask``, identity Jacobian): cost c_p (6,; zeros: no posture task), target q_home (6,), gain g_p, LM
    damping λ_p, error p = g_p·(q − q_home). Then H = WᵀW + diag(c_p²) + (μ + λ_p·Σc_p²p² + 10⁻¹²)·I and
    c = −Wᵀẽ + c_p²·p.

    box (5, 6): g·q_min, g·q_max (g the ``ConfigurationLimit`` gain `limit_gain`), the step bound (``VelocityLimit``:
    v_max·dt), and the centre m and half-width a of more bounds on Δq (rows 3, 4: ``JointAccelerationLimit``, the
    last step and a_max·dt²; a = inf when none). The bounds:
    max(−step, g·q_min − g·q, m − a) ≤ Δq ≤ min(step, g·q_max − g·q, m + a).

    Writes H (6, 6) and vectors (3, 6): c, lower, upper. Returns `QP_INFEASIBLE` when a lower bound exceeds its
    upper one, else `QP_NEEDS_SOLVER`.
    """
    W = np.empty((6, 6))
    weighted_error = np.empty(6)
    mu = 0.0
    for i in range(6):
        cost = frame_cost[i]
        weighted_error[i] = cost * (-frame_gain * error[i])
        mu += weighted_error[i] * weighted_error[i]
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += jlog[i, k] * jacobian[k, j]
            W[i, j] = cost * -s
    mu = frame_lm * mu + _DAMPING
    posture_error = np.empty(6)
    spread = 0.0
    posture_cost_sq = np.empty(6)
    for i in range(6):
        posture_cost_sq[i] = posture_cost[i] * posture_cost[i]
        posture_error[i] = (q[i] - posture_target[i]) * posture_gain
        spread += posture_cost_sq[i] * (posture_error[i] * posture_error[i])
    if posture_lm > 0.0:
        mu += posture_lm * spread
    feasible = True
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += weighted_error[k] * W[k, i]
        vectors[0, i] = -s + posture_cost_sq[i] * posture_error[i]
        for j in range(i, 6):
            s = 0.0
            for k in range(6):
                s += W[k, i] * W[k, j]
            H[i, j] = H[j, i] = s
        H[i, i] += posture_cost_sq[i] + mu
        gq = limit_gain * q[i]
        vectors[1, i] = max(-box[2, i], box[0, i] - gq, box[3, i] - box[4, i])
        vectors[2, i] = min(box[2, i], box[1, i] - gq, box[3, i] + box[4, i])
        feasible = feasible and vectors[1, i] <= vectors[2, i]
    return QP_NEEDS_SOLVER if feasible else QP_INFEASIBLE


def unconstrained_if_feasible(H: np.ndarray, vectors: np.ndarray, jacobian: np.ndarray, directions: np.ndarray,
                              linear_bound: float, angular_bound: float, x: np.ndarray) -> bool:
    """x (6,) ← −H⁻¹c by Cholesky, and whether it solves the QP of `qp_terms`: True when H (6, 6) is positive
    definite and x satisfies lower ≤ x ≤ upper (vectors (3, 6): c, lower, upper) and, for the probe twist step
    J·x (jacobian (6, 6)), |n·(J·x)_v| ≤ linear_bound and |n·(J·x)_ω| ≤ angular_bound for every row n of
    directions (k, 3) (`usvs.sim.motion_limits.twist_rows`' polytopes; inf bounds: no twist limit). H being
    positive definite, the unconstrained minimiser is then the constrained one; False: a limit would be violated
    (or H is not positive definite), the QP needs its solver."""
    L = np.empty((6, 6))
    for j in range(6):
        s = H[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, 6):
            s = H[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    for i in range(6):  # L·y = −c, then Lᵀ·x = y
        s = -vectors[0, i]
        for k in range(i):
            s -= L[i, k] * x[k]
        x[i] = s / L[i, i]
    for i in range(5, -1, -1):
        s = x[i]
        for k in range(i + 1, 6):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    for i in range(6):
        if not (vectors[1, i] <= x[i] <= vectors[2, i]):
            return False
    if math.isinf(linear_bound) and math.isinf(angular_bound):
        return True
    step = np.empty(6)
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += jacobian[i, k] * x[k]
        step[i] = s
    for n in range(directions.shape[0]):
        v = directions[n, 0] * step[0] + directions[n, 1] * step[1] + directions[n, 2] * step[2]
        w = directions[n, 0] * step[3] + directions[n, 1] * step[4] + directions[n, 2] * step[5]
        if abs(v) > linear_bound or abs(w) > angular_bound:
            return False
    return True


def condition_number(jacobian: np.ndarray) -> float:
    """κ = σ_max/σ_min of a (6, 6) matrix (inf when singular), the singular values by one-sided Jacobi rotations
    (Hestenes: orthogonalise the columns pairwise until every pair is orthogonal to machine precision; the
    singular values are then the column norms, to high relative accuracy); NaN when an entry is not finite."""
    A = jacobian.copy()
    for i in range(6):
        for j in range(6):
            if not math.isfinite(A[i, j]):
                return math.nan
    for _ in range(60):
        rotated = False
        for i in range(5):
            for j in range(i + 1, 6):
                alpha = beta = gamma = 0.0
                for k in range(6):
                    alpha += A[k, i] * A[k, i]
                    beta += A[k, j] * A[k, j]
                    gamma += A[k, i] * A[k, j]
                if abs(gamma) <= 1e-15 * math.sqrt(alpha * beta) or gamma == 0.0:
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = math.copysign(1.0, zeta) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                cos = 1.0 / math.sqrt(1.0 + t * t)
                sin = cos * t
                for k in range(6):
                    a, b = A[k, i], A[k, j]
                    A[k, i], A[k, j] = cos * a - sin * b, sin * a + cos * b
        if not rotated:
            break
    largest, smallest = 0.0, math.inf
    for j in range(6):
        s = 0.0
        for k in range(6):
            s += A[k, j] * A[k, j]
        largest, smallest = max(largest, s), min(smallest, s)
    return math.sqrt(largest) / math.sqrt(smallest) if smallest > 0.0 else math.inf


def condition_surely_at_most(jacobian: np.ndarray, bound: float) -> bool:
    """A cheap sufficient test of κ(jacobian) ≤ bound for a (6, 6) matrix (`condition_number`'s κ, the singularity
    guard's first test): True only when the Gram matrix G = JᵀJ has λ_max(G) ≤ r (r its largest absolute row sum,
    a bound on every eigenvalue) and G − (r/bound²)·I is positive definite (its Cholesky factorisation succeeds), so
    σ_min² ≥ r/bound² ≥ σ_max²/bound². False: undecided (κ may still be ≤ bound; compute it). Call it with a bound a
    few percent below the threshold that matters: the test's rounding (~1e-15 relative) then cannot flip a
    decision. A non-finite entry gives False."""
    G = np.empty((6, 6))
    r = 0.0
    for i in range(6):
        row = 0.0
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += jacobian[k, i] * jacobian[k, j]
            G[i, j] = s
            row += abs(s)
        r = max(r, row)
    if not (math.isfinite(r) and r > 0.0):
        return False
    shift = r / (bound * bound)
    for j in range(6):  # Cholesky of G − shift·I, in place in the lower triangle
        s = G[j, j] - shift
        for k in range(j):
            s -= G[j, k] * G[j, k]
        if not s > 0.0:
            return False
        G[j, j] = math.sqrt(s)
        for i in range(j + 1, 6):
            s = G[i, j]
            for k in range(j):
                s -= G[i, k] * G[j, k]
            G[i, j] = s / G[j, j]
    return True


def joint_targets(q_target: np.ndarray, qdot_target: np.ndarray, servo_lag: np.ndarray, last_ctrl: np.ndarray,
                  max_step: np.ndarray, ctrl: np.ndarray) -> None:
    """ctrl (6,) rad ← the position actuators' targets (`usvs.sim.robot.send_joint_targets`): q_target (6,) rad
    fed forward by servo_lag (6,) s · qdot_target (6,) rad/s, then moved at most max_step (6,) rad from last_ctrl
    (6,) rad: min(max(q + lag·q̇, last − max_step), last + max_step), numpy's ``np.minimum(np.maximum(...))``
    bit for bit on finite values."""
    for i in range(6):
        value = q_target[i] + servo_lag[i] * qdot_target[i]
        ctrl[i] = min(max(value, last_ctrl[i] - max_step[i]), last_ctrl[i] + max_step[i])


STATE_OK, STATE_WARNING, STATE_NON_FINITE, STATE_JOINT_RANGE, STATE_JOINT_SPEED, STATE_PROBE_SPEED = range(6)
"""`check_state`'s answers, in the order it checks."""


def check_state(warnings: np.ndarray, warnings_before: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                ctrl: np.ndarray, q_adr: np.ndarray, v_adr: np.ndarray, velocity: np.ndarray, limits: np.ndarray,
                maxima: np.ndarray) -> int:
    """One physics step's safety check (`usvs.sim.monitor.SafetyMonitor`), the maxima kept, the first fault named.

    In order: a MuJoCo warning counter changed (warnings against warnings_before, (mjNWARNING,) int), a non-finite
    joint position, speed or actuator command (qpos[q_adr], qvel[v_adr], ctrl), a joint outside [limits[0],
    limits[1]] (rad), a joint speed |q̇| above limits[2] (rad/s), the probe's velocity (ω, v) = velocity (6,) (in
    {s}) above the limits: ‖v‖² > limits[3, 0] or ‖ω‖² > limits[3, 1]. maxima (3,): the largest |q̇|, ‖v‖², ‖ω‖²
    seen so far, raised by the joint speeds before their check and by the probe's before its own.
    Returns ``STATE_OK`` or the first fault's ``STATE_*``.
    """
    for i in range(warnings.shape[0]):
        if warnings[i] != warnings_before[i]:
            return STATE_WARNING
    for i in range(q_adr.shape[0]):
        if not (math.isfinite(qpos[q_adr[i]]) and math.isfinite(qvel[v_adr[i]])):
            return STATE_NON_FINITE
    for i in range(ctrl.shape[0]):
        if not math.isfinite(ctrl[i]):
            return STATE_NON_FINITE
    for i in range(q_adr.shape[0]):
        if qpos[q_adr[i]] < limits[0, i] or qpos[q_adr[i]] > limits[1, i]:
            return STATE_JOINT_RANGE
    too_fast = False
    for i in range(v_adr.shape[0]):
        speed = abs(qvel[v_adr[i]])
        maxima[0] = max(maxima[0], speed)
        too_fast = too_fast or speed > limits[2, i]
    if too_fast:
        return STATE_JOINT_SPEED
    angular_sq = velocity[0] * velocity[0] + velocity[1] * velocity[1] + velocity[2] * velocity[2]
    linear_sq = velocity[3] * velocity[3] + velocity[4] * velocity[4] + velocity[5] * velocity[5]
    maxima[1], maxima[2] = max(maxima[1], linear_sq), max(maxima[2], angular_sq)
    if linear_sq > limits[3, 0] or angular_sq > limits[3, 1]:
        return STATE_PROBE_SPEED
    return STATE_OK


def load_all() -> None:
    """Compile (or load from numba's cache) every kernel for the argument types of the loop, by one call of each on
    dummy arrays: the one-off cost of the compiled tick (`usvs.analysis.loop_timing.compiled_kernels_one_off`)."""
    vector, matrix, vectors = np.zeros(6), np.eye(6), np.zeros((3, 6))
    jitted(body_jacobian)(matrix, np.zeros(9), np.empty((6, 6)))
    jitted(qp_terms)(vector, matrix, matrix, vector, vector, 1.0, 0.0, vector, vector, 1.0, 0.0, 0.95,
                     np.zeros((5, 6)), np.empty((6, 6)), vectors)
    jitted(unconstrained_if_feasible)(matrix, vectors, matrix, np.zeros((21, 3)), 1.0, 1.0, np.empty(6))
    jitted(condition_number)(matrix)
    jitted(condition_surely_at_most)(matrix, 19.0)
    jitted(joint_targets)(vector, vector, vector, vector, vector, np.empty(6))
    counters, index = np.zeros(8, np.int32), np.arange(6)
    jitted(check_state)(counters, counters.copy(), vector, vector, vector, index, index, vector, np.zeros((4, 6)),
                        np.zeros(3))
