"""The sixth feature χ and its interaction row against ground truth: finite differences of mesh sections and
of exact ellipse sections, invariances, and the kinematic closed loop that it is for (probe pose reached)."""

import math

import numpy as np
import pytest
from conftest import PAPER_AXES, random_cut

from usvs.geometry import inverse, pose_error, pose_from_rotvec, twist_exp
from usvs.imaging.ellipsoid import (
    ellipse_polygon,
    exact_features,
    exact_section,
    finite_difference_interaction,
    section_normals,
)
from usvs.imaging.organs import egg_mesh, half_extents, heart_mesh
from usvs.imaging.section import section
from usvs.vision.feature_set import PaperChiFeatures
from usvs.vision.features import MOMENT_INDICES, SCALE, feature_error, features
from usvs.vision.features6 import (
    MOMENT6_INDICES,
    SCALE6,
    boundary_interaction6,
    complex_moments,
    feature6_jacobian,
    features6,
)
from usvs.vision.interaction import boundary_interaction, boundary_moment_interaction, boundary_moment_rows
from usvs.vision.moments import polygon_moments
from usvs.vision.servo import ServoLaw, combine_interaction, control_twist

ORDER3 = [(i, k - i) for k in range(4) for i in range(k, -1, -1)]


@pytest.fixture(scope="module")
def organs():
    return {"heart": heart_mesh(), "egg": egg_mesh()}


SIX = PaperChiFeatures()
"""The six-feature set: its error wraps α only, its norm uses SCALE6."""


def mesh_cuts(mesh, n, seed):
    """n random oblique cuts with one loop of reasonable size (≥ 20 % of π·(two smallest half-extents))."""
    rng = np.random.default_rng(seed)
    ext = half_extents(mesh)
    small = np.sort(ext)
    out = []
    while len(out) < n:
        sMo = random_cut(rng, ext, depth=0.6)
        sec = section(mesh, sMo)
        if sec is not None and sec.n_loops == 1 and sec.area > 0.2 * math.pi * small[0] * small[1]:
            out.append(sMo)
    return out


def mesh_features6(mesh):
    return lambda T: features6(polygon_moments(section(mesh, T).contour, 3))


def finite_difference_interaction6(feature_fn, sMo, step):
    """Central differences (6, 6): `usvs.imaging.ellipsoid.finite_difference_interaction` (5 rows, α wrapped) on the
    first five features, and on χ placed in a 5-vector (its slot 0; the wrapped slot 2 stays 0)."""
    L5 = finite_difference_interaction(lambda T: feature_fn(T)[:5], sMo, step)
    L6 = finite_difference_interaction(lambda T: np.array([feature_fn(T)[5], 0.0, 0.0, 0.0, 0.0]), sMo, step)
    return np.vstack([L5, L6[:1]])


def row_errors(L, L_ref):
    """Relative error per row: ‖(L − L_ref)_row‖ / ‖(L_ref)_row‖ (the same whatever the row scaling)."""
    return np.linalg.norm(L - L_ref, axis=1) / np.linalg.norm(L_ref, axis=1)


# ----------------------------------------------------------------------------------------------------------
# The general-order boundary form


def test_boundary_moment_rows_equal_the_order2_form(organs):
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 3, 1):
            sec = section(mesh, sMo)
            ref = boundary_moment_interaction(sec.contour, sec.normals)
            L = boundary_moment_rows(sec.contour, sec.normals, MOMENT_INDICES)
            np.testing.assert_allclose(L, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
            # reversed winding: the normal of edge k → k+1 becomes that of edge k+1 → k
            L_rev = boundary_moment_rows(sec.contour[::-1], np.roll(sec.normals[::-1], -1, axis=0), MOMENT_INDICES)
            np.testing.assert_allclose(L_rev, ref, rtol=0, atol=1e-12 * np.abs(ref).max())


def test_boundary_moment_rows_of_order_3_are_exact_on_an_ellipsoid(rng):
    """ṁ_ij for i + j ≤ 3 against central differences of the exact ellipse's moments, per row to 1e-4."""
    axes = PAPER_AXES
    for _ in range(6):
        sMo = random_cut(rng, axes)
        P = ellipse_polygon(exact_section(axes, sMo), 3000)
        L = boundary_moment_rows(P, section_normals(axes, sMo, P), ORDER3)

        def moments(T):
            M = polygon_moments(ellipse_polygon(exact_section(axes, T), 3000), 3)
            return np.array([M[i, j] for i, j in ORDER3])

        h = 1e-6
        L_ref = np.stack([(moments(twist_exp(-h * e) @ sMo) - moments(twist_exp(h * e) @ sMo)) / (2 * h)
                          for e in np.eye(6)], axis=1)
        err = np.linalg.norm(L - L_ref, axis=1) / np.linalg.norm(L_ref, axis=1)
        assert np.all(err < 1e-4), err


def test_boundary_moment_rows_reject_bad_input():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    n = np.tile([1.0, 0.0, 0.0], (3, 1))
    with pytest.raises(ValueError, match="indices"):
        boundary_moment_rows(P, n, [])
    with pytest.raises(ValueError, match="normals"):
        boundary_moment_rows(P, n[:2], [(0, 0)])


# ----------------------------------------------------------------------------------------------------------
# The feature and ∂s/∂m


def test_first_five_features_and_rows_are_the_papers(organs):
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 3, 2):
            sec = section(mesh, sMo)
            M = polygon_moments(sec.contour, 3)
            np.testing.assert_array_equal(features6(M)[:5], features(M))
            L5 = boundary_interaction(sec.contour, sec.normals) / SCALE[:, None]
            L6 = boundary_interaction6(sec.contour, sec.normals)[:5] / SCALE[:, None]
            np.testing.assert_allclose(L6, L5, rtol=0, atol=1e-12 * np.abs(L5).max())


def test_chi_definition_in_the_principal_frame(organs):
    """χ = Im(c'21²)/(a·l1³)² with c'21 = c21·e^{−iα}, for both branches α and α + π."""
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 3, 3):
            M = polygon_moments(section(mesh, sMo).contour, 3)
            s = features6(M)
            _, c21 = complex_moments(M)
            for alpha in (s[2], s[2] + math.pi):
                b = c21 * complex(math.cos(alpha), -math.sin(alpha))
                assert (b * b).imag / (s[4] * s[3] ** 3) ** 2 == pytest.approx(s[5], rel=1e-9)


def test_feature6_jacobian_matches_finite_differences_in_moments(organs):
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 4, 4):
            M = polygon_moments(section(mesh, sMo).contour, 3)
            J = feature6_jacobian(M)
            a, length = M[0, 0], math.sqrt(M[0, 0])
            J_ref = np.empty_like(J)
            for k, (i, j) in enumerate(MOMENT6_INDICES):
                h = 1e-7 * a * length ** (i + j)  # a relative step for every moment
                Mp, Mm = M.copy(), M.copy()
                Mp[i, j] += h
                Mm[i, j] -= h
                J_ref[:, k] = SIX.error(features6(Mp), features6(Mm)) / (2 * h)
            # compare in dimensionless moments and scaled features
            scale = np.array([a * length ** (i + j) for i, j in MOMENT6_INDICES])
            D, R = (J - J_ref) * scale / SCALE6[:, None], J_ref * scale / SCALE6[:, None]
            assert np.all(np.linalg.norm(D, axis=1) < 1e-5 * np.linalg.norm(R, axis=1))


# ----------------------------------------------------------------------------------------------------------
# The interaction matrix against finite differences of the section


@pytest.mark.parametrize("organ", ["heart", "egg"])
def test_interaction6_matches_finite_differences_of_the_mesh_section(organs, organ):
    """The boundary form with the cut faces' normals is the exact derivative of the faceted section, so the
    central differences converge to it as the step shrinks: with a step of 1e-6 (m, rad) they agree per row
    to 0.1 % (measured: ≤ 8e-5 over 20 cuts of each organ). A larger step straddles mesh vertices, where the
    derivative of the faceted section jumps: at 1e-5 the χ row still agrees to 0.05 % in the median but to
    1.8 % at worst, at 1e-4 to 0.6–3 % in the median and not at all on some cuts (benchmarks/features6.py
    measures how much of the row is faceting)."""
    mesh = organs[organ]
    for sMo in mesh_cuts(mesh, 6, 5):
        sec = section(mesh, sMo)
        L = boundary_interaction6(sec.contour, sec.normals)
        L_ref = finite_difference_interaction6(mesh_features6(mesh), sMo, step=1e-6)
        assert np.all(row_errors(L, L_ref) < 1e-3), row_errors(L, L_ref)


def test_interaction6_on_an_exact_ellipsoid(rng):
    """On an exact ellipsoid rows 0–4 match the exact L to 1 %; every ellipse is centrally symmetric, so
    c21 = 0, χ ≡ 0 and its row vanishes (rank 5: no section shape tells the free direction there)."""
    axes = PAPER_AXES
    done = 0
    while done < 6:
        sMo = random_cut(rng, axes)
        ell = exact_section(axes, sMo)
        if (ell.semi_axes[0] - ell.semi_axes[1]) / ell.semi_axes[0] < 0.1:
            continue  # α well defined
        done += 1
        P = ellipse_polygon(ell, 3000)
        L = boundary_interaction6(P, section_normals(axes, sMo, P))
        L_ref = finite_difference_interaction(lambda T: exact_features(exact_section(axes, T)), sMo, step=1e-6)
        assert np.all(row_errors(L[:5], L_ref) < 0.01)
        assert abs(features6(polygon_moments(P, 3))[5]) < 1e-12
        # scaled χ row against the scaled l1 row: zero to rounding
        assert np.linalg.norm(L[5] / SCALE6[5]) < 1e-9 * np.linalg.norm(L[3] / SCALE6[3])


# ----------------------------------------------------------------------------------------------------------
# Invariances


def test_chi_is_invariant_to_inplane_motion(organs):
    """In-plane probe motion moves the section rigidly in the image: χ (like a, l1) does not change, and its
    row has zero in-plane columns (vx, vy, ωz): the in-plane block of eq 9 stays decoupled."""
    moves = [np.array([0.004, -0.003, 0.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.7]),
             np.array([-0.002, 0.005, 0.0, 0.0, 0.0, -2.0])]
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 3, 6):
            s = mesh_features6(mesh)(sMo)
            for v in moves:
                s_moved = mesh_features6(mesh)(twist_exp(-v) @ sMo)
                assert s_moved[[3, 4, 5]] == pytest.approx(s[[3, 4, 5]], rel=1e-9, abs=1e-12 * SCALE6[5])
            sec = section(mesh, sMo)
            row = boundary_interaction6(sec.contour, sec.normals)[5]
            assert np.all(np.abs(row[[0, 1, 5]]) < 1e-9 * np.linalg.norm(row))


def test_chi_ignores_the_alpha_branch(organs):
    """α is defined modulo π. A half turn of the section (ωz = π) maps it onto itself rotated: same α modulo
    π, same χ (a feature read in the principal frame with one branch of α would change sign). Across the
    wrap of α (major axis vertical) χ is continuous and the six-feature set's error wraps only α."""
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 3, 7):
            f = mesh_features6(mesh)
            s = f(sMo)
            s_half = f(twist_exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi])) @ sMo)
            assert SIX.error(s_half, s)[2] == pytest.approx(0.0, abs=1e-9)
            assert s_half[5] == pytest.approx(s[5], rel=1e-9)
            # turn the probe until the major axis is vertical (sMo ← exp(w)·sMo turns α by +wz), then
            # straddle the wrap
            to_wrap = twist_exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2 - s[2]])) @ sMo
            eps = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1e-4])
            past, before = f(twist_exp(eps) @ to_wrap), f(twist_exp(-eps) @ to_wrap)
            assert past[2] == pytest.approx(-math.pi / 2 + 1e-4, abs=1e-9)  # α wrapped to −π/2
            assert before[2] == pytest.approx(math.pi / 2 - 1e-4, abs=1e-9)
            e = SIX.error(past, before)
            assert e[2] == pytest.approx(2e-4, abs=1e-9)
            assert abs(e[5]) < 1e-6 * SCALE6[5]


def test_chi_is_chiral(organs):
    """A mirror image of the section (x → −x) has the same (a, l1) and the opposite χ: χ tells a section from
    its mirror image, which a, l1 and reflection-invariant moments (|c30|, Hu's) cannot."""
    for mesh in organs.values():
        for sMo in mesh_cuts(mesh, 3, 8):
            P = section(mesh, sMo).contour
            s = features6(polygon_moments(P, 3))
            s_mirror = features6(polygon_moments(P[::-1] * [-1.0, 1.0], 3))
            assert s_mirror[[3, 4]] == pytest.approx(s[[3, 4]], rel=1e-12)
            assert s_mirror[5] == pytest.approx(-s[5], rel=1e-9)


def test_feature6_error_and_norm():
    s = np.array([0.001, 0.02, math.pi / 2 - 0.01, 0.01, 2e-4, 3e-5])
    s_star = np.array([0.0, 0.02, -math.pi / 2 + 0.01, 0.01, 2e-4, 1e-5])
    e = SIX.error(s, s_star)
    np.testing.assert_allclose(e, [0.001, 0.0, -0.02, 0.0, 0.0, 2e-5], atol=1e-15)
    np.testing.assert_allclose(e[:5], feature_error(s[:5], s_star[:5]))
    assert SIX.error_norm(e) == pytest.approx(np.linalg.norm(e / SCALE6))


def test_features6_need_order_3():
    M = polygon_moments(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), 2)
    with pytest.raises(ValueError, match="order 3"):
        features6(M)
    with pytest.raises(ValueError, match="order 3"):
        feature6_jacobian(M)


# ----------------------------------------------------------------------------------------------------------
# Kinematic closed loop: the probe pose, not only the image

# The desired probe poses oMs of the shipped scenes (scenes/heart_bmode.yaml, scenes/egg_bmode.yaml).
SCENE_TARGETS = {
    "heart": (heart_mesh, pose_from_rotvec([-0.0025, -0.0043, 0.0252], np.radians([-68.3, 18.3, -26.1]))),
    "egg": (lambda: egg_mesh((0.006, 0.008, 0.016)),
            pose_from_rotvec([-0.002, -0.0034, 0.0196], np.radians([-68.3, 18.3, -26.1]))),
}
LAW = ServoLaw(gain=2.0, inverse="pinv")
DT = 0.04  # s, the 25 Hz image rate
STEPS = 250  # 10 s
OFFSET_M, OFFSET_RAD = 0.005, math.radians(10.0)


def servo(mesh, sMo, s_star, L_star, six):
    """sMo ← exp(−v·dt)·sMo with v = −λ·L̂⁺·(s − s*) (`control_twist`), L̂ the mean of the current and the
    desired exact L (true normals). Returns (final sMo, final scaled error norm)."""
    scale = SCALE6 if six else SCALE
    for _ in range(STEPS):
        sec = section(mesh, sMo)
        assert sec is not None and sec.n_loops == 1, "the section was lost"
        if six:
            e = SIX.error(features6(polygon_moments(sec.contour, 3)), s_star)
            L = boundary_interaction6(sec.contour, sec.normals)
        else:
            e = feature_error(features(polygon_moments(sec.contour, 2)), s_star)
            L = boundary_interaction(sec.contour, sec.normals)
        norm = float(np.linalg.norm(e / scale))
        if norm < 1e-6:
            break
        out = control_twist(combine_interaction(L, L_star, "mean"), e, LAW, scale=scale)
        sMo = twist_exp(-out.twist * DT) @ sMo
    return sMo, norm


def offsets(mesh, sMo_star):
    """Probe displacements (5 mm, 10°) in {s}: along the free direction of the five features (the null space
    of their L at the target, in mm and degrees), its opposite, and one fixed oblique one."""
    sec = section(mesh, sMo_star)
    unit = np.array([1e-3] * 3 + [math.radians(1.0)] * 3)
    null = np.linalg.svd(boundary_interaction(sec.contour, sec.normals) / SCALE[:, None] * unit)[2][-1] * unit
    fixed = np.array([0.6, -0.64, 0.48, -0.36, 0.8, 0.48])
    out = []
    for d in (null, -null, fixed):
        out.append(pose_from_rotvec(d[:3] / np.linalg.norm(d[:3]) * OFFSET_M,
                                    d[3:] / np.linalg.norm(d[3:]) * OFFSET_RAD))
    return out


@pytest.mark.parametrize("organ", ["heart", "egg"])
def test_six_features_reach_the_probe_pose(organ):
    """From (5 mm, 10°) offsets the 6-feature servo ends within 1 mm and 1° of the desired probe pose; the
    5-feature servo reaches the desired image (error norm < 1e-3) but, from the offsets along its free
    direction, not the pose."""
    make_mesh, oMs_star = SCENE_TARGETS[organ]
    mesh = make_mesh()
    sMo_star = inverse(oMs_star)
    sec = section(mesh, sMo_star)
    s6_star, L6_star = features6(polygon_moments(sec.contour, 3)), boundary_interaction6(sec.contour, sec.normals)
    L5_star = boundary_interaction(sec.contour, sec.normals)
    for k, offset in enumerate(offsets(mesh, sMo_star)):
        sMo0 = inverse(oMs_star @ offset)
        sMo6, norm6 = servo(mesh, sMo0, s6_star, L6_star, six=True)
        dist6, angle6 = pose_error(inverse(sMo6), oMs_star)
        assert norm6 < 1e-3 and dist6 < 1e-3 and angle6 < math.radians(1.0), (k, norm6, dist6, angle6)
        sMo5, norm5 = servo(mesh, sMo0, s6_star[:5], L5_star, six=False)
        dist5, angle5 = pose_error(inverse(sMo5), oMs_star)
        assert norm5 < 1e-3, (k, norm5)
        if k < 2:  # offsets along the free direction of the five features
            assert dist5 > 1e-3 or angle5 > math.radians(1.0), (k, dist5, angle5)


def test_chi_row_on_ct_like_organ_cuts_and_their_conditioning_table():
    """On cuts of the CT-like kidney (no mirror plane, staircase facets): the analytic χ row equals the central
    differences of the same quantity among the candidates (Im c'21² = χ), and the conditioning table of
    `usvs.analysis.organ_conditioning` has every candidate and the shipped χ, finite, best first."""
    from usvs.analysis.organ_conditioning import SHIPPED_CHI, organ_conditioning, organ_rows
    from usvs.analysis.sixth_feature import NAMES

    data = organ_rows("kidney_tiny", 6, np.random.default_rng(0))
    analytic, differences = data["L6"][:, 5], data["rows"][:, NAMES.index("Im c'21^2")]
    relative = np.linalg.norm(differences - analytic, axis=1) / np.linalg.norm(analytic, axis=1)
    assert relative.max() < 1e-4
    np.testing.assert_allclose(data["L6"][:, :5], data["L5"], rtol=1e-9, atol=1e-12 * np.abs(data["L5"]).max())
    table = organ_conditioning(("kidney_tiny",), n_cuts=6)
    assert set(table) == {SHIPPED_CHI, *NAMES}
    medians = [entry["kidney_tiny"]["median"] for entry in table.values()]
    assert np.all(np.isfinite(medians)) and medians == sorted(medians)
