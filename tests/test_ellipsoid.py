"""The exact ellipsoid section (the ground truth of the other tests) checked from first principles."""

import numpy as np
from conftest import PAPER_AXES, random_cut

from usvs.geometry import inverse, make_pose
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals, surface_normal


def test_section_points_lie_on_ellipsoid_and_plane(rng):
    for _ in range(50):
        sMo = random_cut(rng, PAPER_AXES)
        ell = exact_section(PAPER_AXES, sMo)
        assert ell is not None and ell.semi_axes[0] >= ell.semi_axes[1]
        P = ellipse_polygon(ell, 64)
        oMs = inverse(sMo)
        oP = np.c_[P, np.zeros(64)] @ oMs[:3, :3].T + oMs[:3, 3]
        np.testing.assert_allclose(((oP / PAPER_AXES) ** 2).sum(axis=1), 1.0, atol=1e-12)


def test_principal_cut_and_miss():
    # The plane z_o = 0 (probe z along organ z): the section is the (a1, a2) ellipse.
    ell = exact_section(PAPER_AXES, np.eye(4))
    np.testing.assert_allclose(ell.semi_axes, [0.025, 0.01])
    assert abs(abs(ell.angle) - np.pi / 2) < 1e-12
    assert exact_section(PAPER_AXES, inverse(make_pose(None, [0, 0, 0.05]))) is None


def test_normals_are_outward_and_perpendicular_to_contour(rng):
    sMo = random_cut(rng, PAPER_AXES)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), 400)
    n = section_normals(PAPER_AXES, sMo, P)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    edge = np.roll(P, -1, axis=0) - P
    assert np.max(np.abs((n[:, :2] * edge).sum(axis=1)) / np.linalg.norm(edge, axis=1)) < 1e-3
    outward = (n[:, :2] * (P - P.mean(axis=0))).sum(axis=1)
    assert np.all(outward > 0)
    assert np.allclose(surface_normal(PAPER_AXES, np.array([[0.01, 0, 0]])), [[1, 0, 0]])


def test_wrap_half_pi_is_the_features_one():
    """One implementation: the ground-truth module re-exports the features' wrap_half_pi."""
    import usvs.imaging.ellipsoid as ellipsoid
    import usvs.vision.features as features

    assert ellipsoid.wrap_half_pi is features.wrap_half_pi
