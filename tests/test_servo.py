import numpy as np
import pytest
from conftest import PAPER_AXES

from usvs.geometry import inverse, pose_from_rotvec, twist_exp
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.vision.features import SCALE, error_norm, feature_error, features
from usvs.vision.interaction import boundary_interaction, paper_interaction
from usvs.vision.moments import polygon_moments
from usvs.vision.servo import AdaptiveGain, ServoLaw, combine_interaction, control_twist, pseudo_inverse, saturate


def test_adaptive_gain_parameters():
    g = AdaptiveGain(at_zero=4.0, at_infinity=0.4, slope_at_zero=30.0)
    assert g(0.0) == pytest.approx(4.0)
    assert g(1e9) == pytest.approx(0.4)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-30.0, rel=1e-4)
    assert g(0.1) > g(1.0) > g(10.0)
    with pytest.raises(ValueError):
        AdaptiveGain(0.0, 0.4, 1.0)


def test_saturation_keeps_direction(rng):
    for _ in range(20):
        v = rng.normal(size=6)
        out, k = saturate(v, 0.05, 0.5)
        assert np.linalg.norm(out[:3]) <= 0.05 + 1e-12 and np.linalg.norm(out[3:]) <= 0.5 + 1e-12
        np.testing.assert_allclose(out / np.linalg.norm(out), v / np.linalg.norm(v))
        assert 0 < k <= 1
    small = np.full(6, 1e-3)
    assert np.array_equal(saturate(small, 0.05, 0.5)[0], small)


def test_law_is_eq_28(rng):
    L = rng.normal(size=(5, 6))
    e = rng.normal(size=5) * 1e-3
    out = control_twist(L, e, ServoLaw(gain=1.5, inverse="pinv", max_linear_speed=1e3, max_angular_speed=1e3))
    np.testing.assert_allclose(out.twist, -1.5 * L.T @ np.linalg.solve(L @ L.T, e))
    np.testing.assert_allclose(L @ out.twist, -1.5 * e)  # the error decreases exponentially at rate λ


def test_damped_inverse_bounds_an_ill_conditioned_matrix(rng):
    L = rng.normal(size=(5, 6))
    U, s, Vt = np.linalg.svd(L, full_matrices=False)
    s[-1] = 1e-9 * s[0]
    L_bad = (U * s) @ Vt
    e = U[:, -1] * 1e-3
    plain, cond = pseudo_inverse(L_bad, "pinv")
    damped, _ = pseudo_inverse(L_bad, "damped", damping=1e-4)
    assert cond > 1e8
    assert np.linalg.norm(damped @ e) < 1e-3 * np.linalg.norm(plain @ e)
    assert np.linalg.norm(damped @ e) <= 1e-3 / (2 * np.sqrt(1e-4) * s[0]) * (1 + 1e-9)


def test_combine_interaction():
    a, b = np.ones((5, 6)), 3 * np.ones((5, 6))
    assert np.all(combine_interaction(a, b, "mean") == 2)
    assert combine_interaction(a, b, "desired") is b
    with pytest.raises(ValueError):
        combine_interaction(a, b, "best")


def test_non_finite_inputs_are_refused():
    with pytest.raises(ValueError, match="not finite"):
        control_twist(np.full((5, 6), np.nan), np.zeros(5), ServoLaw())


@pytest.mark.parametrize("model", ["boundary", "paper"])
def test_kinematic_servo_converges_on_exact_ellipsoid(model):
    """The whole math chain in a kinematic loop (no robot): exact sections, sMo ← exp(−v dt)·sMo."""
    axes = PAPER_AXES
    oMs_star = pose_from_rotvec([0.004, -0.03, 0.006], [1.9, 0.35, 0.25])
    oMs = oMs_star @ pose_from_rotvec([0.003, 0.002, -0.004], [0.08, -0.06, 0.05])
    s_star = features(polygon_moments(ellipse_polygon(exact_section(axes, inverse(oMs_star)), 400)))
    law = ServoLaw(gain=1.5, inverse="pinv", max_linear_speed=1.0, max_angular_speed=5.0)
    sMo, dt = inverse(oMs), 0.04
    e0 = None
    for _ in range(150):
        P = ellipse_polygon(exact_section(axes, sMo), 400)
        M = polygon_moments(P)
        e = feature_error(features(M), s_star)
        e0 = e if e0 is None else e0
        L = boundary_interaction(P, section_normals(axes, sMo, P)) if model == "boundary" else (
            paper_interaction(M, sMo, axes))
        sMo = twist_exp(-control_twist(L, e, law).twist * dt) @ sMo
    assert error_norm(e) < 1e-3 * error_norm(e0)


def test_pseudo_inverse_matches_numpy_and_the_law_uses_it(rng):
    L = rng.normal(size=(5, 6)) * np.array([1.0, 1.0, 10.0, 1.0, 0.01])[:, None]
    Lp, cond = pseudo_inverse(L, "pinv")
    np.testing.assert_allclose(Lp, np.linalg.pinv(L), rtol=1e-10, atol=1e-12 * np.abs(Lp).max())
    s = np.linalg.svd(L, compute_uv=False)
    assert cond == pytest.approx(s[0] / s[-1], rel=1e-12)
    e = rng.normal(size=5) * 1e-3
    fast = {"max_linear_speed": 1e3, "max_angular_speed": 1e3}
    for law in (ServoLaw(gain=1.5, **fast), ServoLaw(gain=AdaptiveGain(4.0, 0.4, 30.0), inverse="pinv", **fast)):
        out = control_twist(L, e, law)
        scaled_pinv, _ = pseudo_inverse(L / SCALE[:, None], law.inverse, law.damping)
        gain = law.gain(error_norm(e)) if isinstance(law.gain, AdaptiveGain) else law.gain
        assert out.gain == pytest.approx(gain, rel=1e-15)
        np.testing.assert_allclose(out.raw_twist, -gain * scaled_pinv @ (e / SCALE), rtol=1e-10,
                                   atol=1e-12 * np.abs(out.raw_twist).max())
        np.testing.assert_array_equal(out.twist, out.raw_twist)  # not saturated


def test_drift_term_cancels_a_known_feature_drift(rng):
    """With ṡ = L v + d and the law v = −L⁺(λe + d), the error obeys ė = −λe: the drift is compensated."""
    L = rng.normal(size=(5, 6))
    e = rng.normal(size=5) * 1e-3
    d = rng.normal(size=5) * 1e-3
    law = ServoLaw(gain=0.7, inverse="pinv", max_linear_speed=1e3, max_angular_speed=1e3)
    out = control_twist(L, e, law, drift=d)
    np.testing.assert_allclose(L @ out.twist + d, -0.7 * e, atol=1e-12)


def test_six_feature_law_needs_its_scale(rng):
    L = rng.normal(size=(6, 6))
    e = rng.normal(size=6) * 1e-3
    law = ServoLaw(gain=1.0, inverse="pinv", max_linear_speed=1e3, max_angular_speed=1e3)
    with pytest.raises(ValueError, match="scale"):
        control_twist(L, e, law)
    out = control_twist(L, e, law, scale=np.ones(6))
    np.testing.assert_allclose(L @ out.twist, -e, atol=1e-12)


def test_damped_factors_in_floats_are_numpys():
    """The damped inverse's factors σ/(σ² + μ), computed in plain floats, are numpy's array expression bit for bit."""
    from usvs.vision.servo import _inverted_singular_values

    rng = np.random.default_rng(7)
    for _ in range(200):
        sigma = np.sort(np.exp(rng.normal(0.0, 4.0, 5)))[::-1]
        damping = float(10.0 ** rng.uniform(-12, -2))
        inv, condition = _inverted_singular_values(sigma, "damped", damping)
        np.testing.assert_array_equal(inv, sigma / (sigma**2 + damping * float(sigma[0]) ** 2))
        assert condition == float(sigma[0]) / float(sigma[-1])


def numpy_control_twist(L_hat, error, law, drift=None, scale=SCALE):
    """`control_twist` as numpy operations before its kernels (`usvs.vision.compiled_servo`; commit c66753d,
    verbatim but for the checks): the reference its floats must equal bit for bit."""
    from scipy.linalg.lapack import dgesdd

    scaled_error = error / scale
    gain = law.gain(np.sqrt(scaled_error @ scaled_error)) if isinstance(law.gain, AdaptiveGain) else float(law.gain)
    U, sigma, Vt, _ = dgesdd(L_hat / scale[:, None], compute_uv=1, full_matrices=0)
    values = sigma.tolist()
    smax, smin = values[0], values[-1]
    if law.inverse == "damped":
        mu = law.damping * smax**2
        inv = np.array([x / (x * x + mu) for x in values])
    else:
        inv = np.where(sigma > 1e-12 * smax, 1.0 / np.where(sigma > 0, sigma, 1.0), 0.0)
    target = gain * scaled_error
    if drift is not None:
        target = target + drift / scale
    raw = Vt.T @ (inv * (U.T @ target))
    raw *= -1.0
    vx, vy, vz, wx, wy, wz = raw.tolist()
    lin, ang = np.sqrt(vx * vx + vy * vy + vz * vz), np.sqrt(wx * wx + wy * wy + wz * wz)
    k = min(1.0, law.max_linear_speed / lin if lin > 0 else 1.0, law.max_angular_speed / ang if ang > 0 else 1.0)
    return raw * k, raw, gain, (smax / smin if smin > 0 else float("inf")), k


def test_law_kernels_give_the_numpy_laws_floats():
    """`control_twist` (its element-wise steps in `usvs.vision.compiled_servo`, interpreted for a process's first
    calls, compiled after) equals the numpy law it replaced bit for bit: damped and plain inverses, constant and
    adaptive gains, with and without drift, 5 and 6 features, rank-deficient and badly scaled L̂, saturated or not;
    and each kernel gives the same floats compiled and interpreted."""
    from usvs.sim import compiled
    from usvs.vision import compiled_servo

    rng = np.random.default_rng(3)
    laws = (ServoLaw(gain=1.5, inverse="damped", damping=1e-9), ServoLaw(gain=0.7, inverse="pinv"),
            ServoLaw(gain=AdaptiveGain(2.0, 0.5, 3.0), inverse="damped", damping=1e-3, max_linear_speed=0.01))
    for trial in range(30 * compiled.PLAIN_CALLS):
        k = 5 + trial % 2
        L = rng.normal(size=(k, 6)) * 10.0 ** rng.uniform(-4, 2, size=(k, 1))
        L[trial % k] *= 0.0 if trial % 11 == 0 else 1.0  # rank deficient: σ_min = 0
        e, scale = rng.normal(size=k) * 10.0 ** rng.uniform(-4, 1), np.abs(rng.normal(size=k)) + 1e-3
        drift = rng.normal(size=k) * 1e-3 if trial % 3 == 0 else None
        law = laws[trial % 3]
        out = control_twist(L, e, law, drift=drift, scale=scale)
        reference = numpy_control_twist(L, e, law, drift, scale)
        for got, expected in zip(out, reference, strict=True):
            np.testing.assert_array_equal(got, expected)
        for kernel in (compiled_servo.saturated, compiled.jitted(compiled_servo.saturated)):
            twist = np.empty(6)
            assert kernel(out.raw_twist, 0.05, 0.5, twist) == saturate(out.raw_twist, 0.05, 0.5)[1]
            np.testing.assert_array_equal(twist, saturate(out.raw_twist, 0.05, 0.5)[0])
        sigma = np.sort(np.abs(rng.normal(size=k)))[::-1] * (0.0 if trial % 13 == 0 else 1.0)
        factors = []
        for kernel in (compiled_servo.singular_value_factors, compiled.jitted(compiled_servo.singular_value_factors)):
            for damped in (True, False):
                inv = np.empty(k)
                factors.append((kernel(sigma, damped, 1e-9, inv), inv.tolist()))
        assert factors[:2] == factors[2:]
        systems = []
        for kernel in (compiled_servo.scaled_system, compiled.jitted(compiled_servo.scaled_system)):
            A, scaled_error, target = np.empty((k, 6)), np.empty(k), np.empty(k)
            assert kernel(L, e, scale, 1.5, A, scaled_error, target)
            np.testing.assert_array_equal(A, L / scale[:, None])
            np.testing.assert_array_equal(target, 1.5 * (e / scale))
            systems.append(scaled_error)
        np.testing.assert_array_equal(*systems)
