"""Oblique cuts of an ellipsoid (probe poses sMo) and their exact ground truth.

Frames: {o} the organ (ellipsoid centred at its origin, semi-axes along its axes), {s} the probe (image
plane z = 0, x lateral, y depth). Lengths in metres, angles in radians unless named ``_deg``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from usvs.geometry import inverse, make_pose
from usvs.imaging.ellipsoid import (
    EllipseSection,
    ellipse_polygon,
    exact_features,
    exact_section,
    finite_difference_interaction,
)
from usvs.imaging.section import Section
from usvs.vision.moments import polygon_moments

POLYGON_POINTS = 2000  # vertices of the exact-ellipse polygon (moment error ~1e-6 relative)
MAX_OFFSET = 0.9  # largest plane offset sampled, relative to the support distance h(n)
MIN_ECCENTRICITY = 0.1  # (A − B)/A: below it α is ill-defined and its row of L blows up


def random_cut(rng: np.random.Generator, axes: Sequence[float] | np.ndarray, depth: float = 0.7) -> np.ndarray:
    """(4, 4) sMo of a random plane through a random point inside the ellipsoid of semi-axes `axes` (3,) m.

    The point is a uniformly random direction times U(0, `depth`) times the semi-axes; the plane's
    orientation is uniform (`Rotation.random`); the probe origin is offset in the plane by
    (U(−1, 1), U(−3, −1)) cm, so that image coordinates are not centred on the section and it lies at
    positive depth. Draws, in order: normal(3), uniform, rotation, uniform, uniform.
    """
    direction = rng.normal(size=3)
    point = direction / np.linalg.norm(direction) * rng.uniform(0.0, depth) * np.asarray(axes)
    R = Rotation.random(random_state=rng).as_matrix()
    offset = R @ np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.03, -0.01), 0.0])
    return inverse(make_pose(R, point + offset))


def exact_L(axes: np.ndarray, sMo: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """(5, 6) exact interaction matrix of the ellipsoid section by central finite differences (probe twist
    step `step`) of the exact features (`usvs.imaging.ellipsoid.exact_features`)."""
    return finite_difference_interaction(lambda T: exact_features(exact_section(axes, T)), sMo, step=step)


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
    """h(n) = sqrt(Σ aᵢ² nᵢ²): distance from the centre of the tangent plane of unit normal n (m)."""
    return float(np.sqrt(np.sum((axes * normal_o) ** 2)))


def cut_pose(axes: np.ndarray, normal_o: Sequence[float] | np.ndarray, offset: float, inplane_angle: float,
             origin_xy: tuple[float, float] = (0.0, -0.02)) -> np.ndarray:
    """(4, 4) sMo of the plane of unit normal `normal_o` ({o}) at `offset`·h(n) from the centre.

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


def make_cut(axes: np.ndarray, sMo: np.ndarray) -> CutData | None:
    """The `CutData` of a pose, or None when the section misses the ellipsoid or is near-circular
    ((A − B)/A < `MIN_ECCENTRICITY`)."""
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
    in-plane angle uniform, probe origin offset in the plane by (U(−1, 1), U(−3, −1)) cm as `random_cut`.
    Near-circular sections are rejected; returns (cuts, rejected)."""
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


def min_section_area(half_extents: np.ndarray, fraction: float = 0.2) -> float:
    """`fraction` of π·(the two smallest half-extents (3,) m): the smallest section area (m²) a study keeps."""
    small = np.sort(half_extents)
    return fraction * np.pi * small[0] * small[1]


def is_single_loop(sec: Section | None, min_area: float) -> bool:
    """True when the mesh section exists, is one loop and has at least `min_area` (m²)."""
    return sec is not None and sec.n_loops == 1 and sec.area >= min_area
