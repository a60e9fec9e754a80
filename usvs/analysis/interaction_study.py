"""The accuracy study of `benchmarks/accuracy.py`: the interaction matrices against the exact one.

Ground truth: central finite differences of the exact ellipse features under the probe twist
(`usvs.analysis.cuts.exact_L`). For one ellipsoid (semi-axes (3,) m) and a shared list of `CutData`:

1. `measure_paper_exact`: the paper's L̂ (eqs 7, 20–23) with the exact model (true semi-axes and pose):
   relative error per column, overall and binned by the plane offset and by the angle between the plane
   normal and the long axis. `measure_area_factor`: the ratio paper/exact of the area row for vz, checked
   against its explanation (a weighted mean of |ñ|²·(nx² + ny²) along the contour).
2. `measure_model_errors`: the same with the paper's modelling errors (`usvs.analysis.model_errors`), and
   the local stability condition of IBVS (`usvs.analysis.accuracy.stability`) for every model.
3. `measure_boundary`: the boundary form with the mesh normals (section of `ellipsoid_mesh`) and with the
   analytic normals on the exact polygon.
4. `measure_poses`: a few named poses with their per-column errors, to quote.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from usvs.analysis.accuracy import binned, column_errors, stability, stability_summary, summarize
from usvs.analysis.cuts import (
    MAX_OFFSET,
    MIN_ECCENTRICITY,
    POLYGON_POINTS,
    CutData,
    cut_pose,
    exact_L,
    make_cut,
    sample_cuts,
)
from usvs.analysis.model_errors import AXIS_ERROR, FIXED, POSITION_ERROR, estimated_model, random_model_errors
from usvs.geometry import inverse
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, finite_difference_interaction, section_normals
from usvs.imaging.organs import ellipsoid_mesh
from usvs.imaging.section import section
from usvs.vision.features import SCALE, features
from usvs.vision.interaction import boundary_interaction, paper_interaction
from usvs.vision.moments import polygon_moments

#: The shapes measured: name → semi-axes (a1, a2, a3) in metres (the long axis is z for all three).
SHAPES: dict[str, np.ndarray] = {
    "paper ellipsoid (1, 2.5, 4) cm": np.array([0.01, 0.025, 0.04]),
    "near-spheroid (2, 2, 3) cm": np.array([0.02, 0.02, 0.03]),
    "egg estimate (0.56, 0.8, 1.65) cm": np.array([0.0056, 0.008, 0.0165]),
}

OFFSET_EDGES = np.array([0.0, 0.15, 0.3, 0.45, 0.6, 0.75, 0.9])
ANGLE_EDGES = np.array([0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0])  # degrees
MESH_FREQUENCIES = (10, 20)  # geodesic frequency of ellipsoid_mesh: 20·f² faces (10 is the default)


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


def mesh_features_fn(mesh: trimesh.Trimesh) -> Callable[[np.ndarray], np.ndarray]:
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
    fixed = random_model_errors(np.random.default_rng(0))[FIXED]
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




def settings(trials: int, seed: int) -> dict:
    """The study's settings, for its JSON output."""
    return {"trials": trials, "seed": seed, "polygon_points": POLYGON_POINTS, "max_offset": MAX_OFFSET,
            "min_eccentricity": MIN_ECCENTRICITY, "mesh_frequencies": list(MESH_FREQUENCIES),
            "scale": SCALE.tolist(),
            "model_errors": {"axes": AXIS_ERROR, "rotation_deg": 30.0, "position_m": POSITION_ERROR}}
