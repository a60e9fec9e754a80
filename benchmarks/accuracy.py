"""Accuracy of the interaction matrices against the exact one, over the workspace.

Ground truth: central finite differences of the exact ellipse features under the probe twist
(`usvs.imaging.ellipsoid.finite_difference_interaction`). Measured, for three ellipsoids (the paper's
(1, 2.5, 4) cm, a near-spheroid (2, 2, 3) cm and the egg estimate (0.56, 0.8, 1.65) cm):

1. `measure_paper_exact`: the paper's L̂ (eqs 7, 20–23) with the exact model (true semi-axes and
   pose): relative error per column, overall and binned by the plane offset and by the angle between
   the plane normal and the long axis. `measure_area_factor`: the ratio paper/exact of the area row
   for vz, checked against its explanation (a weighted mean of |ñ|²·(nx² + ny²) along the contour).
2. `measure_model_errors`: the same with the paper's modelling errors (50 % on the semi-axes, 30° on
   the orientation, 1 cm per position axis), and the local stability condition of IBVS (the
   eigenvalues of L·L̂⁺ have positive real parts) for every model, `stability`.
3. `measure_boundary`: the boundary form with the mesh normals (section of `ellipsoid_mesh`) and with
   the analytic normals on the exact polygon.
4. `measure_poses`: a few named poses with their per-column errors, to quote.

Relative column error (rows scaled by SCALE so all features weigh alike):
‖(L − L_ref)/SCALE‖_col / ‖L_ref/SCALE‖_col.

    python benchmarks/accuracy.py [--trials 300] [--seed 0] [--no-plot]

Writes benchmarks/results/accuracy.json and benchmarks/results/accuracy.png. Sections are functions on a
shared list of `CutData` (one per random cut, ground truth computed once), so more measurements (e.g. the
B-mode features) can be added as further `measure_*` functions called from `main`.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import RESULTS, write_results  # noqa: E402

from usvs.geometry import inverse, make_pose  # noqa: E402
from usvs.imaging.ellipsoid import (  # noqa: E402
    EllipseSection,
    ellipse_polygon,
    exact_features,
    exact_section,
    finite_difference_interaction,
    section_normals,
)
from usvs.imaging.organs import ellipsoid_mesh  # noqa: E402
from usvs.imaging.section import section  # noqa: E402
from usvs.vision.features import SCALE, features  # noqa: E402
from usvs.vision.interaction import boundary_interaction, paper_interaction  # noqa: E402
from usvs.vision.moments import polygon_moments  # noqa: E402
from usvs.vision.servo import pseudo_inverse  # noqa: E402

COLUMNS = ("vx", "vy", "vz", "wx", "wy", "wz")
OUT_OF_PLANE = (2, 3, 4)

#: The shapes measured: name → semi-axes (a1, a2, a3) in metres (the long axis is z for all three).
SHAPES: dict[str, np.ndarray] = {
    "paper ellipsoid (1, 2.5, 4) cm": np.array([0.01, 0.025, 0.04]),
    "near-spheroid (2, 2, 3) cm": np.array([0.02, 0.02, 0.03]),
    "egg estimate (0.56, 0.8, 1.65) cm": np.array([0.0056, 0.008, 0.0165]),
}

POLYGON_POINTS = 2000  # vertices of the exact-ellipse polygon (moment error ~1e-6 relative)
MAX_OFFSET = 0.9  # largest plane offset sampled, relative to the support distance h(n)
MIN_ECCENTRICITY = 0.1  # (A − B)/A: below it α is ill-defined and its row of L blows up
OFFSET_EDGES = np.array([0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9])
ANGLE_EDGES = np.array([0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0])  # degrees
MESH_FREQUENCIES = (10, 20)  # geodesic frequency of ellipsoid_mesh: 20·f² faces (10 is the default)

# The paper's modelling errors (Section IV-A): 50 % on each semi-axis, 30° between the true and the
# estimated organ orientation, 1 cm on each of the three position axes.
AXIS_ERROR = 0.5
ROTATION_ERROR = np.deg2rad(30.0)
POSITION_ERROR = 0.01


# ----------------------------------------------------------------------------------------------------------
# Cuts and ground truth


@dataclass(frozen=True)
class CutData:
    """One oblique cut of an ellipsoid with its ground truth.

    sMo: (4, 4) true organ pose in {s}; normal_o: (3,) unit plane normal (the z axis of {s}) in {o};
    offset: distance of the plane from the centre over the largest one for this normal, in [0, 1);
    long_axis_angle: angle between the plane normal and the long axis of the ellipsoid, degrees in [0, 90];
    ell: exact section; polygon: (POLYGON_POINTS, 2) exact ellipse polygon in {s}, m; M: its moments
    (order 4); L_ref: (5, 6) exact interaction matrix (central finite differences).
    """

    sMo: np.ndarray
    normal_o: np.ndarray
    offset: float
    long_axis_angle: float
    ell: EllipseSection
    polygon: np.ndarray
    M: np.ndarray
    L_ref: np.ndarray


def support_distance(axes: np.ndarray, normal_o: np.ndarray) -> float:
    """h(n) = sqrt(Σ aᵢ² nᵢ²): distance from the centre of the tangent plane of normal n (m)."""
    return float(np.sqrt(np.sum((axes * normal_o) ** 2)))


def cut_pose(
    axes: np.ndarray, normal_o, offset: float, inplane_angle: float, origin_xy=(0.0, -0.02)
) -> np.ndarray:
    """sMo of the plane of unit normal `normal_o` ({o}) at `offset`·h(n) from the centre.

    The probe's x axis is turned by `inplane_angle` (rad) in the plane; the probe origin is at
    `origin_xy` (m, in {s}) from the plane's closest point to the centre, so that with y < 0 the
    section lies at positive depth, as in a B-scan.
    """
    n = np.asarray(normal_o, float) / np.linalg.norm(normal_o)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    c, s = np.cos(inplane_angle), np.sin(inplane_angle)
    x_axis, y_axis = c * u + s * w, -s * u + c * w
    oRs = np.stack([x_axis, y_axis, n], axis=1)
    center = offset * support_distance(axes, n) * n
    origin = center + oRs @ np.array([origin_xy[0], origin_xy[1], 0.0])
    return inverse(make_pose(oRs, origin))


def exact_L(axes: np.ndarray, sMo: np.ndarray) -> np.ndarray:
    """(5, 6) exact interaction matrix by central finite differences of the exact features."""
    return finite_difference_interaction(lambda T: exact_features(exact_section(axes, T)), sMo, step=1e-6)


def make_cut(axes: np.ndarray, sMo: np.ndarray) -> CutData | None:
    """The `CutData` of a pose, or None when the section misses the ellipsoid or is near-circular."""
    ell = exact_section(axes, sMo)
    if ell is None:
        return None
    A, B = ell.semi_axes
    if (A - B) / A < MIN_ECCENTRICITY:
        return None
    normal_o = inverse(sMo)[:3, 2]
    offset = abs(float(sMo[2, 3])) / support_distance(axes, normal_o)  # sto_z: the centre's distance
    long_axis = np.argmax(axes)
    angle = float(np.degrees(np.arccos(min(1.0, abs(normal_o[long_axis])))))
    P = ellipse_polygon(ell, POLYGON_POINTS)
    return CutData(sMo, normal_o, offset, angle, ell, P, polygon_moments(P, order=4), exact_L(axes, sMo))


def sample_cuts(rng: np.random.Generator, axes: np.ndarray, n: int) -> tuple[list[CutData], int]:
    """n random oblique cuts: normal uniform on the sphere, offset uniform in [0, MAX_OFFSET]·h(n),
    in-plane angle uniform, probe origin offset in the plane by (U(−1, 1), U(−3, −1)) cm as in
    tests/conftest.py:random_cut. Near-circular sections are rejected; returns (cuts, rejected)."""
    cuts: list[CutData] = []
    rejected = 0
    while len(cuts) < n:
        normal = rng.normal(size=3)
        sMo = cut_pose(
            axes,
            normal / np.linalg.norm(normal),
            rng.uniform(0.0, MAX_OFFSET),
            rng.uniform(0.0, 2.0 * np.pi),
            (rng.uniform(-0.01, 0.01), rng.uniform(-0.03, -0.01)),
        )
        cut = make_cut(axes, sMo)
        if cut is None:
            rejected += 1
        else:
            cuts.append(cut)
    return cuts, rejected


# ----------------------------------------------------------------------------------------------------------
# Metrics


def column_errors(L: np.ndarray, L_ref: np.ndarray) -> np.ndarray:
    """Relative error (6,) per column, rows scaled by SCALE so that all features weigh alike."""
    D, R = (L - L_ref) / SCALE[:, None], L_ref / SCALE[:, None]
    return np.linalg.norm(D, axis=0) / np.linalg.norm(R, axis=0)


def summarize(errors: np.ndarray) -> dict[str, dict[str, float]]:
    """{column: {median, p90, max}} of per-cut errors (n, 6)."""
    return {
        c: {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)), "max": float(np.max(e))}
        for c, e in zip(COLUMNS, errors.T, strict=True)
    }


def binned(errors: np.ndarray, values: np.ndarray, edges: np.ndarray) -> list[dict]:
    """Median error per column (out-of-plane columns) of the cuts whose `values` fall in each bin."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (values >= lo) & (values < hi if hi < edges[-1] else values <= hi)
        row = {"lo": float(lo), "hi": float(hi), "count": int(sel.sum())}
        for k in OUT_OF_PLANE:
            row[COLUMNS[k]] = float(np.median(errors[sel, k])) if sel.any() else None
        out.append(row)
    return out


def stability(L: np.ndarray, L_hat: np.ndarray) -> tuple[float, float]:
    """(min Re eig(L·L̂⁺), min eig of the symmetric part of S⁻¹·L·L̂⁺·S): the local IBVS conditions.

    ė = −λ·L·L̂⁺·e near the goal: the error converges locally iff every eigenvalue of L·L̂⁺ (5, 5) has a
    positive real part (the first value, invariant to the row scaling). The second value is the smallest
    eigenvalue of the symmetric part of S⁻¹·L·L̂⁺·S (S = diag(SCALE)): when positive, the scaled error norm
    ‖e/SCALE‖ decreases monotonically (a sufficient, stricter condition). L̂⁺ is the servo's eq-29 inverse.
    """
    Ls, Lhs = L / SCALE[:, None], L_hat / SCALE[:, None]
    pinv, _ = pseudo_inverse(Lhs, "pinv")
    G = Ls @ pinv
    return float(np.min(np.linalg.eigvals(G).real)), float(np.min(np.linalg.eigvalsh(0.5 * (G + G.T))))


def stability_summary(values: np.ndarray) -> dict[str, float]:
    """Fractions and medians of `stability` values (n, 2) over the cuts."""
    return {
        "stable_fraction": float(np.mean(values[:, 0] > 0.0)),
        "monotone_fraction": float(np.mean(values[:, 1] > 0.0)),
        "median_min_real_eig": float(np.median(values[:, 0])),
        "p10_min_real_eig": float(np.percentile(values[:, 0], 10)),
    }


# ----------------------------------------------------------------------------------------------------------
# Modelling errors


def estimated_model(
    axes: np.ndarray, sMo: np.ndarray, axis_factors=(1.0, 1.0, 1.0), rotation=None, position=(0.0, 0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """(estimated axes, estimated sMo): axes·factors and sMo·ΔM, ΔM = (rotation, position) in {o}
    (the scene's convention bMo_est = bMo_true·organ_pose_error)."""
    dM = make_pose(np.eye(3) if rotation is None else rotation, position)
    return axes * np.asarray(axis_factors, float), sMo @ dM


def random_model_errors(rng: np.random.Generator) -> dict[str, dict]:
    """One random draw of each modelling error (kwargs of `estimated_model`): semi-axes each ×(1 ± 50 %),
    a 30° rotation about a random axis, ±1 cm on each position axis of {o}; "all" combines the three, and
    "all, fixed" is the deterministic (+50 %, 30° about (1, 1, 1)/√3, +1 cm) combination."""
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
        "all, fixed (+50 %, 30°, +1 cm)": {
            "axis_factors": np.full(3, 1.0 + AXIS_ERROR),
            "rotation": fixed_rotation,
            "position": np.full(3, POSITION_ERROR),
        },
    }


# ----------------------------------------------------------------------------------------------------------
# Measurements


def measure_paper_exact(axes: np.ndarray, cuts: Sequence[CutData]) -> dict:
    """1. The paper's L̂ with the exact model vs L_ref: per-column errors, binned by offset and angle."""
    err = np.array([column_errors(paper_interaction(c.M, c.sMo, axes), c.L_ref) for c in cuts])
    offsets = np.array([c.offset for c in cuts])
    angles = np.array([c.long_axis_angle for c in cuts])
    return {
        "summary": summarize(err),
        "by_offset": binned(err, offsets, OFFSET_EDGES),
        "by_long_axis_angle_deg": binned(err, angles, ANGLE_EDGES),
        "samples": {
            "offset": np.round(offsets, 4).tolist(),
            "long_axis_angle_deg": np.round(angles, 2).tolist(),
            "errors": [[float(f"{v:.4g}") for v in row] for row in err],
        },
    }


def contour_speed_terms(axes: np.ndarray, cut: CutData) -> dict[str, float]:
    """Area-row integrals on the exact polygon (midpoint rule), the explanation of the paper/exact ratio.

    Along the contour, with n the unit surface normal in {s}, ρ = sqrt(nx² + ny²), ñ of eq 20 (∥ n when
    the model is exact) and ν = (nx, ny)/ρ the outward normal of the contour, the normal speed per unit vz
    is exactly −nz/ρ, and the paper's (eq 13) is −(ñx·ñz, ñy·ñz)·ν = −|ñ|²·nz·ρ, i.e. g = |ñ|²·ρ² times the
    exact one. So ȧ_vz(paper)/ȧ_vz(exact) = ∮ g·k ds / ∮ k ds, a k-weighted mean of g (k = nz/ρ).
    """
    P = cut.polygon
    n = section_normals(axes, cut.sMo, P)
    mid = 0.5 * (P + np.roll(P, -1, axis=0))
    ds = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    R, t = cut.sMo[:3, :3], cut.sMo[:3, 3]
    C = np.diag(axes.mean() / axes**2)
    nt = (np.c_[mid, np.zeros(len(mid))] - t) @ (R @ C @ R.T).T  # eq 20, one row per point
    edge = np.roll(P, -1, axis=0) - P
    nu_ds = np.c_[edge[:, 1], -edge[:, 0]]  # ccw polygon: outward normal times ds
    rho = np.hypot(n[:, 0], n[:, 1])
    k = n[:, 2] / rho
    g = np.sum(nt**2, axis=1) * rho**2
    return {
        "paper_field": float(np.sum(-nt[:, 0] * nt[:, 2] * nu_ds[:, 0] - nt[:, 1] * nt[:, 2] * nu_ds[:, 1])),
        "paper_g_weighted": float(np.sum(-g * k * ds)),
        "exact_speed": float(np.sum(-k * ds)),
        "cancellation": float(abs(np.sum(k * ds)) / np.sum(np.abs(k) * ds)),
        "g_min": float(g.min()),
        "g_max": float(g.max()),
    }


def measure_area_factor(axes: np.ndarray, cuts: Sequence[CutData]) -> dict:
    """1b. Ratio paper/exact of ȧ per vz (L[4, 2]) and its explanation (`contour_speed_terms`)."""
    ratios, predicted, checks_paper, checks_exact, cancel, gmin, gmax = [], [], [], [], [], [], []
    for c in cuts:
        L_p = paper_interaction(c.M, c.sMo, axes)
        terms = contour_speed_terms(axes, c)
        scale = abs(terms["exact_speed"]) / max(terms["cancellation"], 1e-12)  # ∮|k| ds
        ratios.append(L_p[4, 2] / c.L_ref[4, 2])
        predicted.append(terms["paper_g_weighted"] / terms["exact_speed"])
        # relative to ∮|k|ds·max g (paper) and ∮|k|ds (exact), so that cancellation does not inflate them
        checks_paper.append(abs(L_p[4, 2] - terms["paper_g_weighted"]) / (scale * terms["g_max"]))
        checks_exact.append(abs(c.L_ref[4, 2] - terms["exact_speed"]) / scale)
        cancel.append(terms["cancellation"])
        gmin.append(terms["g_min"])
        gmax.append(terms["g_max"])
    ratios, predicted, cancel = np.array(ratios), np.array(predicted), np.array(cancel)
    offsets = np.array([c.offset for c in cuts])
    ok = cancel > 0.2  # the ratio is meaningful only where ∮ k ds does not cancel (central cuts: ȧ_vz ≈ 0)
    by_offset = []
    for lo, hi in zip(OFFSET_EDGES[:-1], OFFSET_EDGES[1:], strict=True):
        sel = ok & (offsets >= lo) & (offsets <= hi)
        by_offset.append({
            "lo": float(lo), "hi": float(hi), "count": int(sel.sum()),
            "median_ratio": float(np.median(ratios[sel])) if sel.any() else None,
            "p10_ratio": float(np.percentile(ratios[sel], 10)) if sel.any() else None,
            "p90_ratio": float(np.percentile(ratios[sel], 90)) if sel.any() else None,
        })
    return {
        "max_check_paper_equals_g_weighted_exact_speed": float(np.max(checks_paper)),
        "max_check_exact_equals_minus_nz_over_rho": float(np.max(checks_exact)),
        "max_ratio_vs_prediction_rel": float(np.max(np.abs(ratios[ok] - predicted[ok]) / np.abs(ratios[ok]))),
        "meaningful_cuts": int(ok.sum()),
        "ratio_median": float(np.median(ratios[ok])),
        "ratio_p10": float(np.percentile(ratios[ok], 10)),
        "ratio_p90": float(np.percentile(ratios[ok], 90)),
        "ratio_min": float(np.min(ratios[ok])),
        "ratio_max": float(np.max(ratios[ok])),
        "g_range_median": [float(np.median(gmin)), float(np.median(gmax))],
        "g_range_extreme": [float(np.min(gmin)), float(np.max(gmax))],
        "by_offset": by_offset,
    }


def sphere_ratio_check(rng: np.random.Generator, radius: float = 0.02, n: int = 50) -> dict:
    """For a sphere |ñ| = 1 and nz = d/R on the whole contour, so the ratio is exactly 1 − (d/R)²."""
    axes = np.full(3, radius)
    dev = []
    for _ in range(n):
        normal = rng.normal(size=3)
        offset = rng.uniform(0.2, MAX_OFFSET)
        sMo = cut_pose(axes, normal / np.linalg.norm(normal), offset, rng.uniform(0, 2 * np.pi))
        ell = exact_section(axes, sMo)
        P = ellipse_polygon(ell, POLYGON_POINTS)
        L_p = paper_interaction(polygon_moments(P), sMo, axes)
        L_e = exact_L(axes, sMo)
        dev.append(abs(L_p[4, 2] / L_e[4, 2] - (1.0 - offset**2)))
    return {"cuts": n, "max_abs_deviation_from_1_minus_offset_sq": float(np.max(dev))}


def measure_model_errors(axes: np.ndarray, cuts: Sequence[CutData], rng: np.random.Generator) -> dict:
    """2. The paper's L̂ with modelling errors: per-column errors and local stability, per error kind;
    the exact model and the exact L itself (sanity: stable 100 %) as references."""
    errors: dict[str, list] = {}
    stab: dict[str, list] = {"exact L (reference)": [], "paper, exact model": []}
    for c in cuts:
        stab["exact L (reference)"].append(stability(c.L_ref, c.L_ref))
        stab["paper, exact model"].append(stability(c.L_ref, paper_interaction(c.M, c.sMo, axes)))
        for name, kw in random_model_errors(rng).items():
            axes_hat, sMo_hat = estimated_model(axes, c.sMo, **kw)
            L_hat = paper_interaction(c.M, sMo_hat, axes_hat)
            errors.setdefault(name, []).append(column_errors(L_hat, c.L_ref))
            stab.setdefault(name, []).append(stability(c.L_ref, L_hat))
    return {
        "errors": {k: summarize(np.array(v)) for k, v in errors.items()},
        "errors_samples_all_three": [[float(f"{x:.4g}") for x in row] for row in errors["all three"]],
        "stability": {k: stability_summary(np.array(v)) for k, v in stab.items()},
    }


def mesh_features_fn(mesh) -> Callable[[np.ndarray], np.ndarray]:
    """sMo → features of the mesh section (for finite differences of the mesh's own features)."""
    return lambda T: features(polygon_moments(section(mesh, T).contour, order=2))


def measure_boundary(axes: np.ndarray, cuts: Sequence[CutData]) -> dict:
    """3. The boundary form: analytic normals on the exact polygon, and mesh normals on the mesh section
    (vs the exact ellipse L, and vs finite differences of the mesh section itself); the paper's L̂ on the
    mesh contour (what the simulator computes) and the stability of the mesh boundary form."""
    analytic = np.array([
        column_errors(boundary_interaction(c.polygon, section_normals(axes, c.sMo, c.polygon)), c.L_ref)
        for c in cuts
    ])
    out = {"analytic normals, exact polygon": {"vs_exact": summarize(analytic)}}
    for f in MESH_FREQUENCIES:
        mesh = ellipsoid_mesh(axes, frequency=f)
        vs_exact, vs_mesh_fd, paper_mesh, stab, offsets = [], [], [], [], []
        for c in cuts:
            sec = section(mesh, c.sMo)
            if sec is None:
                continue
            offsets.append(c.offset)
            L_b = boundary_interaction(sec.contour, sec.normals)
            vs_exact.append(column_errors(L_b, c.L_ref))
            vs_mesh_fd.append(column_errors(L_b, finite_difference_interaction(mesh_features_fn(mesh), c.sMo)))
            L_pm = paper_interaction(polygon_moments(sec.contour, order=4), c.sMo, axes)
            paper_mesh.append(column_errors(L_pm, c.L_ref))
            stab.append(stability(c.L_ref, L_b))
        out[f"mesh normals, {len(mesh.faces)} faces"] = {
            "vs_exact": summarize(np.array(vs_exact)),
            "vs_exact_by_offset": binned(np.array(vs_exact), np.array(offsets), OFFSET_EDGES),
            "vs_mesh_finite_differences": summarize(np.array(vs_mesh_fd)),
            "paper_on_mesh_contour_vs_exact": summarize(np.array(paper_mesh)),
            "stability": stability_summary(np.array(stab)),
            "cuts": len(vs_exact),
        }
    return out


#: Named poses on the paper ellipsoid: (plane normal in {o}, offset/h(n), in-plane angle rad, origin (x, y) m).
NAMED_POSES = {
    "central oblique": ((1.0, 1.0, 1.0), 0.1, 0.3, (0.0, -0.02)),
    "mid offset, 45° to long axis": ((0.0, 1.0, 1.0), 0.5, 1.0, (0.005, -0.02)),
    "off-centre near a thin side": ((1.0, 0.3, 0.4), 0.75, -0.5, (-0.005, -0.025)),
    "near the tip of the long axis": ((0.2, 0.3, 1.0), 0.8, 0.0, (0.0, -0.015)),
}


def measure_poses(axes: np.ndarray) -> dict:
    """4. Per-column errors at the `NAMED_POSES` (paper exact model, paper with the fixed paper error,
    mesh boundary form with the default mesh), with the area-row ratio and the stability margins."""
    mesh = ellipsoid_mesh(axes)
    fixed = random_model_errors(np.random.default_rng(0))["all, fixed (+50 %, 30°, +1 cm)"]
    out = {}
    for name, (normal, offset, psi, origin) in NAMED_POSES.items():
        sMo = cut_pose(axes, np.asarray(normal, float), offset, psi, origin)
        c = make_cut(axes, sMo)
        if c is None:
            raise RuntimeError(f"named pose {name!r} gives no usable section")
        L_p = paper_interaction(c.M, c.sMo, axes)
        axes_hat, sMo_hat = estimated_model(axes, c.sMo, **fixed)
        L_pe = paper_interaction(c.M, sMo_hat, axes_hat)
        sec = section(mesh, c.sMo)
        L_b = boundary_interaction(sec.contour, sec.normals)
        oMs = inverse(c.sMo)
        out[name] = {
            "oMs_position_m": np.round(oMs[:3, 3], 6).tolist(),
            "oMs_rotvec_rad": np.round(Rotation.from_matrix(oMs[:3, :3]).as_rotvec(), 6).tolist(),
            "normal_o": np.round(c.normal_o, 4).tolist(),
            "offset": round(c.offset, 4),
            "long_axis_angle_deg": round(c.long_axis_angle, 2),
            "section_semi_axes_cm": np.round(c.ell.semi_axes * 100, 3).tolist(),
            "paper_exact": column_errors(L_p, c.L_ref).tolist(),
            "paper_fixed_error": column_errors(L_pe, c.L_ref).tolist(),
            "boundary_mesh": column_errors(L_b, c.L_ref).tolist(),
            "area_vz_ratio_paper_over_exact": float(L_p[4, 2] / c.L_ref[4, 2]),
            "min_real_eig": {"paper_exact": stability(c.L_ref, L_p)[0],
                             "paper_fixed_error": stability(c.L_ref, L_pe)[0],
                             "boundary_mesh": stability(c.L_ref, L_b)[0]},
        }
    return out


# ----------------------------------------------------------------------------------------------------------
# Output


def _fmt(x: float | None) -> str:
    if x is None:
        return "      —"
    if x < 5e-4:  # below 0.05 %: show the order of magnitude
        return f"{100 * x:7.0e}"
    return f"{100 * x:7.1f}" if x < 10 else f"{100 * x:7.0f}"


def print_summary(title: str, summary: dict, columns=COLUMNS) -> None:
    """Rows median/p90/max, one column per twist component, in %."""
    print(f"  {title}  (relative column error, %)")
    print("    " + f"{'':<8}" + "".join(f"{c:>8}" for c in columns))
    for stat in ("median", "p90", "max"):
        print("    " + f"{stat:<8}" + "".join(f"{_fmt(summary[c][stat]):>8}" for c in columns))


def print_bins(title: str, bins: list[dict], unit: str) -> None:
    print(f"  {title}  (median relative error %, out-of-plane columns)")
    print(f"    {'bin ' + unit:<14}{'n':>5}" + "".join(f"{COLUMNS[k]:>8}" for k in OUT_OF_PLANE))
    for b in bins:
        label = f"{b['lo']:g}–{b['hi']:g}"
        print(f"    {label:<14}{b['count']:>5}" + "".join(f"{_fmt(b[COLUMNS[k]]):>8}" for k in OUT_OF_PLANE))


def report_shape(name: str, r: dict) -> None:
    print(f"\n=== {name}: {r['cuts']} cuts ({r['rejected']} near-circular sections rejected) ===")
    print_summary("1. paper L̂, exact model", r["paper_exact"]["summary"])
    print_bins("   by plane offset d/h", r["paper_exact"]["by_offset"], "d/h")
    print_bins("   by angle normal–long axis", r["paper_exact"]["by_long_axis_angle_deg"], "deg")
    f = r["area_factor"]
    print(f"  1b. area row, ȧ per vz, ratio paper/exact ({f['meaningful_cuts']} cuts without cancellation):"
          f" median {f['ratio_median']:.2f}, p10–p90 {f['ratio_p10']:.2f}–{f['ratio_p90']:.2f},"
          f" range {f['ratio_min']:.2f}–{f['ratio_max']:.2f}")
    print(f"      g = |ñ|²(nx²+ny²) along a contour: median range {f['g_range_median'][0]:.2f}–"
          f"{f['g_range_median'][1]:.2f}, extreme {f['g_range_extreme'][0]:.3f}–{f['g_range_extreme'][1]:.2f}")
    print(f"      check paper ȧ_vz = −∮|ñ|²nzρ ds: {f['max_check_paper_equals_g_weighted_exact_speed']:.1e};"
          f" exact ȧ_vz = −∮nz/ρ ds: {f['max_check_exact_equals_minus_nz_over_rho']:.1e};"
          f" ratio vs k-weighted mean of g: {f['max_ratio_vs_prediction_rel']:.1e} (max rel)")
    print("      by offset: " + ", ".join(
        f"{b['lo']:g}–{b['hi']:g}: {b['median_ratio']:.2f} (n={b['count']})" for b in f["by_offset"] if b["count"]))
    for kind, s in r["model_errors"]["errors"].items():
        print_summary(f"2. paper L̂, {kind}", s, [COLUMNS[k] for k in OUT_OF_PLANE])
    print("  2b. local stability over the cuts: Re eig(L·L̂⁺) > 0 (stable), sym. part PD in SCALE units (monotone)")
    print(f"    {'model':<34}{'stable':>8}{'monotone':>10}{'med min Re':>12}{'p10 min Re':>12}")
    stab = dict(r["model_errors"]["stability"])
    for key, b in r["boundary"].items():
        if "stability" in b:
            stab[f"boundary, {key}"] = b["stability"]
    for kind, s in stab.items():
        print(f"    {kind:<34}{100 * s['stable_fraction']:>7.1f}%{100 * s['monotone_fraction']:>9.1f}%"
              f"{s['median_min_real_eig']:>12.3f}{s['p10_min_real_eig']:>12.3f}")
    for key, b in r["boundary"].items():
        print_summary(f"3. boundary form, {key}, vs exact L", b["vs_exact"])
        if "vs_mesh_finite_differences" in b:
            print_bins("   by plane offset d/h", b["vs_exact_by_offset"], "d/h")
            print_summary(f"   same vs finite differences of the mesh section ({b['cuts']} cuts)",
                          b["vs_mesh_finite_differences"])
            print_summary("   paper L̂ (exact model) on the mesh contour, vs exact L",
                          b["paper_on_mesh_contour_vs_exact"], [COLUMNS[k] for k in OUT_OF_PLANE])


def report_poses(poses: dict) -> None:
    print("\n=== 4. named poses, paper ellipsoid: relative column error % (vx vy vz wx wy wz) ===")
    for name, p in poses.items():
        print(f"  {name}: normal_o {p['normal_o']}, d/h {p['offset']:.2f}, {p['long_axis_angle_deg']:.0f}° to"
              f" long axis, section {p['section_semi_axes_cm']} cm, ȧ_vz ratio"
              f" {p['area_vz_ratio_paper_over_exact']:.2f}")
        for model in ("paper_exact", "paper_fixed_error", "boundary_mesh"):
            print(f"    {model:<20}" + "".join(f"{_fmt(v):>8}" for v in p[model])
                  + f"   min Re eig {p['min_real_eig'][model]:.3f}")


def plot(results: dict, path: Path) -> None:
    """Paper-vs-exact error per out-of-plane column against the plane offset: exact model (top row),
    all three modelling errors (bottom row), one panel per shape, with bin medians."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shapes = list(results)
    fig, axs = plt.subplots(2, len(shapes), figsize=(5 * len(shapes), 8), sharex=True, sharey="row")
    colors = {"vz": "tab:blue", "wx": "tab:orange", "wy": "tab:green"}
    centers = 0.5 * (OFFSET_EDGES[:-1] + OFFSET_EDGES[1:])
    for j, name in enumerate(shapes):
        r = results[name]
        off = np.array(r["paper_exact"]["samples"]["offset"])
        rows = (("exact model", np.array(r["paper_exact"]["samples"]["errors"])),
                ("50 % axes, 30°, 1 cm/axis", np.array(r["model_errors"]["errors_samples_all_three"])))
        for i, (label, err) in enumerate(rows):
            ax = axs[i, j]
            for k in OUT_OF_PLANE:
                c = COLUMNS[k]
                ax.scatter(off, 100 * err[:, k], s=6, alpha=0.35, color=colors[c])
                med = [np.median(err[(off >= lo) & (off <= hi), k]) if np.any((off >= lo) & (off <= hi))
                       else np.nan for lo, hi in zip(OFFSET_EDGES[:-1], OFFSET_EDGES[1:], strict=True)]
                ax.plot(centers, 100 * np.array(med), "-o", color=colors[c], label=f"{c} (bin median)")
            ax.axhline(100.0, color="k", lw=0.8, ls="--")
            ax.set_yscale("log")
            ax.set_title(f"{name}\npaper L̂, {label}", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            if j == 0:
                ax.set_ylabel("relative column error vs exact L (%)")
            if i == 1:
                ax.set_xlabel("plane offset from centre / largest offset (d/h)")
    axs[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_shape(axes: np.ndarray, trials: int, rng: np.random.Generator) -> dict:
    """All per-shape measurements on one shared set of cuts."""
    cuts, rejected = sample_cuts(rng, axes, trials)
    return {
        "axes_m": axes.tolist(),
        "cuts": len(cuts),
        "rejected": rejected,
        "paper_exact": measure_paper_exact(axes, cuts),
        "area_factor": measure_area_factor(axes, cuts),
        "model_errors": measure_model_errors(axes, cuts, rng),
        "boundary": measure_boundary(axes, cuts),
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=300, help="random cuts per shape (default 300)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--no-plot", action="store_true", help="skip the PNG")
    args = parser.parse_args(argv)
    if args.trials < 10:
        parser.error("--trials must be at least 10")
    t0 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    results = {name: run_shape(axes, args.trials, rng) for name, axes in SHAPES.items()}
    for name, r in results.items():
        report_shape(name, r)
    sphere = sphere_ratio_check(rng)
    dev = sphere["max_abs_deviation_from_1_minus_offset_sq"]
    print(f"\n  sphere check, ȧ_vz ratio = 1 − (d/R)²: max deviation {dev:.1e} over {sphere['cuts']} cuts")
    poses = measure_poses(SHAPES["paper ellipsoid (1, 2.5, 4) cm"])
    report_poses(poses)
    elapsed = time.perf_counter() - t0
    payload = {
        "settings": {"trials": args.trials, "seed": args.seed, "polygon_points": POLYGON_POINTS,
                     "max_offset": MAX_OFFSET, "min_eccentricity": MIN_ECCENTRICITY,
                     "mesh_frequencies": list(MESH_FREQUENCIES), "scale": SCALE.tolist(),
                     "model_errors": {"axes": AXIS_ERROR, "rotation_deg": 30.0, "position_m": POSITION_ERROR}},
        "shapes": results,
        "sphere_check": sphere,
        "named_poses": poses,
        "elapsed_s": elapsed,
    }
    print("\nwrote", write_results("accuracy", payload))
    if not args.no_plot:
        png = RESULTS / "accuracy.png"
        plot(results, png)
        print("wrote", png)
    print(f"elapsed {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
