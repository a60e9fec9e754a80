"""Scene files: shipped scenes, one-line errors for every kind of bad file, loader properties, Pose,
the generated JSON schema and field reference."""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import pickle
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

import usvs
from usvs import scene as scene_module
from usvs.geometry import inverse
from usvs.imaging.ellipsoid import ellipse_polygon, exact_features, exact_section, finite_difference_interaction
from usvs.resources import DEFAULT_ARM_PATH, SCENES_DIR
from usvs.scene import (
    DOCS_PATH,
    SCHEMA_PATH,
    Pose,
    Scene,
    SceneError,
    default_scene_path,
    docs_with_table,
    load_scene,
    parse_yaml_value,
    scene_json_schema,
    scene_reference_table,
)
from usvs.scene.errors import is_model, unwrap

SHIPPED = sorted((SCENES_DIR).glob("*.yaml")) + sorted((SCENES_DIR / "tiny").glob("*.yaml"))
EXPECTED_SHIPPED = {
    "ellipsoid_exact", "ellipsoid_errors", "egg_bmode", "heart_bmode",
    "ellipsoid_short", "ellipsoid_boundary", "bmode_short",
}  # fmt: skip
SCALE = np.array([1e-3, 1e-3, np.deg2rad(1.0), 1e-3, 1e-5])  # docs/design.md error scale
TWIST_UNIT = np.array([1e-3, 1e-3, 1e-3, np.deg2rad(1.0), np.deg2rad(1.0), np.deg2rad(1.0)])  # 1 mm, 1°

MINIMAL = """\
organ:
  type: ellipsoid
  semi_axes_m: [0.01, 0.025, 0.04]
  pose: {position_m: [0.45, 0.0, 0.2]}
initial:
  pose: {position_m: [0.008, -0.010, 0.046], rotation_deg: [-85.5, 7.5, -24.2]}
desired:
  pose: {position_m: [-0.0063, -0.0075, 0.0414], rotation_deg: [-67.0, 24.4, -34.8]}
"""


def write(tmp_path: Path, text: str, name: str = "scene.yaml") -> Path:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def minimal_dict() -> dict:
    return yaml.safe_load(MINIMAL)


def assert_one_line(message: str, path: Path | str, text: str = "") -> None:
    """One line naming the file, without pydantic's or Python's wording (unless the scene text itself
    holds those words, which the message may quote)."""
    assert message.startswith(f"{path}: "), message
    assert "\n" not in message and "\r" not in message, message
    for noise in ("pydantic", "http", "Input should", "validation error", "Traceback"):
        assert noise not in message or noise in text, message


# ---------------------------------------------------------------------------------------------
# Shipped scenes


def test_every_expected_scene_is_shipped():
    assert {p.stem for p in SHIPPED} >= EXPECTED_SHIPPED


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.relative_to(SCENES_DIR).as_posix())
def test_shipped_scene_loads(path):
    scene = load_scene(path)
    assert scene.name == path.stem
    assert scene.initial.pose is not None
    # a comment header saying what it reproduces, and the schema hint for editors
    lines = path.read_text(encoding="utf-8").splitlines()
    header = [line for line in lines[: next(i for i, line in enumerate(lines) if not line.startswith("#"))]]
    assert header[0].startswith("# yaml-language-server: $schema=")
    schema_ref = (path.parent / header[0].split("$schema=", 1)[1]).resolve()
    assert schema_ref == SCHEMA_PATH.resolve()
    assert sum(len(line) > 20 for line in header) >= 3


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scene_probe_looks_down_into_the_organ(path):
    """The probe faces down (depth axis within 30° of world −z), 2–5 cm from the organ centre."""
    scene = load_scene(path)
    wMo = scene.organ.pose.matrix()
    for pose in (scene.initial.pose, scene.desired.pose):
        oMs = pose.matrix()
        wMs = wMo @ oMs
        assert wMs[:3, 1] @ np.array([0.0, 0.0, -1.0]) > math.cos(math.radians(30.0))
        assert 0.019 <= np.linalg.norm(oMs[:3, 3]) <= 0.055  # ≈ 2–5 cm
        assert wMs[2, 3] > wMo[2, 3]  # above the organ


ELLIPSOID_SCENES = [p for p in SHIPPED if load_scene(p).organ.type == "ellipsoid"]


@pytest.mark.parametrize("path", ELLIPSOID_SCENES, ids=lambda p: p.stem)
def test_shipped_ellipsoid_target_is_generic_and_visible(path):
    """Exact ellipse sections: both images exist and fit the field of view, and the desired cut is a
    generic oblique plane (true L_s of full rank 5, plane off the centre), where the servo cannot stall."""
    scene = load_scene(path)
    axes = scene.organ.semi_axes_m
    width, depth = scene.field_of_view_m
    for pose in (scene.initial.pose, scene.desired.pose):
        ell = exact_section(axes, inverse(pose.matrix()))
        assert ell is not None
        boundary = ellipse_polygon(ell, 256)
        assert np.all(np.abs(boundary[:, 0]) < width / 2) and np.all((boundary[:, 1] > 0) & (boundary[:, 1] < depth))
    oMs = scene.desired.pose.matrix()
    assert abs(oMs[:3, 2] @ oMs[:3, 3]) > 0.002  # the plane passes > 2 mm from the centre
    assert np.all(np.abs(oMs[:3, 2]) > 0.2)  # its normal is not close to a principal plane
    L = finite_difference_interaction(lambda T: exact_features(exact_section(axes, T)), inverse(oMs))
    sigma = np.linalg.svd(L / SCALE[:, None] * TWIST_UNIT, compute_uv=False)
    assert sigma[4] > 1e-2 * sigma[0]


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_shipped_scene_images_fit_on_the_real_mesh(path):
    """On the organ mesh the run will use, the initial and desired sections exist and stay in the image."""
    from usvs.imaging.organs import build_organ_mesh
    from usvs.imaging.section import leaves_field_of_view, section

    scene = load_scene(path)
    mesh = build_organ_mesh(scene.organ)
    for pose in (scene.initial.pose, scene.desired.pose):
        cut = section(mesh, inverse(pose.matrix()))
        assert cut is not None
        assert not leaves_field_of_view(cut, *scene.field_of_view_m)


def test_default_scene_path():
    path = default_scene_path()
    assert path == SCENES_DIR / "ellipsoid_exact.yaml"
    assert path.is_file() and path.parent.parent == Path(usvs.__file__).resolve().parent
    scene = load_scene(path)
    assert scene.servo.gain == 1.5 and scene.servo.interaction == "paper"
    assert scene.organ.semi_axes_m == (0.01, 0.025, 0.04)


def test_ellipsoid_errors_scene_has_the_papers_errors():
    exact = load_scene(SCENES_DIR / "ellipsoid_exact.yaml")
    errors = load_scene(SCENES_DIR / "ellipsoid_errors.yaml")
    ratio = np.array(errors.servo.model.semi_axes_m) / np.array(errors.organ.semi_axes_m)
    np.testing.assert_allclose(np.abs(ratio - 1.0), 0.5)
    E = errors.servo.model.organ_pose_error
    assert np.linalg.norm(E.rotation_deg) == pytest.approx(30.0)
    np.testing.assert_allclose(np.abs(E.position_m), 0.01)
    assert errors.duration_s > exact.duration_s


def test_egg_bmode_section_fits_the_papers_image():
    scene = load_scene(SCENES_DIR / "egg_bmode.yaml")
    bmode = scene.bmode_params()
    assert (bmode.width_px, bmode.depth_px, bmode.pixel_size_m) == (180, 210, 0.0002)
    assert scene.field_of_view_m == pytest.approx((0.036, 0.042))
    assert scene.servo.gain == 0.3
    assert scene.servo.model.semi_axes_m == (0.0056, 0.008, 0.0165)


# ---------------------------------------------------------------------------------------------
# Bad files: one line naming the file and the field


def _mutated(mutate) -> str:
    data = minimal_dict()
    mutate(data)
    return yaml.safe_dump(data, sort_keys=False)


def _set(dotted: str, value):
    def mutate(data: dict) -> None:
        *parents, leaf = dotted.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value

    return mutate


def _drop(dotted: str):
    def mutate(data: dict) -> None:
        *parents, leaf = dotted.split(".")
        node = data
        for part in parents:
            node = node[part]
        del node[leaf]

    return mutate


def _all(*mutations):
    def mutate(data: dict) -> None:
        for m in mutations:
            m(data)

    return mutate


BAD_CASES = [
    # (id, file text, expected field (None: about the file), expected words in the reason)
    ("empty", "", None, "empty"),
    ("only-comments", "# nothing here\n", None, "empty"),
    ("not-yaml", "organ: [1, 2\n", None, "not valid YAML at line"),
    ("tab", "organ:\n\ttype: egg\n", None, "not valid YAML"),
    ("duplicate-key", MINIMAL + "seed: 1\nseed: 2\n", None, "duplicate key 'seed'"),
    ("list", "- 1\n- 2\n", None, "must be a mapping"),
    ("scalar", "just a string\n", None, "must be a mapping"),
    ("unknown-top", MINIMAL + "colour: blue\n", "colour", "unknown key 'colour'"),
    ("unknown-nested", _mutated(_set("servo.gian", 1.0)), "servo.gian", "did you mean 'gain'"),
    ("unknown-in-pose", _mutated(_set("desired.pose.position", [0, 0, 0])), "desired.pose.position", "unknown key"),
    ("missing-organ", _mutated(_drop("organ")), "organ", "required"),
    ("missing-type", _mutated(_drop("organ.type")), "organ.type", "required"),
    ("missing-position", _mutated(_drop("desired.pose.position_m")), "desired.pose.position_m", "required"),
    ("wrong-type-str", _mutated(_set("servo.gain", "fast")), "servo.gain", "must be a number"),
    ("wrong-type-bool", _mutated(_set("servo.gain", True)), "servo.gain", "must be a number"),
    ("wrong-type-mapping", _mutated(_set("servo", [1, 2])), "servo", "must be a mapping"),
    ("wrong-type-int", _mutated(_set("seed", 1.5)), "seed", "must be an integer"),
    ("wrong-type-bool-field", _mutated(_set("record.enabled", "yes please")), "record.enabled", "true or false"),
    ("wrong-length", _mutated(_set("organ.semi_axes_m", [0.01, 0.02])), "organ.semi_axes_m", "list of 3 numbers"),
    (
        "wrong-length-joints",
        _mutated(_all(_drop("initial.pose"), _set("initial.joints_rad", [0.0] * 5))),
        "initial.joints_rad",
        "list of 6 numbers",
    ),  # fmt: skip
    ("nan", _mutated(_set("servo.gain", float("nan"))), "servo.gain", "finite"),
    ("inf", _mutated(_set("organ.semi_axes_m", [0.01, float("inf"), 0.04])), "organ.semi_axes_m[1]", "finite"),
    (
        "nan-position",
        _mutated(_set("organ.pose.position_m", [0.45, float("nan"), 0.2])),
        "organ.pose.position_m[1]",
        "finite",
    ),  # fmt: skip
    ("negative-gain", _mutated(_set("servo.gain", -1.0)), "servo.gain", "must be > 0 (got -1.0)"),
    ("zero-size", _mutated(_set("organ.semi_axes_m", [0.01, 0.0, 0.04])), "organ.semi_axes_m[1]", ">= 1e-05"),
    ("negative-width", _mutated(_set("probe.image_width_m", -0.1)), "probe.image_width_m", ">= 1e-05"),
    ("zero-duration", _mutated(_set("duration_s", 0)), "duration_s", "> 0"),
    ("negative-noise", _mutated(_set("imaging.contour_noise_m", -1e-4)), "imaging.contour_noise_m", ">= 0"),
    ("negative-seed", _mutated(_set("seed", -3)), "seed", ">= 0"),
    ("zero-frames", _mutated(_set("convergence.frames", 0)), "convergence.frames", ">= 1"),
    ("tiny-image", _mutated(_set("imaging.bmode.width_px", 4)), "imaging.bmode.width_px", ">= 8"),
    ("bad-enum", _mutated(_set("organ.type", "cube")), "organ.type", "'egg', 'heart', 'kidney', 'kidney_tiny', "
     "'liver', 'liver_tiny', 'mesh'"),
    ("bad-enum-servo", _mutated(_set("servo.interaction", "magic")), "servo.interaction", "'paper', 'boundary'"),
    ("bad-enum-mode", _mutated(_set("imaging.mode", "xray")), "imaging.mode", "'geometric', 'bmode'"),
    ("bad-enum-type", _mutated(_set("organ.type", 3)), "organ.type", "must be one of 'ellipsoid', 'egg', 'heart', "
     "'kidney', 'kidney_tiny', 'liver', 'liver_tiny', 'mesh' (got 3)"),
    ("bad-features", _mutated(_set("servo.features", "sift")), "servo.features", "'paper', 'paper_chi' (got 'sift')"),
    ("bad-law", _mutated(_set("servo.law", "magic")), "servo.law", "'pseudo_inverse' (got 'magic')"),
    ("paper-chi-with-paper-model", _mutated(_set("servo.features", "paper_chi")), "servo.features",
     "'paper_chi' has no paper model: needs servo.interaction 'boundary' or 'estimated'"),
    ("old-sixth-feature", _mutated(_set("servo.sixth_feature", True)), "servo.sixth_feature", "unknown key"),
    ("duplicate-joints", _mutated(_set("robot.joints", ["j1", "j2", "j3", "j4", "j5", "j1"])), "robot.joints",
     "distinct"),
    ("five-joints", _mutated(_set("robot.joints", ["j1", "j2", "j3", "j4", "j5"])), "robot.joints",
     "must be a list of 6 strings"),
    ("zero-image-rate", _mutated(_set("rates.image_hz", 0)), "rates.image_hz", ">= 0.001"),
    ("control-below-image", _mutated(_set("rates.control_hz", 10)), "rates.control_hz", ">= rates.image_hz"),
    ("control-not-multiple", _mutated(_set("rates.image_hz", 30)), "rates.control_hz", "integer multiple"),
    ("physics-not-multiple", _mutated(_set("rates.physics_dt_s", 0.003)), "rates.physics_dt_s", "integer multiple"),
    ("physics-too-slow", _mutated(_set("rates.physics_dt_s", 0.01)), "rates.physics_dt_s", "<= 0.005"),
    (
        "physics-below-control",
        _mutated(_all(_set("rates.control_hz", 300), _set("rates.physics_dt_s", 0.005))),
        "rates.physics_dt_s",
        "<= 1/rates.control_hz",
    ),  # fmt: skip
    ("no-semi-axes", _mutated(_drop("organ.semi_axes_m")), "organ.semi_axes_m", "required for type 'ellipsoid'"),
    ("heart-with-axes", _mutated(_set("organ.type", "heart")), "organ.semi_axes_m", "must be null for type 'heart'"),
    (
        "mesh-without-file",
        _mutated(_all(_set("organ.type", "mesh"), _drop("organ.semi_axes_m"))),
        "organ.file",
        "required for type 'mesh'",
    ),  # fmt: skip
    (
        "mesh-file-missing",
        _mutated(_all(_set("organ.type", "mesh"), _drop("organ.semi_axes_m"), _set("organ.file", "nope.stl"))),
        "organ.file",
        "not found",
    ),  # fmt: skip
    (
        "mesh-file-bad-suffix",
        _mutated(_all(_set("organ.type", "mesh"), _drop("organ.semi_axes_m"), _set("organ.file", "mesh.txt"))),
        "organ.file",
        ".stl, .obj or .ply",
    ),  # fmt: skip
    ("file-for-ellipsoid", _mutated(_set("organ.file", "x.stl")), "organ.file", "only for type 'mesh'"),
    ("scale-for-ellipsoid", _mutated(_set("organ.scale", 0.001)), "organ.scale", "only for type 'mesh'"),
    (
        "resolution-for-heart",
        _mutated(_all(_set("organ.type", "heart"), _drop("organ.semi_axes_m"), _set("organ.resolution_m", 0.002))),
        "organ.resolution_m",
        "null",
    ),  # fmt: skip
    ("robot-model-missing", _mutated(_set("robot.model", "no_arm.xml")), "robot.model", "not found"),
    ("both-initial", _mutated(_set("initial.joints_rad", [0.0] * 6)), "initial.joints_rad", "exactly one"),
    ("no-initial", _mutated(_drop("initial.pose")), "initial.pose", "exactly one"),
    (
        "both-organ-estimates",
        _mutated(
            _set(
                "servo.model",
                {"organ_pose": {"position_m": [0.45, 0, 0.2]}, "organ_pose_error": {"position_m": [0.01, 0, 0]}},
            )
        ),
        "servo.model.organ_pose_error",
        "not both",
    ),  # fmt: skip
    ("paper-egg-without-model", _mutated(_set("organ.type", "egg")), "servo.model.semi_axes_m", "ellipsoid"),
    ("bad-name", _mutated(_set("name", "my scene")), "name", "letters, digits"),
    ("short-duration", _mutated(_set("duration_s", 0.01)), "duration_s", "at least one image frame"),
    (
        "adaptive-incomplete",
        _mutated(_set("servo.adaptive_gain", {"at_zero": 4.0, "at_infinity": 0.4})),
        "servo.adaptive_gain.slope_at_zero",
        "required",
    ),  # fmt: skip
]


@pytest.mark.parametrize(("text", "field", "words"), [c[1:] for c in BAD_CASES], ids=[c[0] for c in BAD_CASES])
def test_bad_file_gives_one_line_naming_file_and_field(tmp_path, text, field, words):
    path = write(tmp_path, text, "bad.yaml")
    with pytest.raises(SceneError) as info:
        load_scene(path)
    message = str(info.value)
    assert_one_line(message, path)
    assert info.value.field == field
    expected_start = f"{path}: {field}: " if field else f"{path}: "
    assert message.startswith(expected_start), message
    assert words in info.value.reason, message


def test_missing_file_and_directory(tmp_path):
    for path, words in ((tmp_path / "nope.yaml", "not found"), (tmp_path, "directory")):
        with pytest.raises(SceneError) as info:
            load_scene(path)
        assert_one_line(str(info.value), path)
        assert words in str(info.value)


def test_not_utf8(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00\x01garbage")
    with pytest.raises(SceneError, match="UTF-8") as info:
        load_scene(path)
    assert_one_line(str(info.value), path)


def test_error_names_the_path_as_given(tmp_path, monkeypatch):
    write(tmp_path, _mutated(_set("servo.gain", -1.0)), "scenes/foo.yaml")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SceneError) as info:
        load_scene("scenes/foo.yaml")
    assert str(info.value) == "scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)"


def test_unknown_key_is_reported_before_the_missing_one_it_hides(tmp_path):
    text = MINIMAL.replace("position_m: [-0.0063", "positon_m: [-0.0063")
    with pytest.raises(SceneError) as info:
        load_scene(write(tmp_path, text))
    assert info.value.field == "desired.pose.positon_m"
    assert "did you mean 'position_m'" in info.value.reason


def test_several_errors_are_counted_on_the_same_line(tmp_path):
    path = write(tmp_path, _mutated(_all(_set("seed", -1), _set("servo.gain", -1.0))))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert_one_line(str(info.value), path)
    assert str(info.value).endswith("[+1 more]")


def test_scene_error_pickles():
    err = SceneError("scenes/foo.yaml", "must be > 0 (got -1.0)", "servo.gain")
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) == "scenes/foo.yaml: servo.gain: must be > 0 (got -1.0)"
    assert (back.path, back.field, back.reason) == (err.path, err.field, err.reason)
    assert str(SceneError("a.yaml", "empty scene file")) == "a.yaml: empty scene file"


# ---------------------------------------------------------------------------------------------
# Loader properties (hypothesis): random mutations of a valid scene


def _full_valid_dict() -> dict:
    """Every field of a valid scene (all optional sections filled), as plain YAML data."""
    data = load_scene(default_scene_path()).model_dump(mode="json")
    data["organ"]["motion"] = {"amplitude_m": [0.0, 0.0, 0.003], "frequency_hz": 0.25, "phase_rad": 0.0}
    data["servo"]["adaptive_gain"] = {"at_zero": 4.0, "at_infinity": 0.4, "slope_at_zero": 30.0}
    data["servo"]["model"]["organ_pose_error"] = {"position_m": [0.01, 0.01, 0.01], "rotation_deg": [30.0, 0, 0]}
    return data


VALID = _full_valid_dict()


def _leaves(node, prefix=()):
    """Locations (tuples of keys/indices) of every scalar leaf and every mapping of the data."""
    if isinstance(node, dict):
        yield prefix, node
        for key, value in node.items():
            yield from _leaves(value, prefix + (key,))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _leaves(value, prefix + (i,))
    else:
        yield prefix, node


LOCATIONS = [loc for loc, _ in _leaves(VALID) if loc]
MAPPINGS = [loc for loc, value in _leaves(VALID) if isinstance(value, dict)]
NUMERIC = [loc for loc, value in _leaves(VALID) if isinstance(value, float | int) and not isinstance(value, bool)]


def _get(data, loc):
    for part in loc:
        data = data[part]
    return data


def _dotted(loc) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def _load_text(text: str) -> tuple[Path, Scene | SceneError]:
    folder = Path(tempfile.mkdtemp(prefix="usvs-scene-"))
    path = folder / "mutated.yaml"
    path.write_text(text, encoding="utf-8")
    try:
        return path, load_scene(path)
    except SceneError as exc:  # anything else fails the test
        return path, exc


WRONG_VALUES = st.sampled_from(["oops", "", True, [1, 2], {"a": 1}, None, [], 1.5, -7, "1.0"])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(["drop", "wrong", "nan", "negative", "zero", "unknown"]),
    loc_index=st.integers(min_value=0, max_value=10**6),
    wrong=WRONG_VALUES,
    key=st.from_regex(r"[a-z][a-z_]{0,12}", fullmatch=True),
    nan=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_mutated_scene_raises_only_scene_error(kind, loc_index, wrong, key, nan):
    data = copy.deepcopy(VALID)
    must_fail = None  # substring the message must contain when the mutation is certainly invalid
    if kind == "unknown":
        loc = MAPPINGS[loc_index % len(MAPPINGS)]
        target = _get(data, loc)
        if key in target:
            return
        target[key] = 1.0
        must_fail = _dotted(loc + (key,))
    else:
        pool = NUMERIC if kind in ("nan", "negative", "zero") else LOCATIONS
        loc = pool[loc_index % len(pool)]
        parent, leaf = _get(data, loc[:-1]), loc[-1]
        if kind == "drop":
            if isinstance(parent, list):
                parent.pop(leaf)
                must_fail = _dotted(loc[:-1])  # a fixed-length vector lost an item
            else:
                del parent[leaf]
        elif kind == "wrong":
            parent[leaf] = wrong
            if isinstance(wrong, str) and isinstance(VALID_VALUE(loc), float | int):
                must_fail = _dotted(loc)
        elif kind == "nan":
            parent[leaf] = nan
            must_fail = _dotted(loc)
        elif kind == "negative":
            parent[leaf] = -abs(parent[leaf]) - 1.0
        else:
            parent[leaf] = 0
    path, result = _load_text(yaml.safe_dump(data, sort_keys=False))
    if isinstance(result, SceneError):
        assert_one_line(str(result), path)
    else:
        assert isinstance(result, Scene)
    if must_fail is not None:
        assert isinstance(result, SceneError), (kind, loc, must_fail)
        assert must_fail in str(result), (str(result), must_fail)


def VALID_VALUE(loc):  # noqa: N802 (reads like a constant lookup)
    return _get(VALID, loc)


@settings(max_examples=60, deadline=None)
@given(text=st.text(max_size=200))
def test_arbitrary_text_raises_only_scene_error(text):
    path, result = _load_text(text)
    if isinstance(result, SceneError):
        assert_one_line(str(result), path, text)


def test_full_valid_dict_is_valid():
    path, result = _load_text(yaml.safe_dump(VALID, sort_keys=False))
    assert isinstance(result, Scene), result
    assert result.organ.motion is not None and result.servo.adaptive_gain is not None


# ---------------------------------------------------------------------------------------------
# Pose


def _rodrigues(rotvec: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(rotvec))
    if theta == 0.0:
        return np.eye(3)
    k = rotvec / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * K @ K


POSITION = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False, allow_infinity=False)
ANGLE = st.floats(min_value=-360.0, max_value=360.0, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(position=st.tuples(POSITION, POSITION, POSITION), rotation=st.tuples(ANGLE, ANGLE, ANGLE))
def test_pose_matrix_is_a_rigid_transform(position, rotation):
    T = Pose(position_m=position, rotation_deg=rotation).matrix()
    assert T.shape == (4, 4)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(T[:3, 3], position)
    rotvec = np.deg2rad(rotation)
    np.testing.assert_allclose(R, _rodrigues(rotvec), atol=1e-9)
    np.testing.assert_allclose(R @ rotvec, rotvec, atol=1e-9 * max(1.0, np.linalg.norm(rotvec)))


def test_pose_looking_down():
    """rotation_deg (−90, 0, 0): probe depth y along −z of the organ, elevation z along +y (docs/scenes.md)."""
    R = Pose(position_m=(0, 0, 0.04), rotation_deg=(-90, 0, 0)).matrix()[:3, :3]
    np.testing.assert_allclose(R[:, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R[:, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(R[:, 2], [0, 1, 0], atol=1e-12)


def test_pose_rotation_defaults_to_zero_and_is_required_position(tmp_path):
    assert Pose(position_m=(1, 2, 3)).rotation_deg == (0.0, 0.0, 0.0)
    with pytest.raises(ValidationError):
        Pose(rotation_deg=(0, 0, 0))


# ---------------------------------------------------------------------------------------------
# Model behaviour


def test_scene_is_frozen():
    scene = load_scene(default_scene_path())
    with pytest.raises(ValidationError):
        scene.seed = 3
    with pytest.raises(ValidationError):
        scene.servo.gain = 2.0
    assert hash(scene) == hash(load_scene(default_scene_path()))


def test_minimal_scene_takes_documented_defaults(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL, "my-scene.v2.yaml"))
    assert scene.name == "my-scene.v2"
    assert scene.duration_s == 30.0 and scene.seed == 0
    assert scene.servo.gain == 1.5 and scene.servo.interaction == "paper" and scene.servo.inverse == "damped"
    assert (scene.rates.image_hz, scene.rates.control_hz, scene.rates.physics_dt_s) == (25, 250, 0.002)
    assert scene.rates.controls_per_image == 10 and scene.rates.physics_steps_per_control == 2
    assert scene.imaging.mode == "geometric" and scene.record.enabled and scene.record.figure
    assert scene.robot.model is None and scene.robot.mjcf_path == DEFAULT_ARM_PATH
    assert scene.probe.calibration_error.matrix() == pytest.approx(np.eye(4))


def test_name_from_stem_is_sanitised_and_explicit_name_wins(tmp_path):
    assert load_scene(write(tmp_path, MINIMAL, "my scene (copy).yaml")).name == "my_scene__copy_"
    assert load_scene(write(tmp_path, "name: other\n" + MINIMAL)).name == "other"


def test_paths_are_relative_to_the_scene_file(tmp_path, monkeypatch):
    mesh_file = tmp_path / "data" / "meshes" / "box.stl"
    mesh_file.parent.mkdir(parents=True)
    trimesh.creation.box((0.02, 0.03, 0.04)).export(mesh_file)
    arm = tmp_path / "data" / "arm.xml"
    arm.write_text("<mujoco/>", encoding="utf-8")
    data = minimal_dict()
    data["organ"] = {"type": "mesh", "file": "meshes/box.stl", "scale": 1.0, "pose": {"position_m": [0.4, 0, 0.2]}}
    data["robot"] = {"model": "arm.xml"}
    data["servo"] = {"interaction": "boundary"}
    path = write(tmp_path / "data", yaml.safe_dump(data), "mesh_scene.yaml")
    monkeypatch.chdir(tmp_path)  # the cwd must not matter
    scene = load_scene(Path("data") / "mesh_scene.yaml")
    assert scene.organ.file == mesh_file and scene.organ.file.is_absolute()
    assert scene.robot.model == arm and scene.robot.mjcf_path == arm
    assert load_scene(path).organ.file == mesh_file


def test_estimated_organ_pose_conventions(tmp_path):
    data = minimal_dict()
    true_bMo = Pose(**data["organ"]["pose"]).matrix()
    scene = load_scene(write(tmp_path, yaml.safe_dump(data)))
    np.testing.assert_allclose(scene.estimated_organ_pose(), true_bMo)
    assert scene.estimated_semi_axes_m == scene.organ.semi_axes_m

    error = {"position_m": [0.01, 0.0, 0.0], "rotation_deg": [0.0, 0.0, 90.0]}
    data["servo"] = {"model": {"organ_pose_error": error, "semi_axes_m": [0.02, 0.02, 0.02]}}
    scene = load_scene(write(tmp_path, yaml.safe_dump(data)))
    np.testing.assert_allclose(scene.estimated_organ_pose(), true_bMo @ Pose(**error).matrix())
    assert scene.estimated_semi_axes_m == (0.02, 0.02, 0.02)

    absolute = {"position_m": [0.5, 0.1, 0.25], "rotation_deg": [10.0, 0.0, 0.0]}
    data["servo"] = {"model": {"organ_pose": absolute}}
    scene = load_scene(write(tmp_path, yaml.safe_dump(data)))
    np.testing.assert_allclose(scene.estimated_organ_pose(), Pose(**absolute).matrix())


def test_organ_motion(tmp_path):
    data = minimal_dict()
    data["organ"]["motion"] = {"amplitude_m": [0.0, 0.0, 0.004], "frequency_hz": 0.5, "phase_rad": 0.0}
    organ = load_scene(write(tmp_path, yaml.safe_dump(data))).organ
    np.testing.assert_allclose(organ.pose_at(0.0), organ.pose.matrix())
    np.testing.assert_allclose(organ.pose_at(0.5)[:3, 3], [0.45, 0.0, 0.204], atol=1e-15)  # quarter period
    np.testing.assert_allclose(organ.pose_at(0.5)[:3, :3], np.eye(3))


def test_field_of_view_follows_the_imaging_mode(tmp_path):
    data = minimal_dict()
    data["probe"] = {"image_width_m": 0.05, "image_depth_m": 0.06}
    assert load_scene(write(tmp_path, yaml.safe_dump(data))).field_of_view_m == (0.05, 0.06)
    data["imaging"] = {"mode": "bmode", "bmode": {"width_px": 400, "depth_px": 100, "pixel_size_m": 0.0003}}
    # a B-mode image wider than the probe's geometric field of view is fine: it defines its own
    assert load_scene(write(tmp_path, yaml.safe_dump(data))).field_of_view_m == pytest.approx((0.12, 0.03))


@pytest.mark.parametrize(
    ("image_hz", "control_hz", "physics_dt_s"),
    [(25, 250, 0.002), (25, 25, 0.04 / 8), (30, 90, 1 / 900), (10, 200, 0.001), (25.0, 100.0, 0.005)],
)
def test_consistent_rates_are_accepted(tmp_path, image_hz, control_hz, physics_dt_s):
    data = minimal_dict()
    data["rates"] = {"image_hz": image_hz, "control_hz": control_hz, "physics_dt_s": physics_dt_s}
    rates = load_scene(write(tmp_path, yaml.safe_dump(data))).rates
    assert rates.controls_per_image * image_hz == pytest.approx(control_hz)
    assert rates.physics_steps_per_control * control_hz * physics_dt_s == pytest.approx(1.0)


def test_yaml_numbers_without_a_dot_and_special_floats(tmp_path):
    text = MINIMAL + "servo:\n  damping: 1e-4\n  gain: 2E+0\n"
    scene = load_scene(write(tmp_path, text))
    assert scene.servo.damping == 1e-4 and scene.servo.gain == 2.0
    with pytest.raises(SceneError, match=r"servo\.gain: must be a finite number \(got nan\)"):
        load_scene(write(tmp_path, MINIMAL + "servo:\n  gain: .nan\n"))
    with pytest.raises(SceneError, match=r"servo\.gain: must be a number \(got '1\.5'\)"):
        load_scene(write(tmp_path, MINIMAL + "servo:\n  gain: '1.5'\n"))


def test_overrides(tmp_path):
    path = write(tmp_path, MINIMAL)
    scene = load_scene(path, overrides={"duration_s": 5.0, "record.enabled": False, "servo.gain": 0.5})
    assert (scene.duration_s, scene.record.enabled, scene.servo.gain) == (5.0, False, 0.5)
    with pytest.raises(SceneError) as info:
        load_scene(path, overrides={"duration_s": -1.0})
    assert str(info.value) == f"{path}: duration_s: must be > 0 (got -1.0)"
    with pytest.raises(SceneError, match="not a mapping"):
        load_scene(path, overrides={"organ.type.x": 1})


def test_bmode_section_is_generated_from_bmode_params():
    """Same names (in order), defaults, descriptions and bounds: `BmodeParams` is the one definition."""
    from usvs.imaging.bmode import BmodeParams

    fields = dataclasses.fields(BmodeParams)
    assert [name for name in scene_module.BMode.model_fields if name != "preset"] == [f.name for f in fields]
    for f in fields:
        info = scene_module.BMode.model_fields[f.name]
        assert info.default == f.default and info.description == f.metadata["description"], f.name
    assert scene_module.BMode().params() == BmodeParams()
    assert BmodeParams(**scene_module.BMode().model_dump(exclude={"preset"})) == BmodeParams()
    bmode = scene_module.BMode(width_px=100, pixel_size_m=0.0003)
    assert bmode.params() == BmodeParams(width_px=100, pixel_size_m=0.0003)
    # every bound of the dataclass is a bound of the scene field, with the scene's one-line message
    for f in fields:
        for key, delta in (("gt", 0.0), ("ge", -1.0), ("lt", 0.0), ("le", 1.0)):
            if key in f.metadata:
                bad = f.metadata[key] + delta
                with pytest.raises(ValueError, match=f.name):
                    BmodeParams(**{f.name: bad})
                with pytest.raises(ValidationError):
                    scene_module.BMode(**{f.name: bad})


def test_bmode_bounds_give_the_scene_messages(tmp_path):
    for key, value, words in (("width_px", 4, "must be >= 8 (got 4)"),
                              ("pixel_size_m", 0.0, "must be >= 1e-06 (got 0.0)"),
                              ("shadow_strength", 1.0, "must be < 1 (got 1.0)"), ("tgc", "yes", "true or false"),
                              ("noise_std", -0.1, "must be >= 0 (got -0.1)"), ("gain_db", math.inf, "finite")):
        path = write(tmp_path, _mutated(_set(f"imaging.bmode.{key}", value)))
        with pytest.raises(SceneError) as info:
            load_scene(path)
        assert info.value.field == f"imaging.bmode.{key}" and words in info.value.reason, str(info.value)


def test_adaptive_gain_matches_servo():
    from usvs.vision.servo import AdaptiveGain

    names = {f.name for f in dataclasses.fields(AdaptiveGain)}
    assert set(scene_module.AdaptiveGain.model_fields) == names


# ---------------------------------------------------------------------------------------------
# Generated documents


def test_committed_json_schema_is_current():
    committed = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    assert committed == json.loads(json.dumps(scene_json_schema())), "run: python -m usvs.scene --write-docs"
    assert SCHEMA_PATH.read_text(encoding="utf-8") == scene_module.schema_text()


def test_schema_describes_the_fields():
    schema = scene_json_schema()
    assert schema["$schema"].startswith("https://json-schema.org/")
    assert set(schema["required"]) == {"organ", "initial", "desired"}
    assert schema["additionalProperties"] is False
    assert all(d.get("additionalProperties") is False for d in schema["$defs"].values() if d.get("type") == "object")
    organ = schema["$defs"]["Organ"]["properties"]
    from usvs.imaging.organs import ORGAN_KINDS

    assert organ["type"]["enum"] == list(ORGAN_KINDS.builtin_names())


def test_schema_enums_are_the_registries_builtin_names():
    from usvs.imaging.organs import ORGAN_KINDS, OrganKind
    from usvs.vision.feature_set import FEATURE_SETS, PaperFeatures

    with FEATURE_SETS.scoped(), ORGAN_KINDS.scoped():
        FEATURE_SETS.register("plugin_features", PaperFeatures)
        ORGAN_KINDS.register("plugin_organ", OrganKind(build=lambda organ: trimesh.creation.icosphere(), convex=True))
        schema = scene_json_schema()
        table = scene_reference_table()
    assert schema["$defs"]["Servo"]["properties"]["features"]["enum"] == ["paper", "paper_chi"]
    assert schema["$defs"]["Servo"]["properties"]["interaction"]["enum"] == ["paper", "boundary", "estimated"]
    assert schema["$defs"]["Servo"]["properties"]["law"]["enum"] == ["pseudo_inverse"]
    assert schema["$defs"]["Imaging"]["properties"]["mode"]["enum"] == ["geometric", "bmode"]
    assert schema["$defs"]["Organ"]["properties"]["type"]["enum"] == list(ORGAN_KINDS.builtin_names())
    assert "plugin" not in json.dumps(schema) and "plugin" not in table
    assert schema == scene_json_schema()


def _dotted_fields(model, prefix=""):
    for name, info in model.model_fields.items():
        yield prefix + name
        inner, _ = unwrap(info.annotation)
        if is_model(inner) and inner is not Pose:
            yield from _dotted_fields(inner, prefix + name + ".")


def test_docs_field_table_is_current_and_complete():
    text = DOCS_PATH.read_text(encoding="utf-8")
    assert docs_with_table(text) == text, "run: python -m usvs.scene --write-docs"
    assert scene_reference_table() in text
    for dotted in list(_dotted_fields(Scene)) + list(Pose.model_fields):
        assert f"| `{dotted}` |" in text, dotted


def test_docs_example_is_a_valid_scene(tmp_path):
    text = DOCS_PATH.read_text(encoding="utf-8")
    example = re.search(r"## Example\n\n```yaml\n(.*?)```", text, re.S).group(1)
    mesh_file = tmp_path / "models" / "liver_phantom.stl"
    mesh_file.parent.mkdir()
    trimesh.creation.icosphere(subdivisions=1, radius=30.0).export(mesh_file)
    scene = load_scene(write(tmp_path / "scenes", example, "liver.yaml"))
    assert scene.name == "liver_phantom" and scene.organ.file == mesh_file


def test_cli(tmp_path, capsys):
    assert scene_module.main([str(p) for p in SHIPPED]) == 0
    bad = write(tmp_path, _mutated(_set("servo.gain", -1.0)), "bad.yaml")
    capsys.readouterr()
    assert scene_module.main([str(bad)]) == 2
    assert capsys.readouterr().err == f"{bad}: servo.gain: must be > 0 (got -1.0)\n"
    assert scene_module.main(["--schema"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(scene_json_schema()))


# ---------------------------------------------------------------------------------------------
# Registries, robot fields, shipped scenes by name


class _CentroidArea:
    """A plugin feature set (only what the scene validator reads: no paper model)."""

    has_paper_model = False


def test_a_plugin_feature_set_is_accepted_while_registered(tmp_path):
    from usvs.vision.feature_set import FEATURE_SETS

    path = write(tmp_path, _mutated(_set("servo", {"features": "centroid_area", "interaction": "boundary"})))
    with FEATURE_SETS.scoped():
        FEATURE_SETS.register("centroid_area", _CentroidArea)
        assert load_scene(path).servo.features == "centroid_area"
        paper = write(tmp_path, _mutated(_set("servo.features", "centroid_area")), "paper.yaml")
        with pytest.raises(SceneError) as info:
            load_scene(paper)  # the paper interaction model needs a feature set with a paper model
        assert info.value.field == "servo.features" and "has no paper model" in info.value.reason
        assert "servo.features with one ('paper')" in info.value.reason
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert info.value.field == "servo.features"
    assert info.value.reason == "must be one of 'paper', 'paper_chi' (got 'centroid_area')"


def test_a_plugin_organ_kind_is_accepted_while_registered(tmp_path):
    from usvs.imaging.organs import ORGAN_KINDS, OrganKind, build_organ_mesh

    cube = OrganKind(build=lambda organ: trimesh.creation.box((0.02, 0.02, 0.02)), convex=True,
                     requires=("semi_axes_m",))
    organ = {"type": "cube", "semi_axes_m": [0.01, 0.01, 0.01], "pose": {"position_m": [0.45, 0.0, 0.2]}}
    path = write(tmp_path, _mutated(_all(_set("organ", organ), _set("servo.model.semi_axes_m", [0.01] * 3))))
    with ORGAN_KINDS.scoped():
        ORGAN_KINDS.register("cube", cube)
        scene = load_scene(path)
        assert scene.organ.type == "cube" and len(build_organ_mesh(scene.organ).faces) == 12
        # its fields are checked from its registration, with the built-in kinds' messages
        for mutate, field, words in (
            (_drop("organ.semi_axes_m"), "organ.semi_axes_m", "required for type 'cube'"),
            (_set("organ.resolution_m", 0.001), "organ.resolution_m", "must be null for type 'cube'"),
            (_set("organ.scale", 2.0), "organ.scale", "only for type 'mesh' (must be 1.0 for type 'cube')"),
        ):
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
            mutate(data)
            with pytest.raises(SceneError) as info:
                load_scene(write(tmp_path, yaml.safe_dump(data), "cube_bad.yaml"))
            assert info.value.field == field and words in info.value.reason, str(info.value)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert info.value.field == "organ.type" and "(got 'cube')" in info.value.reason


def test_scene_error_is_a_usvs_error():
    from usvs.errors import UsvsError

    assert issubclass(SceneError, UsvsError) and issubclass(SceneError, ValueError)


def test_robot_section_gives_the_arm_config(tmp_path):
    from usvs.sim.world import ArmConfig

    assert scene_module.Robot().arm_config() == ArmConfig()
    robot = {"joints": ["a", "b", "c", "d", "e", "f"], "flange_site": "tool0", "probe_site": "us_probe",
             "home_keyframe": None, "probe_offset": {"position_m": [0.0, 0.0, 0.15], "rotation_deg": [90, 0, 0]}}
    config = load_scene(write(tmp_path, _mutated(_set("robot", robot)))).robot.arm_config()
    assert config.joint_names == ("a", "b", "c", "d", "e", "f") and config.home_keyframe is None
    assert (config.flange_site, config.probe_site, config.model_path) == ("tool0", "us_probe", DEFAULT_ARM_PATH)
    np.testing.assert_allclose(config.probe_offset, Pose(**robot["probe_offset"]).matrix())


def test_shipped_scene_by_name(tmp_path, monkeypatch, capsys):
    assert load_scene("egg_bmode") == load_scene(SCENES_DIR / "egg_bmode.yaml")
    short = load_scene("tiny/bmode_short", {"duration_s": 1.0})
    assert short.name == "bmode_short" and short.duration_s == 1.0
    assert load_scene("egg_bmode.yaml").name == "egg_bmode"
    with pytest.raises(SceneError) as info:
        load_scene("no_such_scene")
    assert str(info.value) == "no_such_scene: scene file not found"
    # an existing file wins over the shipped scene of the same name
    monkeypatch.chdir(tmp_path)
    write(tmp_path, "name: mine\n" + MINIMAL, "egg_bmode")
    assert load_scene("egg_bmode").name == "mine"
    monkeypatch.chdir(SCENES_DIR.parent)
    assert scene_module.main(["ellipsoid_exact", "tiny/ellipsoid_short"]) == 0
    assert "ellipsoid_exact: ok" in capsys.readouterr().out


def test_docs_live_in_the_checkout():
    assert DOCS_PATH.is_file() and SCHEMA_PATH.is_file()
    assert DOCS_PATH.parent.parent == Path(usvs.__file__).resolve().parent.parent


def test_registries_do_not_import_the_scene_package():
    """The scene validates against the registries; their modules must not need `usvs.scene` to import."""
    import subprocess
    import sys

    modules = ["usvs.imaging.organs", "usvs.vision.feature_set", "usvs.vision.interaction_model", "usvs.vision.servo",
               "usvs.imaging.sensors"]
    code = (f"import sys\nfor m in {modules!r}: __import__(m)\n"
            "print(sorted(m for m in sys.modules if m.startswith('usvs.scene')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# ---------------------------------------------------------------------------------------------
# Format version, budgets, YAML 1.2 scalars


def test_version_absent_is_one_and_every_shipped_scene_says_so(tmp_path):
    assert "version" not in minimal_dict()
    assert load_scene(write(tmp_path, yaml.safe_dump(minimal_dict()))).version == 1
    for path in sorted(SCENES_DIR.rglob("*.yaml")):
        assert yaml.safe_load(path.read_text())["version"] == 1, path


def test_an_older_version_is_migrated_when_a_migration_exists(tmp_path, monkeypatch):
    from usvs.scene import versions

    def rename_gain(data: dict) -> dict:  # a hypothetical version 0 that called servo.gain "lambda"
        servo = dict(data.pop("servo", {}))
        servo["gain"] = servo.pop("lambda")
        return {**data, "servo": servo}

    data = {**minimal_dict(), "version": 0, "servo": {"lambda": 0.7}}
    path = write(tmp_path, yaml.safe_dump(data))
    with pytest.raises(SceneError, match="version: scene format version 0 is not supported"):
        load_scene(path)
    monkeypatch.setitem(versions.MIGRATIONS, 0, rename_gain)
    scene = load_scene(path)
    assert scene.version == 1 and scene.servo.gain == 0.7


def test_a_budget_refuses_and_the_limits_section_raises_it(tmp_path):
    data = minimal_dict()
    data["organ"]["resolution_m"] = 1e-4  # f = ceil(1.05 * 0.04 / 1e-4) = 420: 20 f² = 3 528 000 faces
    path = write(tmp_path, yaml.safe_dump(data))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert info.value.field == "organ.resolution_m"
    assert info.value.reason.startswith("3.53e+06 mesh faces exceed the budget of 2e+06 (limits.mesh_faces)")
    data["limits"] = {"mesh_faces": 4_000_000}
    assert load_scene(write(tmp_path, yaml.safe_dump(data))).limits.mesh_faces == 4_000_000


def test_overrides_with_yaml11_values_are_refused_with_their_field(tmp_path):
    path = write(tmp_path, yaml.safe_dump(minimal_dict()))
    with pytest.raises(SceneError) as info:
        load_scene(path, {"servo.gain": parse_yaml_value("1:30")})
    assert info.value.field == "servo.gain" and "YAML 1.1 reads it as 90" in info.value.reason
    with pytest.raises(SceneError, match=r"servo.gain: must be a number \(got '1:30'\)"):
        load_scene(path, {"servo.gain": parse_yaml_value("'1:30'")})  # quoted: text, refused as text


@pytest.mark.parametrize(("text", "value"), [("1e-6", 1e-6), ("-0.5", -0.5), ("25", 25), (".5", 0.5),
                                             ("true", True), ("FALSE", False), ("null", None), ("'yes'", "yes")])
def test_yaml12_scalars_read_as_written(text, value):
    assert parse_yaml_value(text) == value and type(parse_yaml_value(text)) is type(value)


def test_singularity_thresholds_must_be_ordered(tmp_path):
    path = SCENES_DIR / "tiny" / "ellipsoid_short.yaml"
    scene = load_scene(path, {"robot.singularity.slow_down": 10.0, "robot.singularity.hard_stop": 30.0})
    assert (scene.robot.singularity.slow_down, scene.robot.singularity.hard_stop) == (10.0, 30.0)
    with pytest.raises(SceneError) as info:
        load_scene(path, {"robot.singularity.hard_stop": 15.0})
    assert info.value.field == "robot.singularity.hard_stop" and "must be > slow_down (20)" in info.value.reason
