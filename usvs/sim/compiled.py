"""The control tick's small-matrix arithmetic: written once, as plain Python loops, and compiled by numba for the loop.

Every control tick (250 Hz) runs a few dozen operations on 6-vectors and 6 × 6 matrices: the IK's QP terms and its
Cholesky fast path (`usvs.sim.robot.ProbeIK.step`), the probe's body Jacobian, the condition number of the
singularity guard (`usvs.sim.motion_limits.condition_number`), the safety check of every physics step
(`usvs.sim.monitor.SafetyMonitor`). As numpy calls, each costs its ~1 µs of call overhead, far more than its
arithmetic; compiled, the whole set costs a few µs. The tick's fast path is one call (`tick_step`: the frame task's
target and error by ports of mink's Lie operations and of MuJoCo's mju_mat2Quat, the target cap's quick look, the
QP, its Cholesky solve, the actuator targets), between the MuJoCo calls the tick makes from Python (forward
kinematics, the site Jacobian, the physics steps); each compiled call costs ~0.5 µs plus ~0.1 µs per array. Where
nothing is in the way (`usvs.sim.robot.TwistTracker`'s fused tick) the whole tick is one call, `fused_tick`: those
MuJoCo calls made from the kernel by MuJoCo's C functions (`usvs.sim.compiled_mujoco`), the safety checks between
the physics steps included.

Each kernel here is one plain function (loops on float64 numpy arrays, no numpy calls but ``math``): `jitted`
returns it compiled by ``numba.njit(cache=True, error_model="numpy")`` (numba is imported then, when the loop's
driver is set up before frame 0, not at ``import usvs`` nor by a scene's build; the machine code is cached next to
this file, so later processes load it in milliseconds). The same function also runs uncompiled where a compile would
not pay (the static IK at build time, a handful of solves): without fast-math both give the same floats, bit for bit
(tests/test_compiled.py). Kernels call kernels of this file only (`callable_from_kernels`: `jitted` compiles the
callees with their caller).

Layouts: vectors (6,) float64, matrices (6, 6) C-ordered, rows (v, ω) for twists and Jacobians (mink's order).
"""

from __future__ import annotations

import math
import types
from collections.abc import Callable

import numpy as np

from usvs.sim import compiled_mujoco
from usvs.sim.compiled_mujoco import ArrayAt, CFunction

QP_INFEASIBLE, QP_NEEDS_SOLVER = 0, 1
"""`qp_terms`' answers: the bounds contradict each other (lower > upper for some joint), or the QP is assembled."""
_DAMPING = 1e-12
"""mink.solve_ik's default global damping, added to the QP's diagonal."""

_JITTED: dict[Callable, Callable] = {}
_CALLABLE_FROM_KERNELS: set[Callable] = set()


def callable_from_kernels(kernel: Callable) -> Callable:
    """Mark `kernel` (a plain function of a kernel module: this one, `usvs.imaging.compiled_bmode`, …) as called by
    other kernels: `jitted` compiles it first and hands its compiled version to the callers (numba compiles a call
    to a compiled function only). Kernels call each other only within their own file: numba's cache of a caller
    does not notice a change in another file."""
    _CALLABLE_FROM_KERNELS.add(kernel)
    return kernel


def jitted(kernel: Callable) -> Callable:
    """`kernel` (one of this module's functions) compiled by ``numba.njit(cache=True, error_model="numpy")`` (a
    float division by zero gives IEEE inf/NaN, which the callers' finiteness checks catch, instead of raising
    ZeroDivisionError out of a tick): compiled, or loaded from numba's cache, on the first call with a new
    argument type; numba is imported on the first use. The kernels it calls (`callable_from_kernels`) are compiled
    with it."""
    compiled = _JITTED.get(kernel)
    if compiled is None:
        import numba  # (here: importing numba costs ~0.3 s, only the loop needs it)

        compiled = _JITTED[kernel] = numba.njit(cache=True, error_model="numpy")(_calling_compiled(kernel))
    return compiled


def _calling_compiled(kernel: Callable) -> Callable:
    """`kernel`, or when it calls other kernels (or MuJoCo's C functions, `CFunction`) a twin of it (same code, same
    file and line for numba's cache) whose global names of those kernels are bound to their `jitted` versions (of
    those functions, to their numba declarations)."""
    code, names = kernel.__code__, kernel.__globals__
    callees = {name: jitted(names[name]) for name in code.co_names  # (globals of any kind: arrays are unhashable)
               if isinstance(names.get(name), types.FunctionType) and names[name] in _CALLABLE_FROM_KERNELS}
    callees |= {name: names[name].external() for name in code.co_names
                if isinstance(names.get(name), CFunction | ArrayAt)}
    if not callees:
        return kernel
    twin = types.FunctionType(code, {**names, **callees}, kernel.__name__, kernel.__defaults__, kernel.__closure__)
    twin.__qualname__, twin.__module__, twin.__doc__ = kernel.__qualname__, kernel.__module__, kernel.__doc__
    if any(isinstance(names.get(name), CFunction) for name in code.co_names):
        twin.__qualname__ += compiled_mujoco.cache_tag()  # (numba's cache is per qualname: per MuJoCo build too)
    return twin


def bound_entry_point(kernel: Callable, args: tuple) -> Callable:
    """`kernel` (one of this module's functions) `jitted`, as the machine code's own entry point for the numba
    types of `args` (compiled, or loaded from the cache, for them): a call skips numba's dispatch (the type of every
    argument resolved again on each call, ~0.3 µs plus ~0.03 µs an argument) and runs the same code, the same floats.
    Only for a caller that passes these very objects (or objects of exactly their numba types) on every call: the
    entry point unboxes its arguments as the types it was compiled for, without checking them."""
    dispatcher = jitted(kernel)
    return dispatcher.compile(tuple(dispatcher.typeof_pyval(arg) for arg in args))


def numba_loaded() -> bool:
    """Whether `jitted` has imported numba already in this process (then a compile costs only its cache load)."""
    return bool(_JITTED)


def compiled_if_loaded(kernel: Callable) -> Callable:
    """`kernel` compiled (`jitted`) once numba is loaded, else `kernel` itself (the same floats either way)."""
    return jitted(kernel) if numba_loaded() else kernel


PLAIN_CALLS = 8
"""Calls of a kernel in a process answered uncompiled before `compiled_once_it_pays` compiles it (unless numba is
loaded already): a scene's build never imports numba for them (the loop's driver does, before frame 0)."""

_plain_calls: dict[Callable, int] = {}


def compiled_once_it_pays(kernel: Callable) -> Callable | None:
    """`kernel` (a kernel of any module) compiled (`jitted`) once numba is loaded in the process or after
    `PLAIN_CALLS` calls of it, else None: the caller runs it, or its numpy version, uncompiled (the same floats).
    The policy of the frame path's and the B-mode frame's kernels (`usvs.imaging.compiled_section`,
    `usvs.vision.compiled_moments`, `usvs.imaging.compiled_bmode`)."""
    fast = _JITTED.get(kernel)
    if fast is not None:
        return fast
    calls = _plain_calls[kernel] = _plain_calls.get(kernel, 0) + 1
    return jitted(kernel) if calls > PLAIN_CALLS or numba_loaded() else None


@callable_from_kernels
def body_jacobian(world_jacobian: np.ndarray, xmat: np.ndarray, out: np.ndarray) -> None:
    """out (6, 6) ← the frame's body Jacobian: both row blocks of MuJoCo's jacobian (6, nv=6; rows linear, angular,
    world-aligned, as ``mj_jacSite`` gives them) rotated into the frame, Rᵀ·J_v and Rᵀ·J_ω, with R = xmat (9,)
    row-major (mink's ``Configuration.get_frame_jacobian``: the adjoint of the inverse rotation)."""
    for block in (0, 3):
        for i in range(3):
            for j in range(6):
                out[block + i, j] = (xmat[i] * world_jacobian[block, j] + xmat[3 + i] * world_jacobian[block + 1, j]
                                     + xmat[6 + i] * world_jacobian[block + 2, j])


@callable_from_kernels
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


@callable_from_kernels
def cholesky_factor(A: np.ndarray, shift: float, L: np.ndarray) -> bool:
    """L (6, 6) lower triangle ← the Cholesky factor of A − shift·I, A (6, 6) symmetric (its lower triangle and
    diagonal read; L may be A: in place). True when A − shift·I is positive definite (every pivot > 0), else
    False (L then partly written)."""
    for j in range(6):
        s = A[j, j] - shift
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, 6):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
    return True


@callable_from_kernels
def unconstrained_if_feasible(H: np.ndarray, vectors: np.ndarray, jacobian: np.ndarray, directions: np.ndarray,
                              linear_bound: float, angular_bound: float, x: np.ndarray) -> bool:
    """x (6,) ← −H⁻¹c by Cholesky, and whether it solves the QP of `qp_terms`: True when H (6, 6) is positive
    definite and x satisfies lower ≤ x ≤ upper (vectors (3, 6): c, lower, upper) and, for the probe twist step
    J·x (jacobian (6, 6)), |n·(J·x)_v| ≤ linear_bound and |n·(J·x)_ω| ≤ angular_bound for every row n of
    directions (k, 3) (`usvs.sim.motion_limits.twist_rows`' polytopes; inf bounds: no twist limit). H being
    positive definite, the unconstrained minimiser is then the constrained one; False: a limit would be violated
    (or H is not positive definite), the QP needs its solver."""
    L = np.empty((6, 6))
    if not cholesky_factor(H, 0.0, L):  # (H[j, j] − 0.0 is H[j, j], bit for bit)
        return False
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


@callable_from_kernels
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
    return cholesky_factor(G, r / (bound * bound), G)


@callable_from_kernels
def joint_targets(q_target: np.ndarray, qdot_target: np.ndarray, servo_lag: np.ndarray, last_ctrl: np.ndarray,
                  max_step: np.ndarray, ctrl: np.ndarray) -> None:
    """ctrl (6,) rad ← the position actuators' targets (`usvs.sim.robot.send_joint_targets`): q_target (6,) rad
    fed forward by servo_lag (6,) s · qdot_target (6,) rad/s, then moved at most max_step (6,) rad from last_ctrl
    (6,) rad: min(max(q + lag·q̇, last − max_step), last + max_step), numpy's ``np.minimum(np.maximum(...))``
    bit for bit on finite values."""
    for i in range(6):
        value = q_target[i] + servo_lag[i] * qdot_target[i]
        ctrl[i] = min(max(value, last_ctrl[i] - max_step[i]), last_ctrl[i] + max_step[i])


# ---------------------------------------------------------------------- poses and mink's Lie operations
# Ports of mink's C Lie operations (mink/lie/_lie_ops_c.c: the same operations in the same order, no FMA) and of
# MuJoCo's mju_mat2Quat, so that the tick's frame task error is mink's, bit for bit (tests/test_compiled.py checks
# them against mink and MuJoCo). Poses are mink's wxyz_xyz vectors (7,): unit quaternion (w, x, y, z), position;
# tangents (6,) are (v, ω); 3 × 3 matrices are (9,) row-major.

_LIE_EPS = 1e-10
"""mink's small-angle threshold (``EPS`` of its Lie operations)."""
_MJ_MINVAL = 1e-15
"""MuJoCo's ``mjMINVAL`` (``mju_normalize4``)."""


@callable_from_kernels
def pose_wxyz_xyz(T: np.ndarray, out: np.ndarray) -> None:
    """out (7,) ← the pose T (4, 4) as wxyz_xyz (``usvs.sim.robot._wxyz_xyz``), by MuJoCo's ``mju_mat2Quat``: the
    largest of w, x, y, z first, then ``mju_normalize4`` (scaled by 1/‖q‖, the norm summed pairwise, unless it is
    within 1e-15 of 1)."""
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = T[0, 0], T[0, 1], T[0, 2], T[1, 0], T[1, 1], T[1, 2], T[2, 0], T[2, 1], T[2, 2]
    if m0 + m4 + m8 > 0.0:
        w = 0.5 * math.sqrt(1.0 + m0 + m4 + m8)
        x, y, z = 0.25 * (m7 - m5) / w, 0.25 * (m2 - m6) / w, 0.25 * (m3 - m1) / w
    elif m0 > m4 and m0 > m8:
        x = 0.5 * math.sqrt(1.0 + m0 - m4 - m8)
        w, y, z = 0.25 * (m7 - m5) / x, 0.25 * (m1 + m3) / x, 0.25 * (m2 + m6) / x
    elif m4 > m8:
        y = 0.5 * math.sqrt(1.0 - m0 + m4 - m8)
        w, x, z = 0.25 * (m2 - m6) / y, 0.25 * (m1 + m3) / y, 0.25 * (m5 + m7) / y
    else:
        z = 0.5 * math.sqrt(1.0 - m0 - m4 + m8)
        w, x, y = 0.25 * (m3 - m1) / z, 0.25 * (m2 + m6) / z, 0.25 * (m5 + m7) / z
    norm = math.sqrt((w * w + x * x) + (y * y + z * z))
    if norm < _MJ_MINVAL:
        w, x, y, z = 1.0, 0.0, 0.0, 0.0
    elif abs(norm - 1.0) > _MJ_MINVAL:
        inv = 1.0 / norm
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
    out[0], out[1], out[2], out[3] = w, x, y, z
    out[4], out[5], out[6] = T[0, 3], T[1, 3], T[2, 3]


@callable_from_kernels
def frame_wxyz_xyz(xmat: np.ndarray, xpos: np.ndarray, out: np.ndarray) -> None:
    """out (7,) ← the frame of MuJoCo's xmat (9,) and xpos (3,) as wxyz_xyz, mink's ``xmat_xpos_to_wxyz_xyz``
    (Shepperd's method, then scaled by 1/‖q‖)."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = xmat[0], xmat[1], xmat[2], xmat[3], xmat[4], xmat[5], xmat[6], xmat[7], xmat[8]
    trace = r0 + r4 + r8
    if trace > 0.0:
        s = math.sqrt(trace + 1.0) * 2.0
        w, x, y, z = 0.25 * s, (r7 - r5) / s, (r2 - r6) / s, (r3 - r1) / s
    elif r0 > r4 and r0 > r8:
        s = math.sqrt(1.0 + r0 - r4 - r8) * 2.0
        w, x, y, z = (r7 - r5) / s, 0.25 * s, (r1 + r3) / s, (r2 + r6) / s
    elif r4 > r8:
        s = math.sqrt(1.0 + r4 - r0 - r8) * 2.0
        w, x, y, z = (r2 - r6) / s, (r1 + r3) / s, 0.25 * s, (r5 + r7) / s
    else:
        s = math.sqrt(1.0 + r8 - r0 - r4) * 2.0
        w, x, y, z = (r3 - r1) / s, (r2 + r6) / s, (r5 + r7) / s, 0.25 * s
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm > 0.0:
        inv = 1.0 / norm
        w, x, y, z = w * inv, x * inv, y * inv, z * inv
    out[0], out[1], out[2], out[3] = w, x, y, z
    out[4], out[5], out[6] = xpos[0], xpos[1], xpos[2]


@callable_from_kernels
def quat_rotate(q: np.ndarray, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """The vector (v0, v1, v2) rotated by the unit quaternion q (4+,) (w, x, y, z): v + w·t + u × t, t = 2 u × v."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    tx, ty, tz = 2.0 * (y * v2 - z * v1), 2.0 * (z * v0 - x * v2), 2.0 * (x * v1 - y * v0)
    return v0 + w * tx + (y * tz - z * ty), v1 + w * ty + (z * tx - x * tz), v2 + w * tz + (x * ty - y * tx)


@callable_from_kernels
def se3_inverse_multiply(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out (7,) ← a⁻¹·b for poses a, b (7,) (mink's ``se3_inverse_multiply``)."""
    inv = np.empty(4)
    inv[0], inv[1], inv[2], inv[3] = a[0], -a[1], -a[2], -a[3]
    tx, ty, tz = quat_rotate(inv, -a[4], -a[5], -a[6])
    out[0] = inv[0] * b[0] - inv[1] * b[1] - inv[2] * b[2] - inv[3] * b[3]
    out[1] = inv[0] * b[1] + inv[1] * b[0] + inv[2] * b[3] - inv[3] * b[2]
    out[2] = inv[0] * b[2] - inv[1] * b[3] + inv[2] * b[0] + inv[3] * b[1]
    out[3] = inv[0] * b[3] + inv[1] * b[2] - inv[2] * b[1] + inv[3] * b[0]
    rx, ry, rz = quat_rotate(inv, b[4], b[5], b[6])
    out[4], out[5], out[6] = rx + tx, ry + ty, rz + tz


@callable_from_kernels
def mat33_mul(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """C (9,) ← A·B, 3 × 3 row-major (9,) (mink's ``mat33_mul``)."""
    for i in range(3):
        for j in range(3):
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j]


@callable_from_kernels
def skew(v0: float, v1: float, v2: float, out: np.ndarray) -> None:
    """out (9,) ← the skew matrix [v]×, row-major."""
    out[0], out[1], out[2] = 0.0, -v2, v1
    out[3], out[4], out[5] = v2, 0.0, -v0
    out[6], out[7], out[8] = -v1, v0, 0.0


@callable_from_kernels
def se3_log(T: np.ndarray, out: np.ndarray) -> None:
    """out (6,) ← log(T) = (V⁻¹·t, ω) of the pose T (7,) (mink's ``se3_log``: ω by ``so3_log``, w ≥ 0)."""
    sign = -1.0 if T[0] < 0.0 else 1.0
    w, ux, uy, uz = sign * T[0], sign * T[1], sign * T[2], sign * T[3]
    norm = math.sqrt(ux * ux + uy * uy + uz * uz)
    if norm > 0.0:
        inv = 1.0 / norm
        ux, uy, uz = ux * inv, uy * inv, uz * inv
    wx = wy = wz = 0.0
    if not norm < _LIE_EPS:
        angle = 2.0 * math.atan2(norm, w)
        wx, wy, wz = angle * ux, angle * uy, angle * uz
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    t2 = theta * theta
    skw, skw2 = np.empty(9), np.empty(9)
    skew(wx, wy, wz, skw)
    mat33_mul(skw, skw, skw2)
    small = t2 < _LIE_EPS
    half = 0.5 * theta
    coeff = 0.0 if small else (1.0 - 0.5 * theta * math.cos(half) / math.sin(half)) / t2
    vinv = np.empty(9)  # V⁻¹ = I − ½[ω]× + coeff·[ω]×², coeff → 1/12 for small angles
    for i in range(9):
        vinv[i] = -0.5 * skw[i] + (skw2[i] / 12.0 if small else coeff * skw2[i])
    vinv[0] += 1.0
    vinv[4] += 1.0
    vinv[8] += 1.0
    for i in range(3):
        out[i] = vinv[3 * i] * T[4] + vinv[3 * i + 1] * T[5] + vinv[3 * i + 2] * T[6]
    out[3], out[4], out[5] = wx, wy, wz


@callable_from_kernels
def se3_rminus(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out (6,) ← log(b⁻¹·a) for poses a, b (7,) (mink's ``se3_rminus(a, b)``, the frame task's error)."""
    relative = np.empty(7)
    se3_inverse_multiply(b, a, relative)
    se3_log(relative, out)


@callable_from_kernels
def so3_ljacinv(w0: float, w1: float, w2: float, out: np.ndarray) -> None:
    """out (9,) ← the inverse left Jacobian of SO(3) at ω = (w0, w1, w2) (mink's ``so3_ljacinv``)."""
    omega = np.empty(3)
    omega[0], omega[1], omega[2] = w0, w1, w2
    theta = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    t2 = theta * theta
    if theta < _LIE_EPS:
        beta = (1.0 / 12.0) * (1.0 + t2 / 60.0 * (1.0 + t2 / 42.0 * (1.0 + t2 / 40.0)))
    else:
        beta = (1.0 / t2) * (1.0 - (theta * math.sin(theta) / (2.0 * (1.0 - math.cos(theta)))))
    inner = w0 * w0 + w1 * w1 + w2 * w2
    for i in range(3):
        for j in range(3):
            out[3 * i + j] = beta * (omega[i] * omega[j] - (inner if i == j else 0.0))
    a0, a1, a2 = -0.5 * w0, -0.5 * w1, -0.5 * w2
    out[1] += -a2
    out[2] += a1
    out[3] += a2
    out[5] += -a0
    out[6] += -a1
    out[7] += a0
    out[0] += 1.0
    out[4] += 1.0
    out[8] += 1.0


@callable_from_kernels
def se3_q_block(c: np.ndarray, Q: np.ndarray) -> None:
    """Q (9,) ← the coupling block of SE(3)'s left Jacobian at the tangent c (6,) (v, ω) (mink's ``_getQ``, Sola et
    al. eq 180): A·V + B·(WV + VW + WVW) − C·(VWW − (VWW)ᵀ − 3·WVW) + D·(WVWW + WWVW), V = [v]×, W = [ω]×."""
    theta = math.sqrt(c[3] * c[3] + c[4] * c[4] + c[5] * c[5])
    t2 = theta * theta
    if t2 < _LIE_EPS:
        B, C, D = (1.0 / 6.0) + (1.0 / 120.0) * t2, -(1.0 / 24.0) + (1.0 / 720.0) * t2, -(1.0 / 60.0)
    else:
        t4, st, ct = t2 * t2, math.sin(theta), math.cos(theta)
        B = (theta - st) / (t2 * theta)
        C = (1.0 - 0.5 * t2 - ct) / t4
        D = (2.0 * theta - 3.0 * st + theta * ct) / (2.0 * t4 * theta)
    products = np.empty((8, 9))
    V, W, VW, WV, WVW, VWW, WVWW, WWVW = products[0], products[1], products[2], products[3], products[4], \
        products[5], products[6], products[7]
    skew(c[0], c[1], c[2], V)
    skew(c[3], c[4], c[5], W)
    mat33_mul(V, W, VW)
    for i in range(3):
        for j in range(3):
            WV[3 * i + j] = VW[3 * j + i]  # (VW)ᵀ = WV for skew matrices
    mat33_mul(WV, W, WVW)
    mat33_mul(VW, W, VWW)
    mat33_mul(WVW, W, WVWW)
    mat33_mul(W, WVW, WWVW)
    for i in range(3):
        for j in range(3):
            k = 3 * i + j
            Q[k] = (0.5 * V[k] + B * (WV[k] + VW[k] + WVW[k]) - C * (VWW[k] - VWW[3 * j + i] - 3.0 * WVW[k])
                    + D * (WVWW[k] + WWVW[k]))


@callable_from_kernels
def se3_jlog(T: np.ndarray, jlog: np.ndarray) -> None:
    """jlog (6, 6) ← the right Jacobian inverse of SE(3) at log(T) for the pose T (7,) (mink's ``se3_jlog``: the
    identity for rotations below √1e-10 rad, else [[J⁻¹, −J⁻¹·Q·J⁻¹], [0, J⁻¹]] with J⁻¹ = ljacinv(−ω), Q at −log)."""
    tangent = np.empty(6)
    se3_log(T, tangent)
    for i in range(6):
        tangent[i] = -tangent[i]
        for j in range(6):
            jlog[i, j] = 0.0
    if tangent[3] * tangent[3] + tangent[4] * tangent[4] + tangent[5] * tangent[5] < _LIE_EPS:
        for i in range(6):
            jlog[i, i] = 1.0
        return
    Q, lji, QJ, JQJ = np.empty(9), np.empty(9), np.empty(9), np.empty(9)
    se3_q_block(tangent, Q)
    so3_ljacinv(tangent[3], tangent[4], tangent[5], lji)
    mat33_mul(Q, lji, QJ)
    mat33_mul(lji, QJ, JQJ)
    for i in range(3):
        for j in range(3):
            jlog[i, j] = jlog[i + 3, j + 3] = lji[3 * i + j]
            jlog[i, j + 3] = -JQJ[3 * i + j]


STATE_OK, STATE_WARNING, STATE_NON_FINITE, STATE_JOINT_RANGE, STATE_JOINT_SPEED, STATE_PROBE_SPEED = range(6)
"""`check_state`'s answers, in the order it checks."""


@callable_from_kernels
def check_state(warnings: np.ndarray, warnings_before: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                ctrl: np.ndarray, index: np.ndarray, cvel: np.ndarray, subtree_com: np.ndarray, site_xpos: np.ndarray,
                site_xmat: np.ndarray, buffer: np.ndarray) -> int:
    """One physics step's safety check (`usvs.sim.monitor.SafetyMonitor`), the maxima kept, the first fault named.

    index (3, 6) int: the joints' qpos addresses, their dof addresses, then (site, its body, the body's root): the
    probe frame whose velocity is checked. buffer (6, 6): row 0 ← that site's velocity (ω, v) in its own frame
    (`site_velocity`); rows 1–4 the limits: lower and upper joint limits (rad), joint speed limits (rad/s), (‖v‖²
    limit, ‖ω‖² limit); row 5 the maxima (largest |q̇|, ‖v‖², ‖ω‖² so far), raised by the joint speeds before their
    check and by the probe's before its own.

    In order: a MuJoCo warning counter changed (warnings against warnings_before, (mjNWARNING,) int), a non-finite
    joint position, speed or actuator command (qpos, qvel, ctrl), a joint outside its limits, a joint speed |q̇|
    above its limit, the probe's speed above a limit. Returns ``STATE_OK`` or the first fault's ``STATE_*``.
    """
    for i in range(warnings.shape[0]):
        if warnings[i] != warnings_before[i]:
            return STATE_WARNING
    joints = index.shape[1]
    for i in range(joints):
        if not (math.isfinite(qpos[index[0, i]]) and math.isfinite(qvel[index[1, i]])):
            return STATE_NON_FINITE
    for i in range(ctrl.shape[0]):
        if not math.isfinite(ctrl[i]):
            return STATE_NON_FINITE
    for i in range(joints):
        if qpos[index[0, i]] < buffer[1, i] or qpos[index[0, i]] > buffer[2, i]:
            return STATE_JOINT_RANGE
    too_fast = False
    for i in range(joints):
        speed = abs(qvel[index[1, i]])
        buffer[5, 0] = max(buffer[5, 0], speed)
        too_fast = too_fast or speed > buffer[3, i]
    if too_fast:
        return STATE_JOINT_SPEED
    velocity = buffer[0]
    site_velocity(cvel, subtree_com, site_xpos, site_xmat, index[2, 0], index[2, 1], index[2, 2], velocity)
    angular_sq = velocity[0] * velocity[0] + velocity[1] * velocity[1] + velocity[2] * velocity[2]
    linear_sq = velocity[3] * velocity[3] + velocity[4] * velocity[4] + velocity[5] * velocity[5]
    buffer[5, 1], buffer[5, 2] = max(buffer[5, 1], linear_sq), max(buffer[5, 2], angular_sq)
    if linear_sq > buffer[4, 0] or angular_sq > buffer[4, 1]:
        return STATE_PROBE_SPEED
    return STATE_OK


@callable_from_kernels
def site_velocity(cvel: np.ndarray, subtree_com: np.ndarray, site_xpos: np.ndarray, site_xmat: np.ndarray,
                  site: int, body: int, root: int, out: np.ndarray) -> None:
    """out (6,) ← the velocity (ω, v) of site `site` (on body `body`, whose root body is `root`) in its own frame:
    ``mj_objectVelocity(…, mjOBJ_SITE, site, out, 1)`` from MuJoCo's cvel (nbody, 6), subtree_com (nbody, 3),
    site_xpos (nsite, 3) and site_xmat (nsite, 9) after its position and velocity stages (its mju_transformSpatial:
    the linear part moved from the root's subtree centre of mass to the site, both parts rotated into the site
    frame), the same floats, bit for bit (tests/test_faults.py)."""
    w0, w1, w2, v0, v1, v2 = cvel[body, 0], cvel[body, 1], cvel[body, 2], cvel[body, 3], cvel[body, 4], cvel[body, 5]
    d0 = site_xpos[site, 0] - subtree_com[root, 0]
    d1 = site_xpos[site, 1] - subtree_com[root, 1]
    d2 = site_xpos[site, 2] - subtree_com[root, 2]
    t0, t1, t2 = v0 - (d1 * w2 - d2 * w1), v1 - (d2 * w0 - d0 * w2), v2 - (d0 * w1 - d1 * w0)
    for i in range(3):
        r0, r1, r2 = site_xmat[site, i], site_xmat[site, 3 + i], site_xmat[site, 6 + i]
        out[i] = r0 * w0 + r1 * w1 + r2 * w2
        out[3 + i] = r0 * t0 + r1 * t1 + r2 * t2


# ---------------------------------------------------------------------- the control tick, fused
def probe_jacobian_surely_conditioned(world_jacobian: np.ndarray, xmat: np.ndarray, jacobian: np.ndarray,
                                      bound: float) -> bool:
    """jacobian (6, 6) ← the probe's body Jacobian (`body_jacobian` of MuJoCo's world_jacobian (6, 6) and the
    site's xmat (9,)); returns `condition_surely_at_most` (jacobian, bound): the singularity guard's quick test."""
    body_jacobian(world_jacobian, xmat, jacobian)
    return condition_surely_at_most(jacobian, bound)


TICK_DONE, TICK_LEAD_UNDECIDED, TICK_NEEDS_SOLVER, TICK_NON_FINITE, TICK_GUARD_UNDECIDED = range(5)
"""`tick_step`'s answers: the tick is done, or (nothing written) the target cap must look closer, the QP needs
daqp (a bound is active, or it is infeasible), the joint target is not finite, the singularity guard's quick test
is undecided (the guard must look: `usvs.sim.driver.ArmDriver.singularity_scale`)."""


@callable_from_kernels
def tick_step(target_pose: np.ndarray, world_jacobian: np.ndarray, xmat: np.ndarray, xpos: np.ndarray,
              jacobian: np.ndarray, q: np.ndarray, last_step: np.ndarray, rows: np.ndarray, settings: np.ndarray,
              box: np.ndarray, directions: np.ndarray, last_ctrl: np.ndarray, out: np.ndarray,
              data_ctrl: np.ndarray, actuator_ids: np.ndarray, sure_bound: float) -> int:
    """One control tick's IK step and actuator targets on its fast path (`usvs.sim.robot.TwistTracker.tick`).

    target_pose (4, 4): the target probe pose in the world ({s} after the held twist); xmat (9,), xpos (3,) m:
    the probe site at q (6,) rad in the IK's MjData; world_jacobian (6, 6): its MuJoCo site Jacobian (rows
    linear, angular, world-aligned), rotated into jacobian (6, 6), its body Jacobian (rows v, ω; written whatever
    the answer). First, unless sure_bound is inf, the singularity guard's quick test (`condition_surely_at_most`
    of the body Jacobian and sure_bound, else `TICK_GUARD_UNDECIDED`). The frame
    task's target and frame (`pose_wxyz_xyz`, `frame_wxyz_xyz`), its error e = log(frame⁻¹·target) and
    jlog(target⁻¹·frame) by mink's Lie operations; the target cap's quick look (‖e_v‖ ≤ settings[6] m and
    ‖e_ω‖ ≤ settings[7] rad, else `TICK_LEAD_UNDECIDED`); the QP (`qp_terms`, box (5, 6) with its rows 3, 4 set
    to last_step (6,) rad and rows[5]) solved by `unconstrained_if_feasible` (polytope rows `directions` (k, 3),
    bounds settings[8] m and settings[9] rad; else `TICK_NEEDS_SOLVER`); q_next = q + Δq, finite (its sum, as
    the tracker checks it; else `TICK_NON_FINITE`); then `joint_targets` fed forward by Δq/dt (when
    settings[10] is 1) from last_ctrl (6,) rad. Writes out (3, 6): q_next, Δq, ctrl and data_ctrl[actuator_ids]
    ← ctrl, only when it returns `TICK_DONE`.

    rows (6, 6): frame task cost, posture cost, posture target (rad), servo lag (s), ctrl step bound (rad),
    a_max·dt² (rad). settings (11,): frame gain, frame LM damping, posture gain, posture LM damping, limit gain,
    dt (s), the cap's two thresholds, the polytopes' two bounds, feed-forward (1.0 or 0.0).
    """
    body_jacobian(world_jacobian, xmat, jacobian)
    if sure_bound != math.inf and not condition_surely_at_most(jacobian, sure_bound):
        return TICK_GUARD_UNDECIDED
    target, frame, relative = np.empty(7), np.empty(7), np.empty(7)
    pose_wxyz_xyz(target_pose, target)
    frame_wxyz_xyz(xmat, xpos, frame)
    error = np.empty(6)
    se3_rminus(target, frame, error)
    lead_v = math.sqrt(error[0] * error[0] + error[1] * error[1] + error[2] * error[2])
    lead_w = math.sqrt(error[3] * error[3] + error[4] * error[4] + error[5] * error[5])
    if not (lead_v <= settings[6] and lead_w <= settings[7]):
        return TICK_LEAD_UNDECIDED
    se3_inverse_multiply(target, frame, relative)
    jlog = np.empty((6, 6))
    se3_jlog(relative, jlog)
    for i in range(6):
        box[3, i], box[4, i] = last_step[i], rows[5, i]
    H, vectors, x = np.empty((6, 6)), np.empty((3, 6)), np.empty(6)
    if qp_terms(q, jacobian, jlog, error, rows[0], settings[0], settings[1], rows[1], rows[2], settings[2],
                settings[3], settings[4], box, H, vectors) == QP_INFEASIBLE:
        return TICK_NEEDS_SOLVER
    if not unconstrained_if_feasible(H, vectors, jacobian, directions, settings[8], settings[9], x):
        return TICK_NEEDS_SOLVER
    return tick_targets(q, x, rows, settings, last_ctrl, out, data_ctrl, actuator_ids)


@callable_from_kernels
def tick_targets(q: np.ndarray, x: np.ndarray, rows: np.ndarray, settings: np.ndarray, last_ctrl: np.ndarray,
                 out: np.ndarray, data_ctrl: np.ndarray, actuator_ids: np.ndarray) -> int:
    """`tick_step`'s end: q_next = q + x (6,) rad, finite (its sum, as the tracker checks it; else
    `TICK_NON_FINITE`, nothing written), then out (3, 6) ← q_next, Δq = q_next − q, the actuator targets
    (`joint_targets` fed forward by Δq/dt when settings[10] is 1, from last_ctrl (6,) rad) and data_ctrl[actuator_ids]
    ← those targets; `TICK_DONE`. rows, settings: `tick_step`'s."""
    q_next, step, ctrl = np.empty(6), out[1], out[2]
    total = 0.0
    for i in range(6):
        q_next[i] = q[i] + x[i]
        total += q_next[i]
    if not math.isfinite(total):
        return TICK_NON_FINITE
    qdot = np.empty(6)
    for i in range(6):
        out[0, i] = q_next[i]
        step[i] = q_next[i] - q[i]
        qdot[i] = step[i] / settings[5] if settings[10] == 1.0 else 0.0
    joint_targets(q_next, qdot, rows[3], last_ctrl, rows[4], ctrl)
    for i in range(6):
        data_ctrl[actuator_ids[i]] = ctrl[i]
    return TICK_DONE


# ---------------------------------------------------------------------- the control tick with its physics, fused
_mj_kinematics, _mj_com_pos = CFunction("mj_kinematics", "pp"), CFunction("mj_comPos", "pp")
_mj_jac_site = CFunction("mj_jacSite", "ppppi")
_mj_step1, _mj_step2 = CFunction("mj_step1", "pp"), CFunction("mj_step2", "pp")
_float_at, _int_at, _int32_at = ArrayAt("float64"), ArrayAt("int64"), ArrayAt("int32")

TICK_FAULT, TICK_HOOKED = 5, 6
"""`fused_tick`'s answers beside the ``TICK_*`` of `tick_step`: the targets were sent and a safety check failed;
or (nothing done) a MuJoCo callback or user handler is not as when the table was made (`MUJOCO_HOOKS`): a Python
one could raise inside MuJoCo, which only the bindings' calls turn into an exception (the bindings' path follows)."""

MUJOCO_HOOKS = ("mjcb_act_bias", "mjcb_act_dyn", "mjcb_act_gain", "mjcb_contactfilter", "mjcb_control", "mjcb_passive",
                "mjcb_sensor", "mjcb_time", "mju_user_warning", "mju_user_malloc", "mju_user_free", "mju_user_error")
"""MuJoCo's global callbacks and user handlers (function pointers in its library), read by `fused_tick` on every call:
the table's ``hooks`` holds their addresses, ``hooks_expected`` their values when it was made."""

FUSED_TABLE_ARRAYS = (
    ("ik_qpos", "float64"), ("world_jacobian", "float64"), ("xmat", "float64"), ("xpos", "float64"),
    ("jacobian", "float64"), ("rows", "float64"), ("settings", "float64"), ("box", "float64"),
    ("directions", "float64"), ("data_ctrl", "float64"), ("actuator_ids", "int64"), ("warnings", "int32"),
    ("warnings_before", "int32"), ("qpos", "float64"), ("qvel", "float64"), ("ctrl", "float64"),
    ("index", "int64"), ("cvel", "float64"), ("subtree_com", "float64"), ("site_xpos", "float64"),
    ("site_xmat", "float64"), ("buffer", "float64"), ("status", "int64"), ("hooks", "int64"),
    ("hooks_expected", "int64"),
)
"""The arrays of `fused_tick_table`, in its rows' order, with their dtypes: `tick_step`'s fixed arguments (the IK's
views and buffers, the QP's inputs, the actuators), `check_state`'s, status (2,) int64, and the addresses of
`MUJOCO_HOOKS` (k,) int64 with their values when the table was made (k,) int64."""


def fused_tick_table(ik_handles: tuple[int, int, int], world_handles: tuple[int, int, int],
                     arrays: dict[str, np.ndarray]) -> np.ndarray | None:
    """The table (2 + 25, 3) int64 of `fused_tick`: (the IK's mjModel*, mjData*, site id), (the world's mjModel*,
    mjData*, physics steps per tick), then one row (address, rows, columns) per array of `FUSED_TABLE_ARRAYS` (a
    vector as 1 row; the warning counters, a view strided over MjData's mjWarningStat, as (counters, stride in
    ints)). None if an array is not of its dtype and C-ordered (the caller keeps the bindings' path). The caller
    keeps the arrays alive while the table is used."""
    table = [ik_handles, world_handles]
    for name, dtype in FUSED_TABLE_ARRAYS:
        array = arrays[name]
        if array.dtype != np.dtype(dtype) or array.ndim > 2:
            return None
        if name == "warnings":
            stride = array.strides[0] // array.itemsize
            if array.ndim != 1 or stride * array.itemsize != array.strides[0] or stride < 1:
                return None
            table.append((array.ctypes.data, array.shape[0], stride))
            continue
        if not array.flags.c_contiguous:
            return None
        table.append((array.ctypes.data, *((1, array.shape[0]) if array.ndim == 1 else array.shape)))
    return np.array(table, np.int64)


@callable_from_kernels
def _vector_at(table: np.ndarray, row: int) -> np.ndarray:
    """The vector of `fused_tick_table`'s row (float64)."""
    return _float_at(table[row, 0], table[row, 1], table[row, 2])[0]


@callable_from_kernels
def _matrix_at(table: np.ndarray, row: int) -> np.ndarray:
    """The matrix of `fused_tick_table`'s row (float64)."""
    return _float_at(table[row, 0], table[row, 1], table[row, 2])


def fused_tick(table: np.ndarray, target_pose: np.ndarray, q: np.ndarray, last_step: np.ndarray,
               last_ctrl: np.ndarray, out: np.ndarray, sure_bound: float, redo_step1: bool) -> int:
    """One whole control tick in one call (`usvs.sim.robot.TwistTracker`'s fused tick): the IK's kinematics at q,
    `tick_step`, then the physics steps checked ahead, MuJoCo's C functions called in the order the tracker calls
    them through the bindings (`CFunction`): the same floats.

    table: `fused_tick_table` (its arrays viewed again by `ArrayAt`). First the IK's forward kinematics at q (6,)
    rad (its qpos ← q, ``mj_kinematics``, ``mj_comPos``) and its site's Jacobian (``mj_jacSite``); then `tick_step`
    towards target_pose (4, 4) from last_step and last_ctrl (6,) rad into out (3, 6), after the guard's quick test
    at sure_bound: any answer but ``TICK_DONE`` is returned at once, the world untouched. Then the world's physics
    steps as `usvs.sim.robot.TwistTracker._step_checked_ahead` makes them: ``mj_step1`` again when redo_step1,
    ``mj_step2``, then n − 1 times ``mj_step1``, `check_state`, ``mj_step2``, and a last ``mj_step1`` and
    `check_state`. status ← (checks made, the last check's ``STATE_*``); a failed check stops the tick there:
    `TICK_FAULT` (the caller raises its fault, as the monitor would). Before anything, MuJoCo's callbacks and user
    handlers must be as when the table was made, else `TICK_HOOKED`, nothing done.
    """
    hooks, expected = _int_at(table[25, 0], table[25, 1], table[25, 2])[0], _int_at(table[26, 0], table[26, 1],
                                                                                   table[26, 2])[0]
    for i in range(hooks.shape[0]):
        if _int_at(hooks[i], 1, 1)[0, 0] != expected[i]:
            return TICK_HOOKED
    ik_model, ik_data, model, data, steps = table[0, 0], table[0, 1], table[1, 0], table[1, 1], table[1, 2]
    ik_qpos, world_jacobian = _vector_at(table, 2), _matrix_at(table, 3)
    for i in range(6):
        ik_qpos[i] = q[i]
    _mj_kinematics(ik_model, ik_data)
    _mj_com_pos(ik_model, ik_data)
    _mj_jac_site(ik_model, ik_data, table[3, 0], table[3, 0] + 3 * 6 * 8, np.int32(table[0, 2]))
    answer = tick_step(target_pose, world_jacobian, _vector_at(table, 4), _vector_at(table, 5), _matrix_at(table, 6),
                       q, last_step, _matrix_at(table, 7), _vector_at(table, 8), _matrix_at(table, 9),
                       _matrix_at(table, 10), last_ctrl, out, _vector_at(table, 11),
                       _int_at(table[12, 0], table[12, 1], table[12, 2])[0], sure_bound)
    if answer != TICK_DONE:
        return answer
    warnings = _int32_at(table[13, 0], table[13, 1], table[13, 2])[:, 0]
    warnings_before = _int32_at(table[14, 0], table[14, 1], table[14, 2])[0]
    qpos, qvel, ctrl = _vector_at(table, 15), _vector_at(table, 16), _vector_at(table, 17)
    index = _int_at(table[18, 0], table[18, 1], table[18, 2])
    cvel, subtree_com, site_xpos, site_xmat = (_matrix_at(table, 19), _matrix_at(table, 20), _matrix_at(table, 21),
                                               _matrix_at(table, 22))
    buffer, status = _matrix_at(table, 23), _int_at(table[24, 0], table[24, 1], table[24, 2])[0]
    if redo_step1:
        _mj_step1(model, data)
    _mj_step2(model, data)
    for k in range(1, steps + 1):
        _mj_step1(model, data)
        state = check_state(warnings, warnings_before, qpos, qvel, ctrl, index, cvel, subtree_com, site_xpos,
                            site_xmat, buffer)
        status[0], status[1] = k, state
        if state != STATE_OK:
            return TICK_FAULT
        if k < steps:
            _mj_step2(model, data)
    return TICK_DONE


def load_all() -> None:
    """Compile (or load from numba's cache) every kernel for the argument types of the loop, by one call of each on
    dummy arrays (`fused_tick`, which calls MuJoCo, compiled for them without a call): the one-off cost of the
    compiled tick (`usvs.analysis.loop_timing.compiled_kernels_one_off`)."""
    vector, matrix, vectors = np.zeros(6), np.eye(6), np.zeros((3, 6))
    jitted(body_jacobian)(matrix, np.zeros(9), np.empty((6, 6)))
    jitted(qp_terms)(vector, matrix, matrix, vector, vector, 1.0, 0.0, vector, vector, 1.0, 0.0, 0.95,
                     np.zeros((5, 6)), np.empty((6, 6)), vectors)
    jitted(unconstrained_if_feasible)(matrix, vectors, matrix, np.zeros((21, 3)), 1.0, 1.0, np.empty(6))
    jitted(condition_number)(matrix)
    jitted(condition_surely_at_most)(matrix, 19.0)
    jitted(joint_targets)(vector, vector, vector, vector, vector, np.empty(6))
    counters, index = np.zeros(8, np.int32), np.arange(6)
    warning_counts = np.zeros((8, 2), np.int32)[:, 1]  # (a strided view, as MjData.warning.number)
    jitted(check_state)(warning_counts, counters, vector, vector, vector, np.zeros((3, 6), np.int64), np.zeros((2, 6)),
                        np.zeros((2, 3)), np.zeros((1, 3)), np.eye(3).reshape(1, 9), np.zeros((6, 6)))
    jitted(probe_jacobian_surely_conditioned)(matrix, np.eye(3).ravel(), np.empty((6, 6)), 19.0)
    pose = np.eye(4)
    jitted(tick_step)(pose, matrix, np.eye(3).ravel(), np.zeros(3), np.empty((6, 6)), vector, vector, np.zeros((6, 6)),
                      np.zeros(11), np.zeros((5, 6)), np.zeros((21, 3)), vector, np.empty((3, 6)), np.zeros(6), index,
                      19.0)
    bound_entry_point(fused_tick, (np.zeros((2 + len(FUSED_TABLE_ARRAYS), 3), np.int64), pose, vector, vector, vector,
                                   np.empty((3, 6)), 19.0, True))
