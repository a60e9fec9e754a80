"""Extension points from outside the package: a toy feature set (xg, yg, a) registered by name runs the
whole loop, and the record, the report and the summary follow its names; registries are scoped."""

import json

import numpy as np
import pytest
import rerun as rr

import usvs
from usvs.errors import RegistryError
from usvs.geometry import inverse, pose_from_rotvec, twist_exp
from usvs.imaging.ellipsoid import ellipse_polygon, exact_section, section_normals
from usvs.output.record import Recorder
from usvs.output.report import print_table, write_figure
from usvs.registry import Registry
from usvs.resources import SCENES_DIR
from usvs.vision.feature_set import FEATURE_SETS, FeatureSet
from usvs.vision.interaction import boundary_moment_rows
from usvs.vision.interaction_model import INTERACTION_MODELS
from usvs.vision.moments import polygon_moments

TINY = SCENES_DIR / "tiny" / "ellipsoid_boundary.yaml"


class CentroidArea(FeatureSet):
    """s = (xg, yg, a): the centroid and the area, a three-feature set written as a user would."""

    names = ("xg", "yg", "a")
    units = ("m", "m", "m^2")
    scale = np.array([1e-3, 1e-3, 10e-6])
    moment_order = 1

    def features(self, M: np.ndarray) -> np.ndarray:
        a = M[0, 0]
        return np.array([M[1, 0] / a, M[0, 1] / a, a])

    def boundary_interaction(self, contour: np.ndarray, normals: np.ndarray) -> np.ndarray:
        m00, m10, m01 = boundary_moment_rows(contour, normals, [(0, 0), (1, 0), (0, 1)])
        M = polygon_moments(contour, 1)
        a, xg, yg = M[0, 0], M[1, 0] / M[0, 0], M[0, 1] / M[0, 0]
        return np.array([(m10 - xg * m00) / a, (m01 - yg * m00) / a, m00])  # d(m/a) = (dm − (m/a)·da)/a


@pytest.fixture
def centroid_area():
    with FEATURE_SETS.scoped():
        FEATURE_SETS.register("centroid_area", CentroidArea)
        yield CentroidArea()


def test_toy_rows_match_central_finite_differences_on_an_exact_ellipsoid(centroid_area):
    """The toy's boundary-form rows with the analytic normals = central differences of its features on the
    exact elliptic section, under the probe twist (sMo ← exp(−v dt)·sMo)."""
    axes = np.array([0.01, 0.025, 0.04])
    sMo = inverse(pose_from_rotvec([0.002, -0.004, 0.003], [0.3, -0.2, 0.4]))

    def toy_features(pose: np.ndarray) -> np.ndarray:
        return centroid_area.features(polygon_moments(ellipse_polygon(exact_section(axes, pose), 4000), 1))

    contour = ellipse_polygon(exact_section(axes, sMo), 4000)
    L = centroid_area.boundary_interaction(contour, section_normals(axes, sMo, contour))
    h = 1e-6
    L_fd = np.stack([(toy_features(twist_exp(-h * e) @ sMo) - toy_features(twist_exp(h * e) @ sMo)) / (2 * h)
                     for e in np.eye(6)], axis=1)
    scale = np.abs(L_fd).max(axis=1, keepdims=True)
    np.testing.assert_allclose(L / scale, L_fd / scale, atol=1e-3)


def test_a_registered_feature_set_runs_the_loop_and_names_the_outputs(centroid_area, tmp_path):
    scene = usvs.load_scene(TINY, {"servo.features": "centroid_area", "duration_s": 1.0})
    exp = usvs.build_experiment(scene, TINY)
    assert isinstance(exp.feature_set, CentroidArea) and exp.s_star.shape == (3,)
    with Recorder(tmp_path / "r.rrd", model=exp.world.model, organ_mesh=exp.mesh, image_width_m=0.12,
                  image_depth_m=0.12, contour_star=exp.desired.contour, s_star=exp.s_star, scene_name="toy",
                  feature_set=exp.feature_set) as recorder:
        result = usvs.run_loop(exp, recorder=recorder)
    norms = [f.error_norm for f in result.frames]
    assert norms[-1] < 0.5 * norms[0], norms
    assert all(f.s.shape == (3,) and f.error.shape == (3,) for f in result.frames)
    out = usvs.summary(exp, result)
    json.dumps(out, allow_nan=False)
    assert out["feature_names"] == ["xg", "yg", "a"] and out["feature_set"] == "centroid_area"
    assert len(out["s_star"]) == len(out["s_final"]) == len(out["error_final"]) == 3
    table = print_table(result.frames[0].s, result.frames[-1].s, exp.s_star, result.status, exp.feature_set)
    assert [line.split()[0] for line in table.splitlines()[2:]] == ["xg", "yg", "a"]
    write_figure(result.frames, tmp_path / "f.png", contour_initial=None, contour_star=exp.desired.contour,
                 title="toy", feature_set=exp.feature_set)
    entities = {chunk.entity_path for chunk in rr.chunk.RrdReader(tmp_path / "r.rrd").stream()}
    assert {"/errors/xg_mm", "/errors/yg_mm", "/errors/a_mm2"} <= entities
    assert "/errors/alpha_deg" not in entities


def test_registrations_are_scoped_and_checked():
    with FEATURE_SETS.scoped():
        FEATURE_SETS.register("centroid_area", CentroidArea)
        assert "centroid_area" in FEATURE_SETS.names()
        with pytest.raises(RegistryError, match="already registered"):
            FEATURE_SETS.register("centroid_area", CentroidArea)
    assert "centroid_area" not in FEATURE_SETS.names()
    assert FEATURE_SETS.builtin_names() == ("paper", "paper_chi")
    with pytest.raises(RegistryError, match="unknown interaction model 'nope'; expected one of paper, boundary"):
        INTERACTION_MODELS.get("nope")
    with pytest.raises(RegistryError, match="letters, digits"):
        Registry("thing").register("a b", object())


def test_paper_model_needs_a_feature_set_with_a_paper_model(centroid_area):
    with pytest.raises(usvs.SceneError, match="servo"):
        usvs.load_scene(TINY, {"servo.features": "centroid_area", "servo.interaction": "paper"})
