"""Convergence domain of the kinematic servo (`usvs.analysis.kinematic`) with five or six features.

From random offsets of (`OFFSET_M`, `OFFSET_DEG`) around random target poses of a shipped mesh, each
feature model is run on the same targets and offsets; outcomes: the probe pose reached (1 mm, 1°), the image
only (the features reached at another pose), stuck, or the section lost.
"""

from __future__ import annotations

import math

import numpy as np

from usvs.analysis.cuts import is_single_loop, min_section_area, random_cut
from usvs.analysis.kinematic import FeatureModel, KinematicServo, kinematic_servo
from usvs.analysis.sixth_feature import INDICES, NAMES, ORDER, candidate_gradients, candidates
from usvs.geometry import inverse, pose_error, pose_from_rotvec
from usvs.imaging.organs import egg_mesh, half_extents, heart_mesh
from usvs.imaging.section import section
from usvs.vision.features import SCALE, features
from usvs.vision.features6 import SCALE6, boundary_interaction6, features6
from usvs.vision.interaction import boundary_interaction, boundary_moment_rows
from usvs.vision.moments import polygon_moments

OFFSET_M, OFFSET_DEG = 0.005, 10.0
BASIN_CANDIDATES = ("|c30|", "Im c'21^2", "mu'30 mu'03", "arg c'30", "Im c'31")
SERVO = KinematicServo()
FIVE = "5 features"
SHIPPED = "shipped (usvs.vision.features6)"
OUTCOMES = ("pose", "image only", "stuck", "lost")


def candidate_model(name: str) -> FeatureModel:
    """(contour, normals) → (s (6,), L (6, 6)) for a candidate: the five features and their exact rows, then
    the candidate and its row (∂/∂m by central differences in moments, `candidate_gradients`)."""
    c = NAMES.index(name)

    def model(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        M = polygon_moments(contour, ORDER)
        row = candidate_gradients(M)[c] @ boundary_moment_rows(contour, normals, INDICES)
        s = np.append(features(M), candidates(M)[name])
        return s, np.vstack([boundary_interaction(contour, normals), row])

    return model


def shipped_model(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`usvs.vision.features6`: (s, L) of the shipped sixth feature, analytic."""
    return features6(polygon_moments(contour, 3)), boundary_interaction6(contour, normals)


def five_model(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's five features with the exact boundary L (5, 6)."""
    return features(polygon_moments(contour, 2)), boundary_interaction(contour, normals)


def basin_models(units: dict[str, float]) -> tuple[dict[str, FeatureModel], dict[str, np.ndarray]]:
    """(models, their feature scales): five features, the shipped sixth feature and `BASIN_CANDIDATES`
    (each with its unit from `usvs.analysis.conditioning.study`, `units[name]`)."""
    models: dict[str, FeatureModel] = {FIVE: five_model, SHIPPED: shipped_model}
    models.update({name: candidate_model(name) for name in BASIN_CANDIDATES})
    scales = {FIVE: SCALE, SHIPPED: SCALE6}
    scales.update({name: np.append(SCALE, units[name]) for name in BASIN_CANDIDATES})
    return models, scales


def random_offset(rng: np.random.Generator) -> np.ndarray:
    """Probe displacement (4, 4) in {s}: OFFSET_M in a random direction, OFFSET_DEG about a random axis."""
    d, r = rng.normal(size=3), rng.normal(size=3)
    return pose_from_rotvec(d / np.linalg.norm(d) * OFFSET_M, r / np.linalg.norm(r) * math.radians(OFFSET_DEG))


def outcome(norm: float, dist_m: float, angle_rad: float) -> str:
    """One of `OUTCOMES` for a final scaled error norm and probe pose error."""
    if not math.isfinite(norm):
        return "lost"
    if dist_m < 1e-3 and angle_rad < math.radians(1.0):
        return "pose"
    return "image only" if norm < 1e-3 else "stuck"


def _tally(outcomes: dict[str, int], pose_errors: list[tuple[float, float]]) -> dict:
    """Outcome counts with the run count and the median final pose error (mm, degrees) of the runs kept."""
    e = np.array(pose_errors).reshape(-1, 2)
    return dict(outcomes, runs=int(sum(outcomes.values())),
                median_pose_error_mm=float(np.median(e[:, 0]) * 1e3) if len(e) else math.nan,
                median_pose_error_deg=float(np.degrees(np.median(e[:, 1]))) if len(e) else math.nan)


def basin(kind: str, models: dict[str, FeatureModel], scales: dict[str, np.ndarray], n_targets: int,
          n_offsets: int, seed: int) -> dict:
    """Outcomes of the kinematic servo from random (OFFSET_M, OFFSET_DEG) offsets around random targets.

    kind: "heart" or "egg" (the shipped mesh). Per model: counts of "pose" (final probe pose within 1 mm and
    1° of the desired one), "image only" (features reached, error norm < 1e-3, at another pose), "stuck"
    (neither, after the servo's steps), "lost" (the section left the organ or split); the same targets and
    offsets for every model. For the 5-feature law "image only" is the expected outcome. scales: the
    feature scales of each model (convergence test, row scaling).
    """
    mesh = heart_mesh() if kind == "heart" else egg_mesh()
    rng = np.random.default_rng(seed)
    ext = half_extents(mesh)
    min_area = min_section_area(ext)
    outcomes = {name: dict.fromkeys(OUTCOMES, 0) for name in models}
    pose_errors: dict[str, list] = {name: [] for name in models}
    targets = 0
    while targets < n_targets:
        sMo_star = random_cut(rng, ext, 0.6)
        sec = section(mesh, sMo_star)
        if not is_single_loop(sec, min_area):
            continue
        targets += 1
        oMs_star = inverse(sMo_star)
        stars = {name: model(sec.contour, sec.normals) for name, model in models.items()}
        for _ in range(n_offsets):
            oMs0 = oMs_star @ random_offset(rng)
            start = section(mesh, inverse(oMs0))
            if start is None or start.n_loops != 1:
                continue
            for name, model in models.items():
                s_star, L_star = stars[name]
                sMo, norm = kinematic_servo(mesh, inverse(oMs0), s_star, L_star, model, scales[name],
                                            angle_sixth=name.startswith("arg"), servo=SERVO)
                dist, angle = pose_error(inverse(sMo), oMs_star)
                outcomes[name][outcome(norm, dist, angle)] += 1
                if math.isfinite(norm):
                    pose_errors[name].append((dist, angle))
    return {name: _tally(outcomes[name], pose_errors[name]) for name in models}
