"""Interaction matrices against ground truth: central finite differences of the exact ellipse section."""

import numpy as np
import pytest
from conftest import PAPER_AXES, random_cut

from usvs.analysis.accuracy import column_errors
from usvs.analysis.cuts import exact_L
from usvs.geometry import inverse, pose_from_rotvec
from usvs.imaging.ellipsoid import (
    ellipse_polygon,
    exact_section,
    section_normals,
)
from usvs.vision.features import feature_jacobian
from usvs.vision.interaction import (
    MIN_INPLANE_NORMAL,
    boundary_interaction,
    paper_coefficients,
    paper_interaction,
)
from usvs.vision.moments import polygon_moments

AXES_SETS = [PAPER_AXES, np.array([0.02, 0.015, 0.03]), np.array([0.006, 0.008, 0.0165])]


def generic_cuts(rng, axes, n):
    """Random cuts whose sections are clearly elliptic (α well defined) and not near-tangent."""
    out = []
    while len(out) < n:
        sMo = random_cut(rng, axes)
        A, B = exact_section(axes, sMo).semi_axes
        if (A - B) / A > 0.1:
            out.append(sMo)
    return out


@pytest.mark.parametrize("axes", AXES_SETS)
def test_boundary_form_matches_finite_differences(axes, rng):
    for sMo in generic_cuts(rng, axes, 12):
        P = ellipse_polygon(exact_section(axes, sMo), 3000)
        L = boundary_interaction(P, section_normals(axes, sMo, P))
        assert np.all(column_errors(L, exact_L(axes, sMo)) < 0.01)
        assert np.allclose(L, boundary_interaction(P[::-1], section_normals(axes, sMo, P[::-1])), atol=1e-9)


@pytest.mark.parametrize("axes", AXES_SETS)
def test_paper_inplane_columns_are_exact(axes, rng):
    for sMo in generic_cuts(rng, axes, 12):
        P = ellipse_polygon(exact_section(axes, sMo), 4000)
        L = paper_interaction(polygon_moments(P), sMo, axes)
        err = column_errors(L, exact_L(axes, sMo))
        assert np.all(err[[0, 1, 5]] < 1e-5)


def paper_velocity_field_interaction(axes, sMo, P):
    """Independent evaluation of the paper's out-of-plane model: eq 13 with ñ of eq 20 integrated along
    the contour with the midpoint rule, ṁ_ij = ∮ x^i y^j (ẋ, ẏ)·ν ds, then the chain rule."""
    axes = np.asarray(axes)
    C = np.diag(axes.mean() / axes**2)
    R, t = sMo[:3, :3], sMo[:3, 3]
    mid = 0.5 * (P + np.roll(P, -1, axis=0))
    edge = np.roll(P, -1, axis=0) - P
    nu_ds = np.c_[edge[:, 1], -edge[:, 0]]  # the polygon is counter-clockwise
    sP = np.c_[mid, np.zeros(len(mid))]
    n = (sP - t) @ (R @ C @ R.T).T  # eq 20, one row per point
    x, y = mid[:, 0], mid[:, 1]
    Lm = np.zeros((6, 6))
    for row, (i, j) in enumerate(((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))):
        w = x**i * y**j
        for col, factor in ((2, np.ones_like(x)), (3, y), (4, -x)):  # vpz = vz + y ωx − x ωy (eq 10)
            xdot = -n[:, 0] * n[:, 2] * factor  # eq 13
            ydot = -n[:, 1] * n[:, 2] * factor
            Lm[row, col] = np.sum(w * (xdot * nu_ds[:, 0] + ydot * nu_ds[:, 1]))
    return feature_jacobian(polygon_moments(P)) @ Lm


@pytest.mark.parametrize("axes", AXES_SETS)
def test_paper_outofplane_columns_match_its_own_velocity_field(axes, rng):
    for sMo in generic_cuts(rng, axes, 8):
        P = ellipse_polygon(exact_section(axes, sMo), 4000)
        L = paper_interaction(polygon_moments(P), sMo, axes)
        L_field = paper_velocity_field_interaction(axes, sMo, P)
        err = column_errors(L[:, 2:5], L_field[:, 2:5])
        assert np.all(err < 1e-4), err


def test_paper_model_is_exact_for_a_sphere_through_its_centre_plane():
    """For a sphere cut through its centre, ñ = n, nz = 0: the out-of-plane rows vanish in both models."""
    axes = np.array([0.02, 0.02, 0.02])
    sMo = np.eye(4)
    sMo[:3, 3] = [0.0, 0.03, 0.0]
    P = ellipse_polygon(exact_section(axes, sMo), 2000)
    Lp = paper_interaction(polygon_moments(P), sMo, axes)
    np.testing.assert_allclose(Lp[:, 2:5], 0.0, atol=1e-9)


def test_paper_coefficients_reproduce_the_normal_products(rng):
    sMo = random_cut(rng, PAPER_AXES)
    A, B = paper_coefficients(sMo, PAPER_AXES)
    x, y = rng.normal(size=2) * 0.01
    C = np.diag(PAPER_AXES.mean() / PAPER_AXES**2)
    n = sMo[:3, :3] @ C @ sMo[:3, :3].T @ (np.array([x, y, 0]) - sMo[:3, 3])
    mono = np.array([x * x, x * y, y * y, x, y, 1.0])
    assert n[0] * n[2] == pytest.approx(-A @ mono)
    assert n[1] * n[2] == pytest.approx(-B @ mono)


def test_paper_model_gap_is_real(rng):
    """DESIGN.md: the paper's out-of-plane columns differ from the true ones even with an exact model."""
    sMo = generic_cuts(rng, PAPER_AXES, 1)[0]
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), 3000)
    err = column_errors(paper_interaction(polygon_moments(P), sMo, PAPER_AXES), exact_L(PAPER_AXES, sMo))
    assert np.max(err[2:5]) > 0.05


def test_tangency_clamp_bounds_the_matrix():
    """A contour whose normals are almost along z gives finite entries bounded by the clamp."""
    t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    P = np.c_[0.01 * np.cos(t), 0.01 * np.sin(t) + 0.03]
    n = np.c_[1e-9 * np.cos(t), 1e-9 * np.sin(t), -np.ones_like(t)]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    L = boundary_interaction(P, n)
    assert np.all(np.isfinite(L))
    # ȧ for vz is the perimeter times the clamped speed factor.
    assert abs(L[4, 2]) == pytest.approx(2 * np.pi * 0.01 / MIN_INPLANE_NORMAL, rel=1e-3)


def test_inverse_pose_convention(rng):
    """Sanity: the finite-difference convention moves the object by −v (DESIGN.md)."""
    sMo = random_cut(rng, PAPER_AXES)
    L = exact_L(PAPER_AXES, sMo)
    np.testing.assert_allclose(L[0, :2], [-1, 0], atol=1e-6)
    np.testing.assert_allclose(L[1, :2], [0, -1], atol=1e-6)
    assert inverse(sMo).shape == (4, 4)


def test_paper_rows_equal_the_term_by_term_equations(rng):
    """`paper_moment_interaction` evaluates eqs 7, 22, 23 as one product; compare with `inplane_columns` and
    `paper_f` called per column (moments of orders above 4 must not enter)."""
    from usvs.vision.interaction import _I, _J, inplane_columns, paper_f, paper_moment_interaction

    for _ in range(10):
        sMo = random_cut(rng, PAPER_AXES)
        axes = PAPER_AXES * rng.uniform(0.5, 1.5, 3)
        M = polygon_moments(ellipse_polygon(exact_section(PAPER_AXES, sMo), 300), order=6)
        A, B = paper_coefficients(sMo, axes)
        L = paper_moment_interaction(M, sMo, axes)
        np.testing.assert_allclose(L[:, [0, 1, 5]], inplane_columns(M, _I, _J), rtol=1e-11, atol=1e-25)
        scale = np.abs(L[:, 2:5]).max()
        np.testing.assert_allclose(L[:, 2], paper_f(M, A, B, _I, _J), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(L[:, 3], paper_f(M, A, B, _I, _J + 1), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(L[:, 4], -paper_f(M, A, B, _I + 1, _J), rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(paper_interaction(M, sMo, axes), paper_interaction(M[:5, :5], sMo, axes))
    with pytest.raises(ValueError, match="order 4"):
        paper_moment_interaction(np.ones((4, 4)), np.eye(4), PAPER_AXES)


def test_boundary_inplane_columns_are_eq_7_for_either_winding(rng):
    """In-plane columns of the boundary form equal eq 7 (exact for a polygon: moments of order ≤ 3), for
    either winding; the k columns do not depend on the winding."""
    from usvs.vision.interaction import _I, _J, boundary_moment_interaction, inplane_columns

    sMo = generic_cuts(rng, PAPER_AXES, 1)[0]
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), 200)
    n = section_normals(PAPER_AXES, sMo, P)
    L = boundary_moment_interaction(P, n)
    tol = 1e-12 * np.abs(L).max(axis=0)  # per column (units differ)
    np.testing.assert_allclose(L[:, [0, 1, 5]], inplane_columns(polygon_moments(P, order=3), _I, _J),
                               rtol=1e-10, atol=tol[[0, 1, 5]].max())
    Q, nQ = P[::-1], np.roll(n[::-1], -1, axis=0)  # reversed edges keep their normals
    np.testing.assert_allclose(boundary_moment_interaction(Q, nQ), L, rtol=1e-10, atol=tol.max())


def test_boundary_rows_do_not_depend_on_the_quadrature_order(rng):
    """The low-order rows are the same whether the edge integral takes 2 nodes (order ≤ 2) or more (asked
    together with moments of order 4 and 6): every rule with enough nodes is exact, so they agree to rounding."""
    from usvs.vision.features import MOMENT_INDICES
    from usvs.vision.interaction import boundary_moment_interaction, boundary_moment_rows

    sMo = generic_cuts(rng, PAPER_AXES, 1)[0]
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), 150)
    n = section_normals(PAPER_AXES, sMo, P)
    L2 = boundary_moment_interaction(P, n)
    for extra in ((2, 2), (3, 3)):  # 3 and 4 nodes per edge
        L = boundary_moment_rows(P, n, [*MOMENT_INDICES, extra])
        np.testing.assert_allclose(L[:-1], L2, rtol=0, atol=1e-13 * np.abs(L2).max())
        assert np.abs(L[-1]).max() > 0.0


def test_paper_model_is_the_boundary_form_with_its_two_approximations(rng):
    """Eqs 10–23 equal the exact boundary form with the contour's normal speed multiplied by |ñ|²·(nx² + ny²):
    the factor nx² + ny² of the tangent-plane projection (eq 11) and |ñ|² of the scaled normal (eq 17). With
    the true normal speed (factor 1) they differ by tens of per cent on an exactly known ellipsoid."""
    from usvs.vision.interaction import boundary_moment_interaction, paper_moment_interaction

    axes = np.asarray(PAPER_AXES)
    for sMo in generic_cuts(rng, axes, 3):
        P = ellipse_polygon(exact_section(axes, sMo), 4000)
        n = section_normals(axes, sMo, P)
        mid = np.c_[0.5 * (P + np.roll(P, -1, axis=0)), np.zeros(len(P))]
        R, t = sMo[:3, :3], sMo[:3, 3]
        n_tilde = (mid - t) @ (R @ np.diag(axes.mean() / axes**2) @ R.T).T  # eq 20 (Q symmetric)
        inplane = np.hypot(n[:, 0], n[:, 1])
        k = n[:, 2] / inplane * (n_tilde**2).sum(axis=1) * inplane**2  # the paper's slope factor
        rho = 1.0 / np.sqrt(1.0 + k * k)
        n_paper = np.c_[n[:, :2] / inplane[:, None] * rho[:, None], k * rho]
        L_paper = paper_moment_interaction(polygon_moments(P, order=4), sMo, axes)[:, 2:5]
        scale = np.abs(L_paper).max()
        np.testing.assert_allclose(boundary_moment_interaction(P, n_paper)[:, 2:5], L_paper, rtol=0, atol=1e-6 * scale)
        assert np.abs(boundary_moment_interaction(P, n)[:, 2:5] - L_paper).max() > 0.05 * scale


def reference_coefficients(sMo, axes):
    """`paper_coefficients` before its kernel (commit 818461d, verbatim): two lists of 6 Python floats."""
    a1, a2, a3 = np.asarray(axes, dtype=float).tolist()
    r = (a1 + a2 + a3) / 3.0
    c1, c2, c3 = r / (a1 * a1), r / (a2 * a2), r / (a3 * a3)
    (r00, r01, r02, t0), (r10, r11, r12, t1), (r20, r21, r22, t2), _ = np.asarray(sMo, dtype=float).tolist()
    # Q = R·C·Rᵀ (symmetric): Q_kl = Σ_m c_m·R_km·R_lm; only rows 0, 1, 2 against columns 0, 1, 2 are needed.
    q00 = c1 * r00 * r00 + c2 * r01 * r01 + c3 * r02 * r02
    q01 = c1 * r00 * r10 + c2 * r01 * r11 + c3 * r02 * r12
    q02 = c1 * r00 * r20 + c2 * r01 * r21 + c3 * r02 * r22
    q11 = c1 * r10 * r10 + c2 * r11 * r11 + c3 * r12 * r12
    q12 = c1 * r10 * r20 + c2 * r11 * r21 + c3 * r12 * r22
    q22 = c1 * r20 * r20 + c2 * r21 * r21 + c3 * r22 * r22
    # ñ = Q[:, 0]·x + Q[:, 1]·y + c with c = −Q·t
    e0 = -(q00 * t0 + q01 * t1 + q02 * t2)
    e1 = -(q01 * t0 + q11 * t1 + q12 * t2)
    e2 = -(q02 * t0 + q12 * t1 + q22 * t2)

    def product(p0: float, p1: float, ck: float) -> list[float]:
        """Coefficients of −ñ_k·ñz in the monomials (x², xy, y², x, y, 1); ñ_k = p0·x + p1·y + ck."""
        return [
            -(p0 * q02),
            -(p0 * q12 + p1 * q02),
            -(p1 * q12),
            -(p0 * e2 + ck * q02),
            -(p1 * e2 + ck * q12),
            -(ck * e2),
        ]

    return product(q00, q01, e0), product(q01, q11, e1)


def test_coefficient_kernel_is_the_python_reference(rng):
    """Eq 21's coefficients from the kernel, compiled and interpreted, are the Python-float reference's bit for
    bit, at random poses and semi-axes."""
    from usvs.sim import compiled
    from usvs.vision.compiled_interaction import paper_coefficient_vector

    for _ in range(50):
        sMo = pose_from_rotvec(rng.normal(0.0, 0.05, 3), rng.normal(0.0, 1.5, 3))
        axes = rng.uniform(0.005, 0.05, 3)
        A, B = reference_coefficients(sMo, axes)
        for kernel in (paper_coefficient_vector, compiled.jitted(paper_coefficient_vector)):
            c = np.full(13, np.nan)
            kernel(sMo, axes, c)
            assert c.tolist() == [1.0, *A, *B]
        np.testing.assert_array_equal(np.concatenate(paper_coefficients(sMo, axes)), A + B)


def test_paper_rows_are_the_numpy_product_of_the_moments_and_coefficients(rng):
    """`paper_moment_interaction` (m ⊗ c written by `paper_moment_coefficients`, interpreted for a process's first
    calls, compiled after) is the numpy expression it replaced, W·(m ⊗ c) with numpy's outer product, bit for bit,
    for moments of order 4 and 6; the kernel's m ⊗ c is numpy's compiled and interpreted."""
    from usvs.sim import compiled
    from usvs.vision.compiled_interaction import paper_moment_coefficients
    from usvs.vision.interaction import _coefficient_vector, _paper_operator, paper_moment_interaction

    for trial in range(4 * compiled.PLAIN_CALLS):
        sMo = pose_from_rotvec(rng.normal(0.0, 0.05, 3), rng.normal(0.0, 1.5, 3))
        axes = rng.uniform(0.005, 0.05, 3)
        angle = np.sort(rng.uniform(0.0, 2.0 * np.pi, 200))
        radius = rng.uniform(0.01, 0.02, 200)
        P = rng.normal(0.0, 0.02, 2) + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
        M = polygon_moments(P, order=4 + 2 * (trial % 2))
        c = _coefficient_vector(sMo, axes)
        expected = (M[:5, :5].reshape(25, 1) * c).reshape(325)
        np.testing.assert_array_equal(paper_moment_interaction(M, sMo, axes),
                                      (_paper_operator() @ expected).reshape(6, 6))
        for kernel in (paper_moment_coefficients, compiled.jitted(paper_moment_coefficients)):
            got = np.empty(325)
            kernel(M, sMo, axes, np.empty(13), got)
            np.testing.assert_array_equal(got, expected)


def numpy_boundary_rows(P, n, i, j):
    """The boundary form's rows (K, 6) as vectorised numpy (the implementation before `boundary_node_rows`): the
    reference the kernel must reproduce bit for bit."""
    from usvs.vision.moments import gauss_legendre_unit

    order = int((i + j).max())
    q = (order + 3) // 2
    t, w = gauss_legendre_unit(q)
    Q = np.concatenate((P, P[:1]))
    x, y = (1.0 - t)[:, None] * Q[None, :-1, 0] + t[:, None] * Q[None, 1:, 0], \
        (1.0 - t)[:, None] * Q[None, :-1, 1] + t[:, None] * Q[None, 1:, 1]
    dx, dy = -Q[:-1, 0] + Q[1:, 0], -Q[:-1, 1] + Q[1:, 1]
    wdx, wdy = w[:, None] * dx, w[:, None] * dy
    inplane = np.sqrt(n[:, 0] * n[:, 0] + n[:, 1] * n[:, 1])
    kds = w[:, None] * (n[:, 2] / np.maximum(inplane, MIN_INPLANE_NORMAL) * np.sqrt(dx * dx + dy * dy))
    speed = np.stack([-wdy, wdx, -kds, y * -kds, x * kds, y * wdy + x * wdx])
    powers = np.ones((2, order + 1, x.size))
    for p in range(1, order + 1):
        powers[0, p], powers[1, p] = powers[0, p - 1] * x.ravel(), powers[1, p - 1] * y.ravel()
    L = (powers[0, i] * powers[1, j]) @ speed.reshape(6, -1).T
    signed_area = float(x.ravel() @ wdy.ravel())
    if not signed_area > 0.0:
        L[:, [0, 1, 5]] *= -1.0 if signed_area < 0.0 else 0.0
    return L


def test_boundary_rows_kernel_is_the_numpy_reference(rng):
    """`boundary_moment_rows` (its element-wise rows in `usvs.vision.compiled_interaction.boundary_node_rows`,
    interpreted for a process's first calls, compiled after) equals the vectorised numpy form bit for bit, for
    either winding, orders 2 and 4, normals at and beyond the tangency clamp."""
    from usvs.sim import compiled
    from usvs.vision.interaction import boundary_moment_rows

    indices = np.array([(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2), (3, 1), (2, 2)])
    for trial in range(2 * compiled.PLAIN_CALLS + 2):
        N = int(rng.integers(3, 300))
        angles = np.sort(rng.uniform(0.0, 2.0 * np.pi, N))
        P = 0.02 * rng.uniform(0.5, 1.0, N)[:, None] * np.c_[np.cos(angles), np.sin(angles)]
        P = P[::-1].copy() if trial % 2 else P
        n = rng.normal(size=(N, 3))
        n /= np.linalg.norm(n, axis=1)[:, None]
        n[0] = (0.0, 0.0, 1.0)  # tangent: clamped
        n[1] = (0.01, 0.0, np.sqrt(1.0 - 1e-4))  # below the clamp
        for rows in (indices[:6], indices):
            reference = numpy_boundary_rows(P, n, rows[:, 0], rows[:, 1])
            np.testing.assert_array_equal(boundary_moment_rows(P, n, rows), reference)


def test_relative_interaction_error_is_numpys_bit_for_bit(rng):
    """The recorded L̂ error (`usvs.sim.step.relative_interaction_error`, one kernel, interpreted for a process's
    first calls, compiled after) equals numpy's sqrt(ΣD²/ΣR²) of the scaled rows bit for bit, for k = 5 and 6 rows
    over magnitudes from 1e-6 to 1e2; L = 0 gives numpy's NaN."""
    from usvs.sim import compiled
    from usvs.sim.step import relative_interaction_error
    from usvs.vision.compiled_interaction import relative_matrix_error

    for trial in range(40 * compiled.PLAIN_CALLS):
        k = 5 + trial % 2
        L = rng.normal(size=(k, 6)) * 10.0 ** rng.uniform(-6.0, 2.0, (k, 6))
        L_hat = L + rng.normal(size=(k, 6)) * 10.0 ** rng.uniform(-8.0, 0.0)
        scale = 10.0 ** rng.uniform(-4.0, 0.0, k)
        D, R = (L_hat - L) / scale[:, None], L / scale[:, None]
        expected = float(np.sqrt((D * D).sum() / (R * R).sum()))
        assert relative_interaction_error(L_hat, L, scale) == expected
        if trial < 20:
            for kernel in (relative_matrix_error, compiled.jitted(relative_matrix_error)):
                assert kernel(L_hat, L, scale, np.empty((2, 6 * k))) == expected
    with np.errstate(invalid="ignore"):
        assert np.isnan(relative_interaction_error(np.zeros((5, 6)), np.zeros((5, 6)), np.ones(5)))
