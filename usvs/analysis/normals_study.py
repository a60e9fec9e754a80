"""Cost and accuracy of the model-free normal estimator (`usvs.vision.normal_estimation`), against ground
truth: exact ellipsoid sections (analytic normals, finite differences of the exact features) and mesh
sections (the cut faces' normals), under known probe motion.

The probe moves by a twist v(t) (6,) in {s} (m/s, rad/s) between images dt = `DT` apart:
sMo ← exp(−v·dt)·sMo.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from usvs.analysis.accuracy import angles_deg, column_errors
from usvs.analysis.cuts import exact_L, random_cut
from usvs.analysis.timing import median_time
from usvs.geometry import inverse, make_pose, twist_exp
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.imaging.organs import PAPER_EGG_AXES, PAPER_ELLIPSOID_AXES, egg_mesh, heart_mesh
from usvs.imaging.section import Section, section
from usvs.vision.interaction import boundary_interaction
from usvs.vision.normal_estimation import NormalEstimator, _prepare

DT = 1.0 / 25.0  # the image period of the paper, s
AXES = np.array(PAPER_ELLIPSOID_AXES)
#: Twist amplitudes (m/s, rad/s) of the test sequences: a probe sweeping at a few mm/s and a few °/s.
AMPLITUDE = np.array([1e-3, 1e-3, 2e-3, 0.05, 0.05, 0.03])

Twist = Callable[[float], np.ndarray]


def random_case(seed: int, axes: np.ndarray = AXES) -> tuple[np.ndarray, Twist]:
    """A clearly elliptic oblique cut sMo (4, 4) of the ellipsoid and a varied twist v(t): each component a
    sinusoid of amplitude `AMPLITUDE`, random frequency (0.4–2.5 rad/s) and phase."""
    rng = np.random.default_rng(seed)
    while True:
        sMo = random_cut(rng, axes, depth=0.5)
        A, B = exact_section(axes, sMo).semi_axes
        if (A - B) / A > 0.1 and B > 0.004:
            break
    freq, phase = rng.uniform(0.4, 2.5, 6), rng.uniform(0.0, 2.0 * np.pi, 6)
    return sMo, lambda t: AMPLITUDE * np.sin(freq * t + phase)


def egg_case() -> tuple[np.ndarray, Twist]:
    """An oblique cut along the long axis of an organ of the paper's egg size, and a slower twist."""
    R = Rotation.from_euler("xyz", [-80.0, 15.0, -25.0], degrees=True).as_matrix()
    sMo = inverse(make_pose(R, R @ np.array([0.0, -0.015, 0.0]) + np.array([0.001, -5e-4, 3e-3])))
    amp = np.array([0.5e-3, 0.5e-3, 1e-3, 0.04, 0.04, 0.03])
    freq, phase = np.array([0.7, 0.5, 1.9, 1.3, 1.1, 0.9]), np.arange(6.0)
    return sMo, lambda t: amp * np.sin(freq * t + phase)


def feed_ellipsoid(est: NormalEstimator, axes: np.ndarray, sMo: np.ndarray, twist: Twist, frames: int, *,
                   noise: float = 0.0, rng: np.random.Generator | None = None, n_points: int = 200) -> np.ndarray:
    """Feed `frames` successive exact sections (polygons of `n_points`, plus Gaussian noise of std `noise` m
    drawn from `rng` when noise > 0) to the estimator, the probe moving by twist(t) between them; returns
    the pose sMo of the last frame."""
    prev = v = None
    for k in range(frames):
        P = ellipse_polygon(exact_section(axes, sMo), n_points)
        if noise:
            P = P + rng.normal(0.0, noise, P.shape)
        if prev is not None:
            est.update(prev, P, v, DT)
        v = twist(k * DT)
        prev, last = P, sMo
        sMo = twist_exp(-v * DT) @ sMo
    return last


def feed_mesh(est: NormalEstimator, mesh: trimesh.Trimesh, sMo: np.ndarray, twist: Twist, frames: int) -> Section:
    """Feed `frames` successive mesh sections to the estimator, the probe moving by twist(t) between them;
    returns the section of the last frame."""
    prev = v = None
    for k in range(frames):
        cut = section(mesh, sMo)
        if prev is not None:
            est.update(prev, cut.contour, v, DT)
        v = twist(k * DT)
        prev, last = cut.contour, cut
        sMo = twist_exp(-v * DT) @ sMo
    return last


def ellipsoid_run(est: NormalEstimator, axes: np.ndarray, sMo: np.ndarray, twist: Twist, frames: int,
                  noise: float = 0.0, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """(angles (n,) in degrees between the estimated and the analytic normals on the last exact section,
    relative errors (3,) of the vz, ωx, ωy columns of the boundary L̂ with the estimate on the (noisy)
    last contour against the exact L)."""
    rng = np.random.default_rng(7)
    last = feed_ellipsoid(est, axes, sMo, twist, frames, noise=noise, rng=rng, n_points=n)
    P = ellipse_polygon(exact_section(axes, last), n)
    seen = P + rng.normal(0.0, noise, P.shape) if noise else P
    ang = angles_deg(est.normals(P), section_normals(axes, last, P))
    L_ref = exact_L(axes, last)
    return ang, column_errors(boundary_interaction(seen, est.normals(seen)), L_ref)[2:5]


def mesh_run(est: NormalEstimator, mesh: trimesh.Trimesh, sMo: np.ndarray, twist: Twist,
             frames: int) -> tuple[np.ndarray, np.ndarray]:
    """As `ellipsoid_run` on a mesh: truth = the cut faces' normals and the boundary L with them."""
    last = feed_mesh(est, mesh, sMo, twist, frames)
    got = est.normals(last.contour)
    return angles_deg(got, last.normals), column_errors(boundary_interaction(last.contour, got),
                                                        boundary_interaction(last.contour, last.normals))[2:5]


def summarise(runs: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """Angle median/p95/max (degrees) over all runs' points, and column error median/max over the runs."""
    ang = np.concatenate([a for a, _ in runs])
    err = np.array([e for _, e in runs])
    angle = {"median": float(np.median(ang)), "p95": float(np.percentile(ang, 95)), "max": float(ang.max())}
    columns = {"median": np.median(err, axis=0).tolist(), "max": err.max(axis=0).tolist()}
    return {"cases": len(runs), "angle_deg": angle, "column_error_vz_wx_wy": columns}


def time_observe(est: NormalEstimator, A: np.ndarray, B: np.ndarray, v: np.ndarray, repeats: int) -> dict:
    """One loop frame: observe(contour, twist, dt), alternating between two contours dt apart."""
    est.observe(A)
    flip = [B, A]

    def frame():
        flip.reverse()
        return est.observe(flip[0], v, DT)

    return median_time(frame, repeats=repeats, number=300)


def time_stages(A: np.ndarray, B: np.ndarray, v: np.ndarray, repeats: int) -> dict[str, dict]:
    """Stages of a frame (prepare a contour, estimate on it) and `boundary_interaction`, for comparison."""
    est = NormalEstimator()
    est.observe(A)
    normals = est.observe(B, v, DT).normals
    return {
        "  stage: prepare a contour": median_time(lambda: _prepare(B, 1), repeats=repeats, number=500),
        "  stage: estimate on a contour": median_time(lambda: est.estimate(B), repeats=repeats, number=500),
        "  reference: boundary_interaction": median_time(lambda: boundary_interaction(B, normals),
                                                         repeats=repeats, number=500),
    }


def timing(repeats: int) -> dict[str, dict]:
    """`median_time` rows (µs) of one loop frame for ellipse contours of 110 / 200 / 400 vertices and an
    egg mesh section, and of its stages."""
    rows: dict[str, dict] = {}
    v = AMPLITUDE * np.array([1.0, -1.0, 1.0, 0.5, -0.5, 1.0])
    sMo, _ = random_case(0)
    moved = twist_exp(-v * DT) @ sMo
    for n in (110, 200, 400):
        A, B = ellipse_polygon(exact_section(AXES, sMo), n), ellipse_polygon(exact_section(AXES, moved), n)
        rows[f"observe: ellipse, N={n}"] = time_observe(NormalEstimator(), A, B, v, repeats)
        if n == 200:
            smooth = NormalEstimator(smoothing=3)
            rows[f"observe: ellipse, N={n}, smoothing=3"] = time_observe(smooth, A, B, v, repeats)
            rows.update(time_stages(A, B, v, repeats))
    egg = egg_mesh(PAPER_EGG_AXES, asymmetry=0.1)
    sMo, _ = egg_case()
    A, B = section(egg, sMo).contour, section(egg, twist_exp(-v * DT) @ sMo).contour
    rows[f"observe: egg mesh section, N={len(A)}"] = time_observe(NormalEstimator(), A, B, v, repeats)
    return rows


def accuracy() -> dict[str, dict]:
    """`summarise` of each case: the paper ellipsoid on 8 random cuts (exact, noisy, arc-length bins), an
    ellipsoid of the egg's size, the egg mesh and the heart mesh (6 cuts, both parametrisations)."""
    out = {}
    out["paper ellipsoid, 8 cuts, exact"] = summarise(
        [ellipsoid_run(NormalEstimator(), AXES, *random_case(s), frames=75) for s in range(8)])
    out["paper ellipsoid, 8 cuts, 0.05 mm noise (smoothing=3)"] = summarise(
        [ellipsoid_run(NormalEstimator(smoothing=3), AXES, *random_case(s), frames=75, noise=5e-5)
         for s in range(8)])
    out["paper ellipsoid, 8 cuts, 0.05 mm noise (smoothing=0)"] = summarise(
        [ellipsoid_run(NormalEstimator(), AXES, *random_case(s), frames=75, noise=5e-5) for s in range(8)])
    out["paper ellipsoid, 8 cuts, exact, arclength bins"] = summarise(
        [ellipsoid_run(NormalEstimator(parametrisation="arclength"), AXES, *random_case(s), frames=75)
         for s in range(8)])
    out["ellipsoid of the paper's egg size"] = summarise(
        [ellipsoid_run(NormalEstimator(), np.array(PAPER_EGG_AXES), *egg_case(), frames=100)])
    egg = egg_mesh(PAPER_EGG_AXES, asymmetry=0.1)
    out["egg mesh (2000 faces)"] = summarise([mesh_run(NormalEstimator(), egg, *egg_case(), frames=100)])
    heart = heart_mesh()
    _, twist = egg_case()
    for par in ("arclength", "normal"):
        runs = []
        rng = np.random.default_rng(0)
        for _ in range(6):
            angles = [-90 + rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-180, 180)]
            R = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
            sMo = inverse(make_pose(R, R @ np.array([0.0, -0.025, 0.0]) + rng.uniform(-3e-3, 3e-3, 3)))
            runs.append(mesh_run(NormalEstimator(parametrisation=par), heart, sMo, twist, frames=100))
        out[f"heart mesh, 6 cuts, {par} bins"] = summarise(runs)
    return out


