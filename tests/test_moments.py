import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usvs.vision.moments import polygon_moments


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
