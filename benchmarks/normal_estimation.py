"""Cost and accuracy of the model-free normal estimator (`usvs.vision.normal_estimation`).

Cost (median over repeats of the mean of many calls, µs): one image frame of the loop, i.e.
`NormalEstimator.observe(contour, twist, dt)` (prepare the new contour, learn from the previous one, the
estimate on the new one), for exact ellipse contours of 110 / 200 / 400 vertices and an egg mesh section;
its stages; and `boundary_interaction` with the estimated normals, for comparison.

Accuracy (ground truth): after a 3–4 s kinematic sequence (varied twist, 25 Hz), the angle between the
estimated and the true normals (median / 95th percentile / max, degrees) and the relative error per
out-of-plane column (vz, ωx, ωy) of `boundary_interaction` with the estimate, rows scaled by
`usvs.vision.features.SCALE`, against central finite differences of the exact features (ellipsoids) or against
`boundary_interaction` with the cut faces' normals (meshes: exact for the mesh). Cases: the paper
ellipsoid on 8 random oblique cuts, exact and with 0.05 mm contour noise; an ellipsoid of the paper's egg
size; the egg mesh; the heart mesh (arc-length bins).

The machine is shared: compare ratios from one run, not absolute times across runs.

    python benchmarks/normal_estimation.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import median_time, print_table, write_results  # noqa: E402

from usvs.geometry import inverse, make_pose, twist_exp  # noqa: E402
from usvs.imaging.ellipsoid import (  # noqa: E402
    ellipse_polygon,
    exact_features,
    exact_section,
    finite_difference_interaction,
    section_normals,
)
from usvs.imaging.organs import PAPER_EGG_AXES, PAPER_ELLIPSOID_AXES, egg_mesh, heart_mesh  # noqa: E402
from usvs.imaging.section import section  # noqa: E402
from usvs.vision.features import SCALE  # noqa: E402
from usvs.vision.interaction import boundary_interaction  # noqa: E402
from usvs.vision.normal_estimation import NormalEstimator, _prepare  # noqa: E402

DT = 1.0 / 25.0
AXES = np.array(PAPER_ELLIPSOID_AXES)
AMPLITUDE = np.array([1e-3, 1e-3, 2e-3, 0.05, 0.05, 0.03])  # m/s, rad/s


def column_errors(L: np.ndarray, L_ref: np.ndarray) -> np.ndarray:
    D, R = L / SCALE[:, None], L_ref / SCALE[:, None]
    return np.linalg.norm(D - R, axis=0) / np.linalg.norm(R, axis=0)


def angles_deg(n: np.ndarray, m: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(n * m, axis=1), -1.0, 1.0)))


def random_case(seed: int) -> tuple[np.ndarray, Callable[[float], np.ndarray]]:
    """A clearly elliptic oblique cut of the paper ellipsoid and a twist of random sinusoids."""
    rng = np.random.default_rng(seed)
    while True:
        direction = rng.normal(size=3)
        point = direction / np.linalg.norm(direction) * rng.uniform(0.0, 0.5) * AXES
        R = Rotation.random(random_state=rng).as_matrix()
        offset = R @ np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.03, -0.01), 0.0])
        sMo = inverse(make_pose(R, point + offset))
        A, B = exact_section(AXES, sMo).semi_axes
        if (A - B) / A > 0.1 and B > 0.004:
            break
    freq, phase = rng.uniform(0.4, 2.5, 6), rng.uniform(0.0, 2.0 * np.pi, 6)
    return sMo, lambda t: AMPLITUDE * np.sin(freq * t + phase)


def egg_case() -> tuple[np.ndarray, Callable[[float], np.ndarray]]:
    R = Rotation.from_euler("xyz", [-80.0, 15.0, -25.0], degrees=True).as_matrix()
    sMo = inverse(make_pose(R, R @ np.array([0.0, -0.015, 0.0]) + np.array([0.001, -5e-4, 3e-3])))
    amp = np.array([0.5e-3, 0.5e-3, 1e-3, 0.04, 0.04, 0.03])
    freq, phase = np.array([0.7, 0.5, 1.9, 1.3, 1.1, 0.9]), np.arange(6.0)
    return sMo, lambda t: amp * np.sin(freq * t + phase)


def ellipsoid_run(est: NormalEstimator, axes, sMo, twist, frames: int, noise: float = 0.0, n: int = 200):
    rng = np.random.default_rng(7)
    prev = v = None
    for k in range(frames):
        P = ellipse_polygon(exact_section(axes, sMo), n)
        if noise:
            P = P + rng.normal(0.0, noise, P.shape)
        if prev is not None:
            est.update(prev, P, v, DT)
        v, prev, last = twist(k * DT), P, sMo
        sMo = twist_exp(-v * DT) @ sMo
    P = ellipse_polygon(exact_section(axes, last), n)
    seen = P + rng.normal(0.0, noise, P.shape) if noise else P
    ang = angles_deg(est.normals(P), section_normals(axes, last, P))
    L_ref = finite_difference_interaction(lambda T: exact_features(exact_section(axes, T)), last)
    return ang, column_errors(boundary_interaction(seen, est.normals(seen)), L_ref)[2:5]


def mesh_run(est: NormalEstimator, mesh, sMo, twist, frames: int):
    prev = v = None
    for k in range(frames):
        cut = section(mesh, sMo)
        if prev is not None:
            est.update(prev, cut.contour, v, DT)
        v, prev, last = twist(k * DT), cut.contour, cut
        sMo = twist_exp(-v * DT) @ sMo
    got = est.normals(last.contour)
    return angles_deg(got, last.normals), column_errors(boundary_interaction(last.contour, got),
                                                        boundary_interaction(last.contour, last.normals))[2:5]


def summarise(runs: list[tuple[np.ndarray, np.ndarray]]) -> dict:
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
    rng = np.random.default_rng(0)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    rows = timing(args.repeats)
    print_table(rows, "normal estimation, per image frame")
    acc = accuracy()
    print("\naccuracy (angle to the true normals in degrees; relative error of the vz, ωx, ωy columns)")
    for name, r in acc.items():
        a, c = r["angle_deg"], r["column_error_vz_wx_wy"]
        print(f"  {name:<56} angle {a['median']:.2f} / {a['p95']:.2f} / {a['max']:.2f}   columns median "
              f"{' '.join(f'{x:.3f}' for x in c['median'])}  max {' '.join(f'{x:.3f}' for x in c['max'])}")
    path = write_results("normal_estimation", {"timing_us": rows, "accuracy": acc})
    print(f"\nwrote {path}")


if __name__ == "__main__":
    main()
