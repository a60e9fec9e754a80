import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usvs.sim import compiled
from usvs.vision.compiled_moments import quadrature_rows
from usvs.vision.moments import gauss_legendre_unit, polygon_moments


def star_polygon(rng, n, center=(0.0, 0.0), radius=1.0):
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = radius * rng.uniform(0.3, 1.0, n)
    return np.c_[center[0] + r * np.cos(angles), center[1] + r * np.sin(angles)]


def test_rectangle_exact():
    x0, x1, y0, y1 = 1.0, 3.0, -2.0, 0.5
    P = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    M = polygon_moments(P, order=6)
    for i in range(7):
        for j in range(7 - i):
            exact = (x1 ** (i + 1) - x0 ** (i + 1)) / (i + 1) * (y1 ** (j + 1) - y0 ** (j + 1)) / (j + 1)
            assert M[i, j] == pytest.approx(exact, rel=1e-12, abs=1e-12)
    assert np.all(M[np.add.outer(np.arange(7), np.arange(7)) > 6] == 0)


def test_triangle_exact_high_order():
    """∬ over the unit right triangle of x^i y^j = i! j! / (i + j + 2)!."""
    from math import factorial

    M = polygon_moments(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]), order=8)
    for i in range(9):
        for j in range(9 - i):
            assert M[i, j] == pytest.approx(factorial(i) * factorial(j) / factorial(i + j + 2), rel=1e-11)


def test_either_winding(rng):
    P = star_polygon(rng, 40, (0.3, -0.2))
    np.testing.assert_allclose(polygon_moments(P), polygon_moments(P[::-1]), rtol=1e-12, atol=1e-15)
    assert polygon_moments(P[::-1])[0, 0] > 0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 200))
def test_matches_opencv(seed, n):
    rng = np.random.default_rng(seed)
    P = star_polygon(rng, n, center=rng.uniform(-50, 50, 2), radius=rng.uniform(5, 40)).astype(np.float32)
    M = polygon_moments(P.astype(float), order=3)
    m = cv2.moments(P)
    scale = max(abs(P).max(), 1.0)
    for key, value in m.items():
        if key[0] == "m" and key[1:].isdigit():
            i, j = int(key[1]), int(key[2])
            tol = 1e-6 * M[0, 0] * scale ** (i + j)
            assert abs(M[i, j] - value) <= tol, (key, M[i, j], value)


@pytest.mark.parametrize(
    "contour, message",
    [
        (np.zeros((2, 2)), "at least 3"),
        (np.array([[0, 0], [1, 1], [2, 2.0]]), "zero enclosed area"),
        (np.array([[0, 0], [1, 0], [np.nan, 1.0]]), "NaN"),
        (np.array([[0, 0], [1, 0], [np.inf, 1.0]]), "infinite"),
        (np.zeros((4, 3)), "shape"),
    ],
)
def test_degenerate_input(contour, message):
    with pytest.raises(ValueError, match=message):
        polygon_moments(contour)


@pytest.mark.parametrize("order", range(8))
def test_every_order_is_exact_and_zero_above_it(order):
    """The quadrature has ceil((order + 2) / 2) nodes per edge: check each order on a rectangle, and that the
    entries with i + j > order are zero."""
    x0, x1, y0, y1 = -0.5, 1.5, 0.25, 2.0
    M = polygon_moments(np.array([[x0, y0], [x0, y1], [x1, y1], [x1, y0]]), order=order)  # clockwise
    assert M.shape == (order + 1, order + 1)
    for i in range(order + 1):
        for j in range(order + 1):
            exact = (x1 ** (i + 1) - x0 ** (i + 1)) / (i + 1) * (y1 ** (j + 1) - y0 ** (j + 1)) / (j + 1)
            assert M[i, j] == (pytest.approx(exact, rel=1e-12, abs=1e-14) if i + j <= order else 0.0)


def test_cyclic_shift_and_translation(rng):
    """Moments do not depend on the first vertex, and follow the binomial rule under a translation."""
    P = star_polygon(rng, 57, (0.01, 0.03), 0.02)
    M = polygon_moments(P)
    np.testing.assert_allclose(polygon_moments(np.roll(P, 17, axis=0)), M, rtol=1e-12, atol=1e-20)
    dx, dy = 0.004, -0.007
    Mt = polygon_moments(P + [dx, dy])
    from math import comb

    for i in range(5):
        for j in range(5 - i):
            expected = sum(comb(i, p) * comb(j, q) * dx ** (i - p) * dy ** (j - q) * M[p, q]
                           for p in range(i + 1) for q in range(j + 1))
            assert Mt[i, j] == pytest.approx(expected, rel=1e-9, abs=1e-22)


def test_signed_area_and_centroid(rng):
    from usvs.vision.moments import centroid, signed_area

    P = star_polygon(rng, 30, (0.4, -0.3))
    M = polygon_moments(P, order=1)
    assert signed_area(P) == pytest.approx(M[0, 0]) and signed_area(P[::-1]) == pytest.approx(-M[0, 0])
    np.testing.assert_allclose(centroid(P[::-1]), [M[1, 0] / M[0, 0], M[0, 1] / M[0, 0]])


def numpy_moments(contour, order, rows=None):
    """The vectorised numpy moments before the compiled kernel (commit 818461d, verbatim but for the checks), the
    reference: the vertex operator product, the powers at the quadrature points and one matrix product, then the
    finishing factors; rows: (X, Yw) of a kernel, checked equal to its own."""
    P = np.asarray(contour, dtype=float)
    t, w = gauss_legendre_unit((order + 3) // 2)
    n, N = len(t), len(P)
    K = np.zeros((2 + 6 * n, 2))
    K[0, 0] = K[1, 1] = 1.0
    start, end = K[2 : 2 + 3 * n], K[2 + 3 * n :]
    start[:n, 0], end[:n, 0] = 1.0 - t, t  # x(t)
    start[n : 2 * n, 1], end[n : 2 * n, 1] = 1.0 - t, t  # y(t)
    start[2 * n :, 1], end[2 * n :, 1] = -w, w  # w·dy
    H = K @ np.concatenate((P, P[:1])).T  # (2 + 6n, N + 1)
    G = H[2 : 2 + 3 * n, :-1] + H[2 + 3 * n :, 1:]  # (3n, N): rows x(t_l), y(t_l), w_l·dy per edge
    X = np.empty((order + 1, n * N))  # rows x^1 … x^(order+1)
    Yw = np.empty((order + 1, n * N))  # rows w·dy·y^0 … w·dy·y^order
    x, y = G[:n].ravel(), G[n : 2 * n].ravel()
    X[0] = x
    Yw[0] = G[2 * n :].ravel()
    for k in range(1, order + 1):
        np.multiply(X[k - 1], x, out=X[k])
        np.multiply(Yw[k - 1], y, out=Yw[k])
    if rows is not None:
        np.testing.assert_array_equal(rows[0], X)
        np.testing.assert_array_equal(rows[1], Yw)
    M = X @ Yw.T
    i, j = np.indices((order + 1, order + 1))
    factors = np.where(i + j <= order, 1.0 / (i + 1.0), 0.0)
    M *= factors if M[0, 0] > 0.0 else -factors
    return M


@pytest.mark.parametrize("order", [1, 2, 4, 5])
def test_kernel_is_the_numpy_reference(rng, order):
    """The compiled quadrature rows give the vectorised numpy implementation's moments bit for bit (the rows are
    the same floats, the product the same BLAS call), on random star polygons of 3 to 2000 vertices, off-centre,
    either winding; the kernel's rows are the reference's, compiled and interpreted."""
    nodes, weights = gauss_legendre_unit((order + 3) // 2)
    for n in (3, 7, 119, 2000):
        contour = star_polygon(rng, n, center=rng.normal(0.0, 0.03, 2), radius=0.02)
        contour = contour[::-1] if rng.random() < 0.5 else contour
        reference = numpy_moments(contour, order)
        np.testing.assert_array_equal(polygon_moments(contour, order), reference)
        for kernel in (quadrature_rows, compiled.jitted(quadrature_rows)):
            X, Yw = np.empty((2, order + 1, len(nodes) * n))
            assert kernel(contour, nodes, weights, X, Yw) > 0.0
            np.testing.assert_array_equal(numpy_moments(contour, order, rows=(X, Yw)), reference)
