"""Choosing a sixth feature: conditioning of the 6×6 L̂ and convergence domain of the 6-feature servo.

The five features s = (xg, yg, α, l1, a) leave one direction of probe motion unobservable (DESIGN.md). A
sixth feature s6 that is invariant to in-plane motion keeps the in-plane block of eq 9 decoupled, so the
6×6 L̂ is invertible iff the out-of-plane 3×3 block of (l1, a, s6) is. Candidates: in-plane-invariant
functions of the central moments of order 3 and 4 (`candidates`: Hu/Flusser invariants, principal-frame
skewness products, phases, fourth-order ones), all unaffected by the α → α + π ambiguity.

1. Conditioning over random oblique cuts of
   - "heart": the shipped `models/heart.ply` (geodesic frequency 14, 3920 faces),
   - "heart ref": the same surface at frequency 42 (`models/make_heart.py`), the reference shape,
   - "egg": the shipped `usvs.imaging.organs.egg_mesh()` (frequency 10, 2000 faces),
   - "egg ref": the analytic egg surface (no facets): contour by ray bisection, analytic normals.
   L is the exact boundary form of the moments (`usvs.vision.interaction.boundary_moment_rows`, true normals)
   chained with ∂s6/∂m, here by central differences in (dimensionless) moments, so every candidate is
   treated alike. Each candidate's unit (its SCALE6 entry) is chosen so that its median row norm equals
   that of l1 per 1 mm (pooled over the reference shapes). Reported per shape: median cond of
   diag(1/SCALE6)·L (rows scaled, as `usvs.vision.servo` does) and the fraction of cuts above 1e4
   ("near-singular"); the same with the columns also scaled to (1 mm, 1 mm, 1 mm, 1°, 1°, 1°) (threshold
   1e3); and the facet error: the median relative change of the s6 row from the shipped mesh to the
   reference shape on the same cut (how much of the row is faceting, a proxy for contour-noise sensitivity).
2. Convergence domain of the kinematic servo (no robot): sMo ← exp(−v·dt)·sMo with v from
   `usvs.vision.servo.control_twist`, L̂ the mean of the current and desired exact L, from random offsets of
   (5 mm, 10°) around random targets of the shipped meshes; outcomes: probe pose reached (1 mm, 1°),
   image only (the features reached at another pose), stuck, section lost; for the 5-feature law, the
   shipped feature (`usvs.vision.features6`, analytic) and a few candidates.

    python benchmarks/features6.py [--cuts 400] [--targets 12] [--offsets 5] [--seed 0]

Writes benchmarks/results/features6.json. About 6 min on one core with the defaults (--targets 0: 15 s).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT / "models"))
import make_heart  # noqa: E402
from _timing import write_results  # noqa: E402

from usvs.geometry import inverse, make_pose, pose_error, pose_from_rotvec, twist_exp  # noqa: E402
from usvs.imaging.organs import PAPER_EGG_AXES, egg_mesh, half_extents, heart_mesh  # noqa: E402
from usvs.imaging.section import section  # noqa: E402
from usvs.vision.features import SCALE, feature_error, features  # noqa: E402
from usvs.vision.features6 import SCALE6, boundary_interaction6, features6  # noqa: E402
from usvs.vision.interaction import boundary_interaction, boundary_moment_rows  # noqa: E402
from usvs.vision.moments import polygon_moments  # noqa: E402
from usvs.vision.servo import ServoLaw, control_twist  # noqa: E402

ORDER = 4
INDICES = [(i, k - i) for k in range(ORDER + 1) for i in range(k, -1, -1)]
COLUMN_SCALE = np.array([1e-3] * 3 + [math.radians(1.0)] * 3)  # 1 mm, 1°
NEAR_SINGULAR_ROWS = 1e4
NEAR_SINGULAR_ROWS_COLUMNS = 1e3
EGG_ASYMMETRY = 0.1  # the default of `egg_mesh`
EXACT_EGG_POINTS = 1500
# Kinematic servo of the convergence-domain study
SERVO_LAW = ServoLaw(gain=2.0, inverse="pinv")
SERVO_DT = 0.04  # s (25 Hz)
SERVO_STEPS = 250  # 10 s
SERVO_CONVERGED = 1e-6  # scaled error norm
OFFSET_M, OFFSET_DEG = 0.005, 10.0
BASIN_CANDIDATES = ("|c30|", "Im c'21^2", "mu'30 mu'03", "arg c'30", "Im c'31")


# ----------------------------------------------------------------------------------------------------------
# Candidates: in-plane-invariant functions of the central moments, dimensionless


def central_moments(M: np.ndarray) -> tuple[float, dict[tuple[int, int], float]]:
    """(a, {(p, q): μ_pq}) for p + q ≤ ORDER from raw moments M."""
    a = M[0, 0]
    xg, yg = M[1, 0] / a, M[0, 1] / a
    mu = {}
    for p in range(ORDER + 1):
        for q in range(ORDER + 1 - p):
            mu[p, q] = sum(
                math.comb(p, r) * math.comb(q, t) * (-xg) ** (p - r) * (-yg) ** (q - t) * M[r, t]
                for r in range(p + 1)
                for t in range(q + 1)
            )
    return a, mu


def _wrap_half_pi(angle: float) -> float:
    """An angle defined modulo π, into (−π/2, π/2]."""
    return 0.5 * math.pi - (0.5 * math.pi - angle) % math.pi


def candidates(M: np.ndarray) -> dict[str, float]:
    """All candidate sixth features of a section with moments M (order 4).

    Complex moments c_pq = ∬ (x + iy)^p (x − iy)^q (centred) turn by e^{i(p−q)θ} under an in-plane rotation
    θ; the primed ones are in the principal frame (rotated by −α), c'_pq = c_pq·e^{−i(p−q)α}, which flips
    sign under α → α + π when p − q is odd, so odd ones only enter squared or as products. Third-order
    quantities are divided by a·l1³, fourth-order ones by a·l1⁴.
    """
    a, mu = central_moments(M)
    d = mu[2, 0] - mu[0, 2]
    l1 = math.sqrt(2.0 / a * (mu[2, 0] + mu[0, 2] + math.hypot(d, 2.0 * mu[1, 1])))
    alpha = 0.5 * math.atan2(2.0 * mu[1, 1], d)
    n3, n4 = a * l1**3, a * l1**4
    c30 = complex(mu[3, 0] - 3 * mu[1, 2], 3 * mu[2, 1] - mu[0, 3]) / n3
    c21 = complex(mu[3, 0] + mu[1, 2], mu[2, 1] + mu[0, 3]) / n3
    c31 = complex(mu[4, 0] - mu[0, 4], 2 * (mu[3, 1] + mu[1, 3])) / n4
    c40 = complex(mu[4, 0] - 6 * mu[2, 2] + mu[0, 4], 4 * (mu[3, 1] - mu[1, 3])) / n4
    c22 = (mu[4, 0] + 2 * mu[2, 2] + mu[0, 4]) / n4
    r1, r2 = complex(math.cos(alpha), -math.sin(alpha)), complex(math.cos(2 * alpha), -math.sin(2 * alpha))
    p30, p21, p31, p40 = c30 * r1**3, c21 * r1, c31 * r2, c40 * r2 * r2
    # principal-frame third-order moments (sign flips with α → α + π)
    m30, m03 = (p30.real + 3 * p21.real) / 4, (3 * p21.imag - p30.imag) / 4
    m21, m12 = (p30.imag + p21.imag) / 4, (p21.real - p30.real) / 4
    phase21 = math.atan2(p21.imag, p21.real)
    phase30 = math.atan2(p30.imag, p30.real)
    return {
        "arg c'21": _wrap_half_pi(phase21),
        "arg c'30": _wrap_half_pi(phase30),
        "sin 2arg c'21": (p21 * p21).imag / abs(p21) ** 2,
        "Im c'21^2/|c21|": (p21 * p21).imag / abs(p21),
        "|c21|": abs(c21),
        "|c30|": abs(c30),
        "|T3|": math.sqrt(abs(c30) ** 2 + 3 * abs(c21) ** 2) / 2,
        "phi3=|c30|^2": abs(c30) ** 2,
        "phi4=|c21|^2": abs(c21) ** 2,
        "Re c'21^2": (p21 * p21).real,
        "Im c'21^2": (p21 * p21).imag,
        "Re c'30 c'21*": (p30 * p21.conjugate()).real,
        "Im c'30 c'21*": (p30 * p21.conjugate()).imag,
        "mu'30^2": m30 * m30,
        "mu'30 mu'12": m30 * m12,
        "mu'21 mu'03": m21 * m03,
        "mu'30 mu'03": m30 * m03,
        "mu'21 mu'12": m21 * m12,
        "|mu'30|": abs(m30),
        "|mu'03|": abs(m03),
        "c22": c22,
        "Re c'31": p31.real,
        "Im c'31": p31.imag,
        "Re c'40": p40.real,
        "Im c'40": p40.imag,
    }


NAMES = tuple(candidates(polygon_moments(np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 2.0], [0.0, 1.0]]), ORDER)))


_ANGLES = [k for k, name in enumerate(NAMES) if name.startswith("arg")]


def candidate_gradients(M: np.ndarray) -> np.ndarray:
    """∂(candidates)/∂m (C, K) for the moments of INDICES, central differences in dimensionless moments."""
    a = M[0, 0]
    length = math.sqrt(a)
    G = np.empty((len(NAMES), len(INDICES)))
    for k, (i, j) in enumerate(INDICES):
        h = 1e-6 * a * length ** (i + j)
        Mp, Mm = M.copy(), M.copy()
        Mp[i, j] += h
        Mm[i, j] -= h
        diff = np.array(list(candidates(Mp).values())) - np.array(list(candidates(Mm).values()))
        diff[_ANGLES] = [_wrap_half_pi(v) for v in diff[_ANGLES]]
        G[:, k] = diff / (2 * h)
    return G


# ----------------------------------------------------------------------------------------------------------
# Shapes: meshes and the analytic egg


def fine_heart(frequency: int = 42) -> trimesh.Trimesh:
    """The heart surface of `models/make_heart.py` at a higher geodesic frequency (20·f² faces)."""
    saved = make_heart.FREQUENCY
    make_heart.FREQUENCY = frequency
    try:
        return make_heart.make_heart()
    finally:
        make_heart.FREQUENCY = saved


def _egg_implicit(oP: np.ndarray, axes, asymmetry: float) -> tuple[np.ndarray, np.ndarray]:
    """F (N,) < 0 inside and ∇F (N, 3) of the egg (x/a1)² + (y/a2)² − ρ²(z/a3) in {o} (`usvs.imaging.organs`)."""
    a1, a2, a3 = axes
    w = 2.0 * asymmetry
    x, y, z = oP.T
    zeta = z / a3
    D = 1.0 + 2.0 * w * zeta + w * w
    rho2 = (1.0 - zeta**2) / D
    F = (x / a1) ** 2 + (y / a2) ** 2 - rho2
    F = np.where(np.abs(zeta) < 1.0, F, 1.0)
    drho2 = (-2.0 * zeta * D - (1.0 - zeta**2) * 2.0 * w) / D**2
    return F, np.stack([2.0 * x / a1**2, 2.0 * y / a2**2, -drho2 / a3], axis=1)


def exact_egg_section(sMo: np.ndarray, inside_point: np.ndarray, axes=PAPER_EGG_AXES,
                      asymmetry: float = EGG_ASYMMETRY, n: int = EXACT_EGG_POINTS):
    """(contour (n, 2) ccw, normals (n, 3) in {s}) of the analytic (convex) egg: ray bisection from an
    inside point (2,) of the image plane; normals are ∇F at the edge midpoints pushed onto the surface."""
    oMs = inverse(sMo)
    R2, t = oMs[:3, :2], oMs[:3, 3]

    def on_surface(directions: np.ndarray) -> np.ndarray:
        lo, hi = np.zeros(len(directions)), np.full(len(directions), 2.0 * max(axes))
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            inside = _egg_implicit((inside_point + mid[:, None] * directions) @ R2.T + t, axes, asymmetry)[0] < 0
            lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
        return inside_point + 0.5 * (lo + hi)[:, None] * directions

    theta = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    P = on_surface(np.stack([np.cos(theta), np.sin(theta)], axis=1))
    mid = 0.5 * (P + np.roll(P, -1, axis=0)) - inside_point
    Q = on_surface(mid / np.linalg.norm(mid, axis=1, keepdims=True))
    g = _egg_implicit(Q @ R2.T + t, axes, asymmetry)[1] @ sMo[:3, :3].T
    return P, g / np.linalg.norm(g, axis=1, keepdims=True)


# ----------------------------------------------------------------------------------------------------------
# Cuts


def random_cut(rng: np.random.Generator, extents: np.ndarray) -> np.ndarray:
    """sMo of a random plane through a random point within 60 % of the half-extents, random in-plane frame,
    probe origin 1–3 cm above the section and ±1 cm aside (as tests/conftest.py)."""
    direction = rng.normal(size=3)
    point = direction / np.linalg.norm(direction) * rng.uniform(0.0, 0.6) * extents
    R = Rotation.random(random_state=rng).as_matrix()
    offset = R @ np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.03, -0.01), 0.0])
    return inverse(make_pose(R, point + offset))


def rows_of_section(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L5 (5, 6), candidate rows (C, 6)) of one section, exact boundary form."""
    M = polygon_moments(contour, ORDER)
    Lm = boundary_moment_rows(contour, normals, INDICES)
    return boundary_interaction(contour, normals), candidate_gradients(M) @ Lm


def collect(kind: str, n_cuts: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Rows on n_cuts valid cuts of a shipped mesh and its reference shape (same cuts).

    kind: "heart" (reference: frequency 42) or "egg" (reference: the analytic egg). A cut is valid when the
    plane cuts one loop of area ≥ 20 % of π·(the two smallest half-extents) in both.
    """
    if kind == "heart":
        shipped, fine = heart_mesh(), fine_heart()
    else:
        shipped, fine = egg_mesh(), None
    ext = half_extents(shipped)
    small = np.sort(ext)
    min_area = 0.2 * math.pi * small[0] * small[1]
    out = {"L5": [], "rows": [], "L5_ref": [], "rows_ref": [], "L6_chosen": [], "L6_chosen_ref": []}
    while len(out["L5"]) < n_cuts:
        sMo = random_cut(rng, ext)
        sec = section(shipped, sMo)
        if sec is None or sec.n_loops != 1 or sec.area < min_area:
            continue
        if fine is not None:
            ref = section(fine, sMo)
            if ref is None or ref.n_loops != 1 or ref.area < min_area:
                continue
            ref_contour, ref_normals = ref.contour, ref.normals
        else:
            ref_contour, ref_normals = exact_egg_section(sMo, sec.contour.mean(axis=0))
        for suffix, (P, n) in (("", (sec.contour, sec.normals)), ("_ref", (ref_contour, ref_normals))):
            L5, rows = rows_of_section(P, n)
            out["L5" + suffix].append(L5)
            out["rows" + suffix].append(rows)
            out["L6_chosen" + suffix].append(boundary_interaction6(P, n))
    return {k: np.array(v) for k, v in out.items()}


# ----------------------------------------------------------------------------------------------------------
# Measures


def conditions(L: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cond of diag(1/scale)·L (rows) and of diag(1/scale)·L·diag(COLUMN_SCALE) for a stack (n, 6, 6)."""
    rows = L / scale[:, None]
    return np.linalg.cond(rows), np.linalg.cond(rows * COLUMN_SCALE)


def summary(cr: np.ndarray, crc: np.ndarray) -> dict[str, float]:
    return {
        "median_rows": float(np.median(cr)),
        "p90_rows": float(np.percentile(cr, 90)),
        "near_singular_rows": float(np.mean(cr > NEAR_SINGULAR_ROWS)),
        "median_rows_columns": float(np.median(crc)),
        "near_singular_rows_columns": float(np.mean(crc > NEAR_SINGULAR_ROWS_COLUMNS)),
    }


def relative_row_error(rows: np.ndarray, ref: np.ndarray) -> float:
    """Median over cuts of ‖row − row_ref‖/‖row_ref‖ (rows (n, 6))."""
    return float(np.median(np.linalg.norm(rows - ref, axis=1) / np.linalg.norm(ref, axis=1)))


def study(data: dict[str, dict[str, np.ndarray]]) -> dict:
    """Units, conditioning per shape and facet error for every candidate."""
    l1_norm = np.median(np.concatenate([np.linalg.norm(d["L5_ref"][:, 3], axis=1) for d in data.values()]))
    l1_norm /= SCALE[3]
    out = {}
    for c, name in enumerate(NAMES):
        ref_rows = np.concatenate([d["rows_ref"][:, c] for d in data.values()])
        unit = float(np.median(np.linalg.norm(ref_rows, axis=1)) / l1_norm)
        scale = np.append(SCALE, unit)
        entry = {"unit": unit}
        for kind, d in data.items():
            for suffix, label in (("", kind), ("_ref", f"{kind} ref")):
                L = np.concatenate([d["L5" + suffix], d["rows" + suffix][:, c : c + 1]], axis=1)
                entry[label] = summary(*conditions(L, scale))
            entry[f"{kind} facet_error"] = relative_row_error(d["rows"][:, c], d["rows_ref"][:, c])
        out[name] = entry
    return out


def five_feature_conditions(data: dict[str, dict[str, np.ndarray]]) -> dict[str, float]:
    """Median cond of the 5×6 row-scaled L5 (the reference: rank 5)."""
    res = {}
    for kind, d in data.items():
        for suffix, label in (("", kind), ("_ref", f"{kind} ref")):
            res[label] = float(np.median(np.linalg.cond(d["L5" + suffix] / SCALE[:, None])))
    return res


def chosen_check(data: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, float]]:
    """Conditioning of `usvs.vision.features6.boundary_interaction6` with SCALE6 (the shipped feature and unit)."""
    res = {}
    for kind, d in data.items():
        for suffix, label in (("", kind), ("_ref", f"{kind} ref")):
            res[label] = summary(*conditions(d["L6_chosen" + suffix], SCALE6))
    return res


# ----------------------------------------------------------------------------------------------------------
# Convergence domain of the kinematic servo


FeatureModel = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def candidate_model(name: str) -> FeatureModel:
    """(contour, normals) → (s (6,), L (6, 6)) for a candidate: the five features and their exact rows, then
    the candidate and its row (∂/∂m by central differences in moments, `candidate_gradients`)."""
    c = NAMES.index(name)

    def model(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M = polygon_moments(contour, ORDER)
        row = candidate_gradients(M)[c] @ boundary_moment_rows(contour, normals, INDICES)
        s = np.append(features(M), candidates(M)[name])
        return s, np.vstack([boundary_interaction(contour, normals), row])

    return model


def shipped_model(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`usvs.vision.features6`: (s, L) of the shipped sixth feature, analytic."""
    return features6(polygon_moments(contour, 3)), boundary_interaction6(contour, normals)


def five_model(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's five features with the exact boundary L (5, 6)."""
    return features(polygon_moments(contour, 2)), boundary_interaction(contour, normals)


def servo_error(s: np.ndarray, s_star: np.ndarray, name: str) -> np.ndarray:
    """s − s* with α wrapped, and the sixth wrapped too for the angle candidates."""
    e = np.append(feature_error(s[:5], s_star[:5]), s[5:] - s_star[5:])
    if name.startswith("arg"):
        e[5] = _wrap_half_pi(float(e[5]))
    return e


def kinematic_servo(mesh: trimesh.Trimesh, sMo: np.ndarray, s_star: np.ndarray, L_star: np.ndarray,
                    model: FeatureModel, name: str, scale: np.ndarray) -> tuple[np.ndarray, float]:
    """Kinematic closed loop (no robot): sMo ← exp(−v·dt)·sMo, v = −λ·L̂⁺·(s − s*) by `control_twist`, L̂ the
    mean of the current and the desired L (exact, true normals). Returns (final sMo, final scaled error
    norm; inf when the section was lost or split)."""
    norm = math.inf
    for _ in range(SERVO_STEPS):
        sec = section(mesh, sMo)
        if sec is None or sec.n_loops != 1:
            return sMo, math.inf
        s, L = model(sec.contour, sec.normals)
        e = servo_error(s, s_star, name)
        norm = float(np.linalg.norm(e / scale))
        if norm < SERVO_CONVERGED:
            break
        out = control_twist(0.5 * (L + L_star), e, SERVO_LAW, scale=scale)
        sMo = twist_exp(-out.twist * SERVO_DT) @ sMo
    return sMo, norm


def random_offset(rng: np.random.Generator) -> np.ndarray:
    """Probe displacement (4, 4) in {s}: OFFSET_M in a random direction, OFFSET_DEG about a random axis."""
    d, r = rng.normal(size=3), rng.normal(size=3)
    return pose_from_rotvec(d / np.linalg.norm(d) * OFFSET_M, r / np.linalg.norm(r) * math.radians(OFFSET_DEG))


def basin(kind: str, models: dict[str, FeatureModel], scales: dict[str, np.ndarray], n_targets: int,
          n_offsets: int, seed: int) -> dict:
    """Outcomes of the kinematic servo from random (OFFSET_M, OFFSET_DEG) offsets around random targets.

    Per model: "pose" (final probe pose within 1 mm and 1° of the desired one), "image only" (features
    reached, error norm < 1e-3, at another pose), "stuck" (neither, after SERVO_STEPS), "lost" (the section
    left the organ or split); the same targets and offsets for every model. For the 5-feature law
    "image only" is the expected outcome. scales: the feature scales of each model (convergence test,
    row scaling).
    """
    mesh = heart_mesh() if kind == "heart" else egg_mesh()
    rng = np.random.default_rng(seed)
    ext = half_extents(mesh)
    small = np.sort(ext)
    min_area = 0.2 * math.pi * small[0] * small[1]
    outcomes = {name: {"pose": 0, "image only": 0, "stuck": 0, "lost": 0} for name in models}
    pose_errors = {name: [] for name in models}
    targets = 0
    while targets < n_targets:
        sMo_star = random_cut(rng, ext)
        sec = section(mesh, sMo_star)
        if sec is None or sec.n_loops != 1 or sec.area < min_area:
            continue
        targets += 1
        oMs_star = inverse(sMo_star)
        stars = {name: model(sec.contour, sec.normals) for name, model in models.items()}
        for _ in range(n_offsets):
            oMs0 = oMs_star @ random_offset(rng)
            start = section(mesh, inverse(oMs0))
            if start is None or start.n_loops != 1:
                continue
            for name, model in models.items():
                s_star, L_star = stars[name]
                sMo, norm = kinematic_servo(mesh, inverse(oMs0), s_star, L_star, model, name, scales[name])
                dist, angle = pose_error(inverse(sMo), oMs_star)
                if not math.isfinite(norm):
                    outcomes[name]["lost"] += 1
                    continue
                pose_errors[name].append((dist, angle))
                if dist < 1e-3 and angle < math.radians(1.0):
                    outcomes[name]["pose"] += 1
                elif norm < 1e-3:
                    outcomes[name]["image only"] += 1
                else:
                    outcomes[name]["stuck"] += 1
    out = {}
    for name in models:
        e = np.array(pose_errors[name]).reshape(-1, 2)
        out[name] = dict(outcomes[name], runs=int(sum(outcomes[name].values())),
                         median_pose_error_mm=float(np.median(e[:, 0]) * 1e3) if len(e) else math.nan,
                         median_pose_error_deg=float(np.degrees(np.median(e[:, 1]))) if len(e) else math.nan)
    return out


def print_basin(results: dict[str, dict]) -> None:
    print(f"\nkinematic servo from ({OFFSET_M * 1e3:g} mm, {OFFSET_DEG:g}°) offsets, L̂ = mean of current and desired:"
          " final probe pose within 1 mm and 1° / image only / stuck / lost (median final pose error)")
    for kind, per_model in results.items():
        for name, r in per_model.items():
            print(f"  {kind:<6}{name:<22}{r['pose']:>4} /{r['image only']:>4} /{r['stuck']:>4} /{r['lost']:>4}"
                  f"  of {r['runs']:>3}   ({r['median_pose_error_mm']:.3g} mm, {r['median_pose_error_deg']:.3g}°)")


def print_table(results: dict, kinds: Sequence[str]) -> None:
    labels = [lab for k in kinds for lab in (k, f"{k} ref")]
    print("cond(diag(1/SCALE6)·L), rows scaled: median / fraction > 1e4  |  rows and columns (mm, deg) scaled:"
          " median / fraction > 1e3;  facet: median relative row change shipped mesh → reference shape")
    head = f"{'candidate':<16}{'unit':>9} " + "".join(f"{lab:>27}" for lab in labels)
    head += "".join(f"{k + ' facet':>12}" for k in kinds)
    print(head)
    for name, e in results.items():
        line = f"{name:<16}{e['unit']:9.2e} "
        for lab in labels:
            s = e[lab]
            line += (f"  {s['median_rows']:8.3g} {s['near_singular_rows']:4.2f} |"
                     f"{s['median_rows_columns']:6.3g} {s['near_singular_rows_columns']:4.2f}")
        line += "".join(f"{e[f'{k} facet_error']:12.3f}" for k in kinds)
        print(line)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cuts", type=int, default=400, help="random cuts per organ (default 400)")
    parser.add_argument("--targets", type=int, default=12, help="servo targets per organ (default 12; 0: skip)")
    parser.add_argument("--offsets", type=int, default=5, help="initial offsets per target (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    kinds = ("heart", "egg")
    data = {kind: collect(kind, args.cuts, rng) for kind in kinds}
    results = study(data)
    print_table(results, kinds)
    five = five_feature_conditions(data)
    print("\n5-feature L (5×6, rows scaled) median cond: " + ", ".join(f"{k} {v:.3g}" for k, v in five.items()))
    chosen = chosen_check(data)
    print(f"\nshipped feature (usvs.vision.features6, SCALE6[5] = {SCALE6[5]:g}):")
    for label, s in chosen.items():
        print(f"  {label:<10} rows: median {s['median_rows']:.3g}, p90 {s['p90_rows']:.3g}, "
              f"> 1e4: {s['near_singular_rows']:.2f} | rows+columns: median {s['median_rows_columns']:.3g}, "
              f"> 1e3: {s['near_singular_rows_columns']:.2f}")
    basins = {}
    if args.targets > 0:
        models: dict[str, FeatureModel] = {"5 features": five_model, "shipped (usvs.vision.features6)": shipped_model}
        models.update({name: candidate_model(name) for name in BASIN_CANDIDATES})
        scales = {"5 features": SCALE, "shipped (usvs.vision.features6)": SCALE6}
        scales.update({name: np.append(SCALE, results[name]["unit"]) for name in BASIN_CANDIDATES})
        basins = {kind: basin(kind, models, scales, args.targets, args.offsets, args.seed + 1) for kind in kinds}
        print_basin(basins)
    elapsed = time.perf_counter() - t0
    payload = {"settings": {"cuts": args.cuts, "seed": args.seed, "order": ORDER, "scale5": SCALE.tolist(),
                            "near_singular_rows": NEAR_SINGULAR_ROWS,
                            "near_singular_rows_columns": NEAR_SINGULAR_ROWS_COLUMNS,
                            "exact_egg_points": EXACT_EGG_POINTS, "targets": args.targets,
                            "offsets": args.offsets, "offset_m": OFFSET_M, "offset_deg": OFFSET_DEG,
                            "servo": {"gain": SERVO_LAW.gain, "inverse": SERVO_LAW.inverse, "dt": SERVO_DT,
                                      "steps": SERVO_STEPS, "estimate_at": "mean"}},
               "candidates": results, "five_feature_median_cond": five, "shipped_feature": chosen,
               "shipped_scale6": SCALE6.tolist(), "basin": basins, "elapsed_s": elapsed}
    print("\nwrote", write_results("features6", payload))
    print(f"elapsed {elapsed:.1f} s")


if __name__ == "__main__":
    main()
