import math

import numpy as np
import pytest
from conftest import PAPER_AXES, random_cut

from usvs.imaging.ellipsoid import ellipse_polygon, exact_features, exact_section
from usvs.sim import compiled
from usvs.vision.compiled_features import jacobian_rows
from usvs.vision.features import (
    MOMENT_INDICES,
    SCALE,
    central_moments,
    error_norm,
    feature_error,
    feature_jacobian,
    features,
    wrap_half_pi,
)
from usvs.vision.moments import polygon_moments

AXES_SETS = [PAPER_AXES, np.array([0.02, 0.02, 0.03]), np.array([0.005, 0.012, 0.009])]


@pytest.mark.parametrize("axes", AXES_SETS)
def test_polygon_features_match_exact_ellipse(axes, rng):
    for _ in range(40):
        sMo = random_cut(rng, axes)
        ell = exact_section(axes, sMo)
        s = features(polygon_moments(ellipse_polygon(ell, 4000)))
        s_exact = exact_features(ell)
        A, B = ell.semi_axes
        assert abs(s[0] - s_exact[0]) <= 1e-5 * A
        assert abs(s[1] - s_exact[1]) <= 1e-5 * A
        assert abs(s[3] - s_exact[3]) <= 1e-5 * A
        assert abs(s[4] - s_exact[4]) <= 1e-5 * s_exact[4]
        if (A - B) / A > 0.05:  # α is ill-defined for near-circular sections
            assert abs(feature_error(s, s_exact)[2]) <= 1e-5


def test_l1_is_semi_major_axis_and_alpha_follows_rotation():
    t = np.linspace(0, 2 * np.pi, 3000, endpoint=False)
    for angle in np.linspace(-1.5, 1.5, 7):
        c, s = np.cos(angle), np.sin(angle)
        P = np.c_[0.03 * np.cos(t), 0.01 * np.sin(t)] @ np.array([[c, s], [-s, c]]) + [0.01, 0.04]
        f = features(polygon_moments(P))
        assert f[3] == pytest.approx(0.03, rel=1e-5)
        assert f[2] == pytest.approx(angle, abs=1e-6)


def test_alpha_wraps_around_half_pi():
    s = np.array([0, 0, np.pi / 2 - 0.01, 0, 0])
    s_star = np.array([0, 0, -np.pi / 2 + 0.01, 0, 0])
    assert feature_error(s, s_star)[2] == pytest.approx(-0.02)
    assert feature_error(s_star, s)[2] == pytest.approx(0.02)
    assert feature_error(np.array([0, 0, 0.1, 0, 0]), np.zeros(5))[2] == pytest.approx(0.1)
    e = feature_error(np.array([0, 0, np.pi / 2, 0, 0]), np.zeros(5))[2]
    assert -np.pi / 2 < e <= np.pi / 2


def test_wrap_half_pi_floats_and_arrays_agree():
    """The float fast path and the array path give the same bits, into (−π/2, π/2], with π/2 kept."""
    a = np.concatenate([np.random.default_rng(0).uniform(-20.0, 20.0, 2000), [np.pi / 2, -np.pi / 2, 0.0, np.pi]])
    w = wrap_half_pi(a)
    assert isinstance(w, np.ndarray) and w.shape == a.shape
    assert np.all((w > -np.pi / 2) & (w <= np.pi / 2))
    np.testing.assert_allclose(np.mod(w - a + np.pi / 2, np.pi), np.pi / 2, atol=1e-12)  # w ≡ a mod π
    scalars = [wrap_half_pi(float(x)) for x in a]
    assert all(type(x) is float for x in scalars)
    assert np.array_equal(scalars, w)
    assert wrap_half_pi(np.pi / 2) == np.pi / 2 and wrap_half_pi(-np.pi / 2) == np.pi / 2


def test_error_norm_uses_scale():
    assert error_norm(SCALE) == pytest.approx(np.sqrt(5))
    assert error_norm(np.array([1e-3, 0, 0, 0, 0])) == pytest.approx(1.0)


def test_jacobian_matches_finite_differences(rng):
    P = rng.normal(size=(9, 2)) * [0.02, 0.01] + [0.005, 0.03]
    P = P[np.argsort(np.arctan2(*(P - P.mean(0)).T[::-1]))]
    M = polygon_moments(P)
    J = feature_jacobian(M)
    for col, (i, j) in enumerate(MOMENT_INDICES):
        h = 1e-6 * abs(M[i, j]) + 1e-18
        Mp, Mm = M.copy(), M.copy()
        Mp[i, j] += h
        Mm[i, j] -= h
        fd = feature_error(features(Mp), features(Mm)) / (2 * h)
        np.testing.assert_allclose(J[:, col], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())


def test_features_refuse_empty_section():
    with pytest.raises(ValueError, match="positive area"):
        features(np.zeros((5, 5)))


def test_order_two_moments_suffice_and_error_norm_is_the_scaled_norm(rng):
    P = rng.normal(size=(9, 2)) * [0.02, 0.01] + [0.005, 0.03]
    P = P[np.argsort(np.arctan2(*(P - P.mean(0)).T[::-1]))]
    M4, M2 = polygon_moments(P, order=4), polygon_moments(P, order=2)
    np.testing.assert_allclose(features(M2), features(M4), rtol=1e-12)
    np.testing.assert_allclose(feature_jacobian(M2), feature_jacobian(M4), rtol=1e-12)
    e = rng.normal(size=5) * SCALE
    assert error_norm(e) == pytest.approx(np.linalg.norm(e / SCALE), rel=1e-15)
    assert np.isnan(error_norm(np.full(5, np.nan)))


def reference_jacobian(M):
    """`feature_jacobian` before its kernel (commit 818461d, `_sqrt` inlined): Python floats, numpy's for a zero
    area."""
    a, xg, yg, mu20, mu02, mu11 = central_moments(M)
    xx, yy, xy = xg * xg, yg * yg, xg * yg
    d_d = (xx - yy, -2.0 * xg, 2.0 * yg, 1.0, 0.0, -1.0)
    d_S = (xx + yy, -2.0 * xg, -2.0 * yg, 1.0, 0.0, 1.0)
    d_mu11 = (xy, -yg, -xg, 0.0, 1.0, 0.0)
    d = mu20 - mu02
    delta2 = d * d + 4.0 * mu11 * mu11
    delta = math.sqrt(delta2) if delta2 >= 0.0 else math.nan
    S = mu20 + mu02
    tiny = 1e-12 * S * S
    if delta2 > tiny:
        d_alpha = [(d * p - mu11 * q) / delta2 for p, q in zip(d_mu11, d_d, strict=True)]
        d_delta = [(d * q + 4.0 * mu11 * p) / delta for p, q in zip(d_mu11, d_d, strict=True)]
    else:
        d_alpha = d_delta = [0.0] * 6
    l1_squared = 2.0 / a * (S + delta)
    two_l1 = 2.0 * (math.sqrt(l1_squared) if l1_squared >= 0.0 else math.nan)
    if two_l1 == 0.0:
        two_l1 = np.float64(two_l1)
    c = 2.0 / a
    d_l1 = [c * (q + r) / two_l1 for q, r in zip(d_S, d_delta, strict=True)]
    d_l1[0] = (-2.0 / (a * a) * (S + delta) + c * (d_S[0] + d_delta[0])) / two_l1
    J = [-xg / a, 1.0 / a, 0.0, 0.0, 0.0, 0.0, -yg / a, 0.0, 1.0 / a, 0.0, 0.0, 0.0]
    return np.array(J + d_alpha + d_l1 + [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]).reshape(5, 6)


def test_jacobian_kernel_is_the_python_reference(rng):
    """The kernel's ∂s/∂m is the Python-float reference's bit for bit, compiled and interpreted, on random
    polygons (order 2 and 4), a circle-like section (α's row zero) and a degenerate one (inf/NaN, no exception)."""
    kernels = (jacobian_rows, compiled.jitted(jacobian_rows))
    cases = []
    for n in (3, 9, 120):
        P = rng.normal(size=(n, 2)) * [0.02, 0.01] + [0.005, 0.03]
        P = P[np.argsort(np.arctan2(*(P - P.mean(0)).T[::-1]))]
        cases += [polygon_moments(P, order=2), polygon_moments(P, order=4)]
    angles = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    cases.append(polygon_moments(0.01 * np.c_[np.cos(angles), np.sin(angles)] + [0.0, 0.03]))
    for M in cases:
        for kernel in kernels:
            J = np.full((5, 6), np.nan)
            kernel(M, J)
            np.testing.assert_array_equal(J, reference_jacobian(M))
        np.testing.assert_array_equal(feature_jacobian(M), reference_jacobian(M))
    assert np.all(feature_jacobian(cases[-1])[2] == 0.0)
    with np.errstate(all="ignore"):
        degenerate = feature_jacobian(np.zeros((3, 3)))
    assert degenerate.shape == (5, 6) and not np.all(np.isfinite(degenerate))
