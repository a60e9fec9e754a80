"""Model-free normal estimation against ground truth: exact ellipsoid sections (analytic normals, finite
differences of the exact features) and mesh sections (the cut faces' normals), under known probe motion."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from conftest import PAPER_AXES
from scipy.spatial.transform import Rotation

from usvs.analysis.accuracy import angles_deg, column_errors
from usvs.analysis.cuts import exact_L
from usvs.analysis.noisy_normals import ellipsoid_noise_case
from usvs.analysis.normals_study import egg_case, feed_ellipsoid, feed_mesh
from usvs.analysis.normals_study import random_case as generic_case
from usvs.geometry import inverse, make_pose, pose_from_rotvec, twist_exp
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.imaging.organs import PAPER_EGG_AXES, egg_mesh, heart_mesh
from usvs.imaging.sensors import Observation
from usvs.resources import shipped_scene
from usvs.scene import load_scene
from usvs.vision.feature_set import make_feature_set
from usvs.vision.features import error_norm, feature_error, features
from usvs.vision.interaction import boundary_interaction
from usvs.vision.interaction_model import NOISY_CONTOUR_OPTIONS, EstimatedModel
from usvs.vision.moments import polygon_moments
from usvs.vision.normal_estimation import (
    MAX_SLOPE,
    NormalEstimate,
    NormalEstimationError,
    NormalEstimator,
    probing_twist,
)
from usvs.vision.servo import ServoLaw, control_twist

DT = 1.0 / 25.0  # the image period of the paper
N_POINTS = 200


def run_ellipsoid(est: NormalEstimator, sMo: np.ndarray, twist: Callable[[float], np.ndarray], frames: int,
                  axes=PAPER_AXES, noise: float = 0.0, seed: int = 0) -> np.ndarray:
    """Feed `frames` successive exact sections to the estimator, the probe moving by twist(t) between
    them (sMo ← exp(−v·dt)·sMo); returns the pose of the last frame."""
    return feed_ellipsoid(est, axes, sMo, twist, frames, noise=noise, rng=np.random.default_rng(seed),
                          n_points=N_POINTS)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_recovers_ellipsoid_normals_and_exact_interaction(seed):
    """After 3 s of varied motion the normals are within 2° (95 %), 4° (all) of the analytic ones, and
    the boundary form with them is within 6 % per column of the finite differences of the exact
    features; with the prior alone (k = 0) the out-of-plane columns would be 100 % off."""
    sMo0, twist = generic_case(seed)
    est = NormalEstimator()
    sMo = run_ellipsoid(est, sMo0, twist, frames=75)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    got = est.estimate(P)
    truth = section_normals(PAPER_AXES, sMo, P)
    ang = angles_deg(got.normals, truth)
    assert np.median(ang) < 0.5 and np.percentile(ang, 95) < 2.0 and ang.max() < 4.0
    assert np.allclose(np.linalg.norm(got.normals, axis=1), 1.0)
    assert got.confidence.min() > 0.9
    L_ref = exact_L(PAPER_AXES, sMo)
    err = column_errors(boundary_interaction(P, got.normals), L_ref)
    assert np.all(err[[0, 1, 5]] < 1e-3)  # in-plane columns do not depend on the normals
    assert np.all(err[2:5] < 0.06)
    prior_only = column_errors(boundary_interaction(P, NormalEstimator().normals(P)), L_ref)
    assert np.all(prior_only[2:5] > 0.99)


def test_arclength_parametrisation_also_recovers_the_normals():
    sMo0, twist = generic_case(0)
    est = NormalEstimator(parametrisation="arclength")
    sMo = run_ellipsoid(est, sMo0, twist, frames=75)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    ang = angles_deg(est.normals(P), section_normals(PAPER_AXES, sMo, P))
    assert np.median(ang) < 0.6 and np.percentile(ang, 95) < 3.0
    err = column_errors(boundary_interaction(P, est.normals(P)), exact_L(PAPER_AXES, sMo))
    assert np.all(err[2:5] < 0.08)


def test_small_organ_with_egg_axes():
    """The paper's egg semi-axes (0.56, 0.8, 1.65) cm as an exact ellipsoid: smaller radii of curvature."""
    axes = np.array(PAPER_EGG_AXES)
    sMo0, twist = egg_case()
    est = NormalEstimator()
    sMo = run_ellipsoid(est, sMo0, twist, frames=100, axes=axes)
    P = ellipse_polygon(exact_section(axes, sMo), N_POINTS)
    ang = angles_deg(est.normals(P), section_normals(axes, sMo, P))
    assert np.median(ang) < 0.5 and np.percentile(ang, 95) < 2.0
    err = column_errors(boundary_interaction(P, est.normals(P)), exact_L(axes, sMo))
    assert np.all(err[2:5] < 0.06)


@pytest.mark.parametrize("prior_k", [0.0, 0.3])
def test_without_out_of_plane_motion_the_estimate_stays_at_the_prior(prior_k):
    sMo, _ = generic_case(1)
    est = NormalEstimator(prior_k=prior_k)
    in_plane = np.array([2e-3, -1e-3, 0.0, 0.0, 0.0, 0.2])
    run_ellipsoid(est, sMo, lambda t: in_plane * np.cos(t), frames=30)
    run_ellipsoid(est, sMo, lambda t: np.zeros(6), frames=5)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    got = est.estimate(P)
    assert np.array_equal(got.k, np.full(N_POINTS, prior_k))
    assert np.all(got.excitation == 0.0) and np.all(got.confidence == 0.0)
    assert est.updates == 29 + 4


def test_in_plane_motion_keeps_what_was_learnt():
    """The bins follow the organ, not the image: after learning, a large in-plane rotation and
    translation (no out-of-plane motion) leaves the estimate on the moved section as accurate."""
    sMo0, twist = generic_case(2)
    est = NormalEstimator()
    sMo = run_ellipsoid(est, sMo0, twist, frames=75)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    before = angles_deg(est.normals(P), section_normals(PAPER_AXES, sMo, P))
    in_plane = np.array([3e-3, 2e-3, 0.0, 0.0, 0.0, 0.5])  # 60° about z over 2 s
    v = prev = None
    for k in range(50):
        P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
        if prev is not None:
            est.update(prev, P, v, DT)
        v, prev, last = in_plane * (1.0 + 0.5 * np.sin(k * DT)), P, sMo
        sMo = twist_exp(-v * DT) @ sMo
    after = angles_deg(est.normals(prev), section_normals(PAPER_AXES, last, prev))
    assert abs(np.degrees(est.phi)) > 45.0
    assert np.percentile(after, 95) < np.percentile(before, 95) + 0.2
    assert np.median(after) < np.median(before) + 0.1


@pytest.mark.parametrize("seed", [3, 4])
def test_noise_degrades_gracefully(seed):
    """Gaussian noise of 0.05 mm on every contour coordinate (measuring on 7-vertex moving averages):
    normals within 1° (median), 4° (95 %); out-of-plane columns within 25 % (the vz column of a near-central
    cut is the most sensitive: k of opposite signs on the two sides nearly cancel in ȧ); the prior alone
    would be 100 % off."""
    sMo0, twist = generic_case(seed)
    est = NormalEstimator(smoothing=3)
    sMo = run_ellipsoid(est, sMo0, twist, frames=75, noise=5e-5, seed=7)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    ang = angles_deg(est.normals(P), section_normals(PAPER_AXES, sMo, P))
    assert np.median(ang) < 1.0 and np.percentile(ang, 95) < 4.0
    noisy = P + np.random.default_rng(8).normal(0.0, 5e-5, P.shape)  # the loop only sees noisy contours
    err = column_errors(boundary_interaction(noisy, est.normals(noisy)), exact_L(PAPER_AXES, sMo))
    assert np.all(err[2:5] < 0.25)


@pytest.fixture(scope="module")
def egg():
    return egg_mesh(PAPER_EGG_AXES, asymmetry=0.1)


def test_egg_mesh_sections(egg):
    """A non-ellipsoid: the egg mesh, truth = the normals of the faces the plane cuts. The estimate is
    smooth and the true normals are faceted (a few degrees between neighbouring faces), so the angle
    error is dominated by the facets; the boundary form with the estimate is within 8 % per column of the
    one with the true face normals (which is exact for the mesh)."""
    est = NormalEstimator()
    last = feed_mesh(est, egg, *egg_case(), frames=100)
    got = est.estimate(last.contour)
    ang = angles_deg(got.normals, last.normals)
    assert np.median(ang) < 2.5 and np.percentile(ang, 95) < 6.0
    err = column_errors(boundary_interaction(last.contour, got.normals),
                        boundary_interaction(last.contour, last.normals))
    assert np.all(err[2:5] < 0.08)


def test_heart_mesh_sections_with_arclength_bins():
    """A non-convex section (the heart-like mesh: a few concave vertices), binned by arc length: the boundary
    form with the estimate is within 15 % per column of the one with the cut faces' normals."""
    mesh = heart_mesh()
    R = Rotation.from_euler("xyz", [-80.0, 15.0, -25.0], degrees=True).as_matrix()
    sMo = inverse(make_pose(R, R @ np.array([0.0, -0.02, 0.0]) + np.array([0.001, -5e-4, 3e-3])))
    _, twist = egg_case()
    est = NormalEstimator(parametrisation="arclength")
    last = feed_mesh(est, mesh, sMo, twist, frames=100)
    z = last.contour @ [1.0, 1j]
    e = np.roll(z, -1) - z
    assert np.any(np.angle(np.roll(e, -1) / e) < 0.0)  # not convex
    got = est.estimate(last.contour)
    ang = angles_deg(got.normals, last.normals)
    assert np.median(ang) < 2.0 and np.percentile(ang, 95) < 5.0
    err = column_errors(boundary_interaction(last.contour, got.normals),
                        boundary_interaction(last.contour, last.normals))
    assert np.all(err[2:5] < 0.15)


def test_probing_dither_alone_teaches_the_normals():
    """With a still servo, the vz dither of `probing_twist` (1 mm/s at 1 Hz) is enough excitation."""
    sMo0, _ = generic_case(4)
    est = NormalEstimator()
    sMo = run_ellipsoid(est, sMo0, probing_twist, frames=50)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    got = est.estimate(P)
    assert got.confidence.min() > 0.9
    ang = angles_deg(got.normals, section_normals(PAPER_AXES, sMo, P))
    assert np.median(ang) < 0.5 and np.percentile(ang, 95) < 2.0
    assert probing_twist(0.25).tolist() == [0.0, 0.0, 1e-3, 0.0, 0.0, 0.0]


def closed_loop(mode: str, frames: int = 300) -> tuple[int | None, float]:
    """Kinematic moment servo on the exact ellipsoid (25 Hz, boundary L̂ at the current section): the
    frame where the error norm falls below 0.05 (None: not within `frames`) and the last error norm."""
    sMo_star, _ = generic_case(6)
    s_star = features(polygon_moments(ellipse_polygon(exact_section(PAPER_AXES, sMo_star), N_POINTS)))
    sMo = twist_exp(np.array([3e-3, -2e-3, 4e-3, 0.12, -0.1, 0.15])) @ sMo_star
    law = ServoLaw(gain=0.7, max_linear_speed=0.01, max_angular_speed=0.2)
    est, v = NormalEstimator(), None
    if mode == "model prior":  # a rough ellipsoid model: axes 50 % too large, pose off by 5 mm and 17°
        P0 = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
        model_sMo = sMo @ pose_from_rotvec([5e-3, -5e-3, 5e-3], [0.3, 0.0, 0.0])
        est.set_prior(P0, section_normals(1.5 * PAPER_AXES, model_sMo, P0))
    for k in range(frames):
        P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
        e = feature_error(features(polygon_moments(P)), s_star)
        if error_norm(e) < 0.05:
            return k, error_norm(e)
        got = est.observe(P, v, DT)
        n = section_normals(PAPER_AXES, sMo, P) if mode == "true normals" else got.normals
        v = control_twist(boundary_interaction(P, n), e, law).twist
        if mode == "dither":
            v = v + (1.0 - got.confidence.min()) * probing_twist(k * DT, amplitude_m_s=2e-3)
        sMo = twist_exp(-v * DT) @ sMo
    return None, error_norm(e)


def test_closed_loop_servo_with_estimated_normals():
    """In the loop: with the prior k = 0 alone the out-of-plane columns of L̂ are zero, the servo never
    moves out of plane, nothing is learnt and it stalls; seeded from a rough model, or with the vz dither
    while the confidence is low, it converges as fast as with the true normals (±5 %)."""
    reference, _ = closed_loop("true normals")
    assert reference is not None
    stalled, last = closed_loop("prior k = 0")
    assert stalled is None and last > 1.0
    for mode in ("model prior", "dither"):
        frames, _ = closed_loop(mode)
        assert frames is not None and abs(frames - reference) <= 0.05 * reference


def test_gated_forgetting_holds_the_estimate_when_the_probe_stops():
    """Gated forgetting forgets only with new information: a still probe keeps estimate and excitation.
    Plain exponential forgetting keeps the estimate too but lets the excitation (the information) decay."""
    sMo0, twist = generic_case(0)
    runs = {}
    for gated in (True, False):
        est = NormalEstimator(gated_forgetting=gated)
        sMo = run_ellipsoid(est, sMo0, twist, frames=50)
        learnt = est.k_bins, est.excitation_bins
        run_ellipsoid(est, sMo, lambda t: np.zeros(6), frames=100)  # the probe stands still for 4 s
        runs[gated] = learnt, (est.k_bins, est.excitation_bins)
    (k0, e0), (k1, e1) = runs[True]
    assert np.array_equal(k0, k1) and np.array_equal(e0, e1)
    (k0, e0), (k1, e1) = runs[False]
    assert np.allclose(e1, 0.98**100 * e0) and np.allclose(k1, k0, atol=0.02)


def test_confidence_grows_with_excitation_and_reset_forgets():
    sMo0, twist = generic_case(1)
    est = NormalEstimator()
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo0), N_POINTS)
    c0 = est.confidence(P)
    run_ellipsoid(est, sMo0, lambda t: 0.05 * twist(t), frames=3)
    c1 = est.confidence(P)
    run_ellipsoid(est, sMo0, twist, frames=20)
    c2 = est.confidence(P)
    assert np.all(c0 == 0.0) and np.median(c1) > 0.0 and np.all(c2 >= c1 - 1e-12) and np.median(c2) > 0.9
    est.reset()
    assert np.all(est.confidence(P) == 0.0) and np.all(est.k_bins == 0.0) and est.phi == 0.0


def test_either_winding_gives_the_same_estimate():
    sMo0, twist = generic_case(2)
    ests = [NormalEstimator(), NormalEstimator()]
    sMo, prev, v = sMo0, None, None
    for k in range(30):
        P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
        if prev is not None:
            ests[0].update(prev, P, v, DT)
            ests[1].update(prev[::-1], P[::-1], v, DT)
        v, prev = twist(k * DT), P
        sMo = twist_exp(-v * DT) @ sMo
    assert np.allclose(ests[0].k_bins, ests[1].k_bins, rtol=1e-9, atol=1e-12)
    a, b = ests[0].estimate(prev), ests[0].estimate(prev[::-1])
    # segment j of the reversed contour is segment N − 2 − j of the original, traversed backwards
    j = (N_POINTS - 2 - np.arange(N_POINTS)) % N_POINTS
    assert np.allclose(b.normals, a.normals[j], atol=1e-12) and np.allclose(b.k, a.k[j])


def test_observe_is_update_with_the_remembered_contour():
    sMo0, twist = generic_case(3)
    a, b = NormalEstimator(), NormalEstimator()
    sMo, prev, v = sMo0, None, None
    for k in range(20):
        P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
        got_b = b.observe(P, v, DT) if k else b.observe(P)
        if prev is not None:
            got_a = a.update(prev, P, v, DT)
            assert np.array_equal(got_a.normals, got_b.normals)
        else:
            assert isinstance(got_b, NormalEstimate) and np.all(got_b.k == 0.0)
        v, prev = twist(k * DT), P
        sMo = twist_exp(-v * DT) @ sMo
    assert a.updates == b.updates == 19


def test_set_prior_from_a_model():
    """A prior seeded from (here: the true) normals reproduces them with no data, up to the bins' linear
    interpolation; the data then take over."""
    sMo, _ = generic_case(5)
    P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
    truth = section_normals(PAPER_AXES, sMo, P)
    est = NormalEstimator()
    est.set_prior(P, truth)
    ang = angles_deg(est.normals(P), truth)
    assert np.median(ang) < 0.3 and ang.max() < 2.0
    assert np.all(est.confidence(P) == 0.0)
    est2 = NormalEstimator()
    est2.set_prior(P, truth[:, 2] / np.hypot(truth[:, 0], truth[:, 1]))
    assert np.allclose(est2.k_bins, est.k_bins)


def test_near_tangent_prior_is_clamped_like_the_boundary_form():
    est = NormalEstimator(prior_k=1e3)
    assert np.all(est.k_bins == MAX_SLOPE)


def test_bad_inputs_raise_domain_errors():
    est = NormalEstimator()
    P = ellipse_polygon(exact_section(PAPER_AXES, generic_case(0)[0]), 50)
    with pytest.raises(NormalEstimationError, match="shape"):
        est.update(P[:2], P, np.zeros(6), DT)
    with pytest.raises(NormalEstimationError, match="non-finite"):
        est.update(P, np.where(np.arange(50)[:, None] == 3, np.nan, P), np.zeros(6), DT)
    with pytest.raises(NormalEstimationError, match="twist"):
        est.update(P, P, np.zeros(5), DT)
    with pytest.raises(NormalEstimationError, match="dt"):
        est.update(P, P, np.zeros(6), 0.0)
    with pytest.raises(NormalEstimationError, match="weight"):
        est.update(P, P, np.zeros(6), DT, weight=1.5)
    with pytest.raises(NormalEstimationError, match="zero area"):
        est.estimate(np.zeros((5, 2)))
    with pytest.raises(NormalEstimationError, match="prior"):
        est.set_prior(P, np.zeros(49))
    for kwargs in ({"n_bins": 2}, {"forgetting": 0.0}, {"prior_weight": 0.0}, {"parametrisation": "angle"},
                   {"trend_length": -1.0}, {"search_window": 0}, {"prior_k": [0.0, 1.0]}, {"prior_sd": 0.0},
                   {"outlier_sigma": -1.0}, {"min_motion": -1e-4}, {"min_motion": 1.0}):
        with pytest.raises(NormalEstimationError):
            NormalEstimator(**kwargs)


# ---------------------------------------------------------------- noisy contours (the robust options)
ROBUST = {**NOISY_CONTOUR_OPTIONS, "outlier_sigma": 3.0}


@pytest.mark.parametrize("seed", [0, 1])
def test_noise_aware_prior_halves_the_normal_error_at_bmode_noise(seed):
    """0.3 mm Gaussian contour noise (heart_bmode's), the estimated model's dither plus a slow drift, 6 s: the
    model's noisy-contour options (noise-aware prior, key contours), with or without outlier rejection, keep the
    median normal error well under the plain estimator's (≈ 6° there: W of 50 µm noise forgets at full rate on
    noise)."""
    plain = ellipsoid_noise_case({}, 3e-4, seed)
    assert plain > 4.0
    for options in (ROBUST, NOISY_CONTOUR_OPTIONS):
        assert ellipsoid_noise_case(options, 3e-4, seed) < 0.6 * plain


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_robust_options_leave_exact_contours_nearly_unchanged(seed):
    """Without noise the robust options (the model's noisy-contour ones, and with outlier rejection) estimate
    about as well as the plain estimator: median normal error within 0.3° of it and under 0.5°."""
    plain = ellipsoid_noise_case({}, 0.0, seed)
    assert plain < 0.3
    for options in (ROBUST, NOISY_CONTOUR_OPTIONS):
        robust = ellipsoid_noise_case(options, 0.0, seed)
        assert robust < 0.5 and abs(robust - plain) < 0.3


def test_estimated_model_uses_the_robust_options_only_for_noisy_contours():
    """heart_bmode (B-mode, 0.3 mm contour noise) gets `NOISY_CONTOUR_OPTIONS`; a geometric, noise-free scene
    the plain estimator; confidence weighting scales what a doubtful contour teaches."""
    fs = make_feature_set("paper")
    noisy = EstimatedModel.from_scene(fs, load_scene(shipped_scene("heart_bmode")), None).estimator
    exact = EstimatedModel.from_scene(fs, load_scene(shipped_scene("ellipsoid_exact")), None).estimator
    assert (noisy.smoothing, noisy.prior_sd, noisy.min_motion) == (3, 1.0, 1e-4)
    assert (exact.smoothing, exact.prior_sd, exact.min_motion, exact.outlier_sigma) == (0, None, 0.0, None)
    sMo0, twist = generic_case(1)
    v = twist(0.0)
    contours = [ellipse_polygon(exact_section(PAPER_AXES, M), N_POINTS) for M in (sMo0, twist_exp(-v * DT) @ sMo0)]
    learnt = []
    for weighting in (False, True):
        model = EstimatedModel(fs, NormalEstimator(), confidence_weighting=weighting)
        for P, twist_k in zip(contours, (None, v), strict=True):
            obs = Observation(P, None, None, None, confidence=0.25)
            model.interaction(obs, polygon_moments(P, fs.moment_order), np.eye(4), twist_k, DT)
        learnt.append(model.estimator.excitation_bins)
    assert np.allclose(learnt[1], 0.25 * learnt[0]) and learnt[0].sum() > 0.0


def test_min_motion_learns_only_from_key_contours_far_enough_apart():
    """With min_motion, small steps are composed: no update until max |h| since the key contour ≥ min_motion;
    a pure vz motion of 0.04 mm a frame (1 mm/s at 25 Hz) then learns every 5th frame for min_motion 0.2 mm;
    the learnt k matches the plain estimator's to a few percent of its range."""
    sMo = generic_case(3)[0]
    v = np.array([0.0, 0.0, 1e-3, 0.0, 0.0, 0.0])
    keyed, plain = NormalEstimator(min_motion=2e-4), NormalEstimator()
    excitation = []
    for k in range(26):
        P = ellipse_polygon(exact_section(PAPER_AXES, sMo), N_POINTS)
        for est in (keyed, plain):
            est.observe(P, None if k == 0 else v, None if k == 0 else DT)
        excitation.append(keyed.excitation_bins.sum())
        sMo = twist_exp(-v * DT) @ sMo
    changes = np.flatnonzero(np.diff(excitation) != 0.0) + 1
    assert changes.tolist() == [5, 10, 15, 20, 25]
    assert np.abs(keyed.k_bins - plain.k_bins).max() < 0.05 * np.abs(plain.k_bins).max()


def test_update_weight_zero_learns_nothing_and_scales_the_information():
    sMo0, twist = generic_case(1)
    P0 = ellipse_polygon(exact_section(PAPER_AXES, sMo0), N_POINTS)
    v = twist(0.0)
    P1 = ellipse_polygon(exact_section(PAPER_AXES, twist_exp(-v * DT) @ sMo0), N_POINTS)
    zero, half, full = NormalEstimator(), NormalEstimator(), NormalEstimator()
    zero.update(P0, P1, v, DT, weight=0.0)
    half.update(P0, P1, v, DT, weight=0.5)
    full.update(P0, P1, v, DT)
    assert np.all(zero.excitation_bins == 0.0) and np.all(zero.k_bins == 0.0)
    assert np.allclose(half.excitation_bins, 0.5 * full.excitation_bins)
