"""Tests for usvs.output.record: a real MuJoCo model, a recording written to disk and read back with
Rerun's chunk reader (`rr.chunk.RrdReader`), checked against MuJoCo's own kinematics and the
synthetic frames that were logged."""

from __future__ import annotations

import dataclasses
import itertools
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
import rerun.blueprint as rrb
import trimesh
from scipy.spatial.transform import Rotation

from usvs.geometry import make_pose
from usvs.output import record as record_module
from usvs.output.columns import ColumnBuffer, closed_contour_strips, mat3x3_arrow
from usvs.output.interrupts import interrupt
from usvs.output.record import (
    CLOSE_UP_MARGIN,
    CONDITION,
    ENTITY_PATHS,
    ERROR_ENTITIES,
    ERROR_NORM,
    FOV_Y_DEG,
    IMAGE,
    IMAGE_BMODE,
    IMAGE_CENTROID,
    IMAGE_CONTOUR,
    IMAGE_CONTOUR_STAR,
    IMAGE_SEND_BYTES,
    INTERACTION_ERROR,
    JOINTS,
    MM,
    ORGAN,
    ORGAN_MESH,
    PROBE,
    PROBE_CONTOUR,
    PROBE_PATH,
    PROBE_PLANE,
    PROBE_STAR_CONTOUR,
    ROBOT,
    TIMELINE,
    TWIST_CMD_ANGULAR,
    TWIST_CMD_LINEAR,
    TWIST_MEAS_ANGULAR,
    TWIST_MEAS_LINEAR,
    Recorder,
    RecordError,
    bmode_image_transform,
    bmode_pixel_to_plane,
    close_up,
    close_up_points,
    error_entity,
    error_series,
    eye_direction,
    fit_distance,
    geom_trimesh,
    make_blueprint,
    visual_geoms,
)
from usvs.output.report import RunLabel
from usvs.sim.trace import FrameRecord
from usvs.vision.feature_set import PaperChiFeatures, PaperFeatures

ARM_XML = """
<mujoco>
  <compiler angle="radian"/>
  <asset>
    <mesh name="tet" vertex="0 0 0  0.03 0 0  0 0.03 0  0 0 0.03"/>
    <material name="blue" rgba="0.1 0.2 0.9 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0.5 0.4 0.01" rgba="0.8 0.8 0.8 1"/>
    <body name="stand" pos="0.3 0 0.05">
      <geom name="stand_box" type="box" size="0.04 0.03 0.05" rgba="0.5 0.5 0.5 1"/>
    </body>
    <body name="base" pos="0 0 0.1">
      <joint name="j1" type="hinge" axis="0 0 1"/>
      <geom name="base_box" type="box" size="0.05 0.04 0.03" pos="0 0 0.02" material="blue"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="j2" type="hinge" axis="0 1 0"/>
        <geom name="link1_capsule" type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/>
        <geom name="link1_collision" type="box" size="0.1 0.1 0.1" group="3"/>
        <body name="link2" pos="0.2 0 0">
          <joint name="j3" type="hinge" axis="0 1 0"/>
          <geom name="link2_cylinder" type="cylinder" size="0.015 0.05" pos="0.05 0 0" euler="0 1.2 0.3"/>
          <geom name="link2_ellipsoid" type="ellipsoid" size="0.01 0.02 0.03" pos="0.1 0 0"/>
          <body name="probe" pos="0.12 0 0">
            <joint name="j4" type="hinge" axis="1 0 0"/>
            <geom name="probe_sphere" type="sphere" size="0.01"/>
            <geom name="probe_tet" type="mesh" mesh="tet" pos="0.01 0 0" euler="0.2 0 0.4"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

WIDTH, DEPTH = 0.04, 0.06
H, W = 24, 32
PIXEL = WIDTH / W
N_FRAMES = 30
LOST = {12, 13}
WITH_IMAGE = {0, 5, 10, 20}
S_OFFSET = make_pose(translation=(0.0, 0.0, -0.01))  # probe frame in the probe body


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(ARM_XML)


def ellipse(center, a, b, angle, n=64) -> np.ndarray:
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    p = np.c_[a * np.cos(th), b * np.sin(th)]
    c, s = np.cos(angle), np.sin(angle)
    return p @ np.array([[c, s], [-s, c]]) + np.asarray(center)


def make_frames(model: mujoco.MjModel):
    """Synthetic run: joints move, the probe follows the 'probe' body, an ellipse contour moves."""
    data = mujoco.MjData(model)
    probe = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "probe")
    rng = np.random.default_rng(1)
    frames, states = [], []
    for i in range(N_FRAMES):
        t = 0.04 * i
        data.qpos[:] = 0.5 * np.sin(0.7 * t + np.arange(model.nq))
        mujoco.mj_kinematics(model, data)
        wMs = make_pose(data.xmat[probe].reshape(3, 3), data.xpos[probe]) @ S_OFFSET
        lost = i in LOST
        contour = None if lost else ellipse((0.002 * np.sin(t), 0.03 + 0.001 * i), 0.01, 0.005, 0.1 * t)
        error = np.full(5, np.nan) if lost else np.array([1e-3, -2e-3, 0.05, 3e-4, 2e-5]) * np.exp(-t)
        frames.append(FrameRecord(
            index=i, t=t, wMs=wMs, wMo=make_pose(translation=(0.2, 0.0, 0.05 + (0.01 if i >= 15 else 0.0))),
            q=data.qpos.copy(), contour=contour,
            s=np.full(5, np.nan) if lost else np.array([contour.mean(0)[0], contour.mean(0)[1], 0.1, 0.01, 1.5e-4]),
            error=error, error_norm=np.nan if lost else float(np.linalg.norm(error) * 1e3),
            twist=np.array([1e-3, 2e-3, -1e-3, 0.01, -0.02, 0.03]) * (1 + i),
            measured_twist=np.array([1e-3, 2e-3, -1e-3, 0.01, -0.02, 0.03]) * (1 + i) * 0.9,
            condition=np.nan if lost else 10.0 + i,
            image=rng.integers(0, 255, (H, W), dtype=np.uint8) if i in WITH_IMAGE else None,
        ))
        states.append((data.xpos.copy(), data.xquat.copy(), data.xmat.copy()))
    return frames, states


def make_recorder(model, path: Path, **kwargs) -> Recorder:
    """The synthetic run's recorder at `path` (kwargs override its arguments)."""
    contour_star = ellipse((0.0, 0.035), 0.012, 0.006, 0.3)
    arguments = dict(model=model, organ_mesh=trimesh.creation.icosphere(1, 0.02), image_width_m=WIDTH,
                     image_depth_m=DEPTH, contour_star=contour_star, s_star=np.array([0, 0.035, 0.3, 0.012, 2e-4]),
                     scene_name="test_scene", bmode_image_size=(H, W, PIXEL), wMs_star=np.eye(4))
    return Recorder(path, **(arguments | kwargs))


def log_frames(rec: Recorder, model, frames, states) -> None:
    data = mujoco.MjData(model)
    for frame, (xpos, xquat, _) in zip(frames, states, strict=True):
        data.xpos[:] = xpos
        data.xquat[:] = xquat
        rec.log_frame(frame, data)


def write_recording(model, path: Path, frames, states, **kwargs) -> None:
    with make_recorder(model, path, **kwargs) as rec:
        log_frames(rec, model, frames, states)


def read_back(path: Path):
    """{entity: {component: [(time_ns | None, batch), ...]}} from the recording, time-sorted.

    Each batch is the row's list of instances (one instance for a pose, k for k scalars).
    """
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in rr.chunk.RrdReader(path).stream():
        rb = chunk.to_record_batch()
        names = rb.schema.names
        times = rb.column(TIMELINE).cast(pa.int64()).to_pylist() if TIMELINE in names else [None] * rb.num_rows
        for name in names:
            if name.startswith("rerun.") or name in (TIMELINE, "log_time", "log_tick"):
                continue
            for t, v in zip(times, rb.column(name).to_pylist(), strict=True):
                out[chunk.entity_path.lstrip("/")][name].append((t, v))
    for comps in out.values():
        for rows in comps.values():
            rows.sort(key=lambda r: -1 if r[0] is None else r[0])
    return out


@pytest.fixture(scope="module")
def recording(model, tmp_path_factory):
    frames, states = make_frames(model)
    path = tmp_path_factory.mktemp("rec") / "recording.rrd"
    write_recording(model, path, frames, states, flush_every=7)
    return path, frames, states, read_back(path)


def test_bmode_pixel_mapping_is_centred_and_matches_the_image_transform():
    x, y = bmode_pixel_to_plane(np.array([0, (W - 1) / 2, W - 1]), np.array([0, 0, H - 1]), W, PIXEL)
    np.testing.assert_allclose(x, [-(W - 1) / 2 * PIXEL, 0.0, (W - 1) / 2 * PIXEL])
    np.testing.assert_allclose(y, [PIXEL / 2, PIXEL / 2, (H - 0.5) * PIXEL])
    # Rerun draws pixel (u, v) over [u, u + 1]: its centre u + 0.5 must land on the mapping (mm).
    translation, scale = bmode_image_transform(W, PIXEL)
    u, v = np.arange(W), np.arange(H)
    np.testing.assert_allclose(translation[0] + scale * (u + 0.5), bmode_pixel_to_plane(u, 0, W, PIXEL)[0] * 1e3)
    np.testing.assert_allclose(translation[1] + scale * (v + 0.5), bmode_pixel_to_plane(0, v, W, PIXEL)[1] * 1e3)
    # The image spans the whole image plane laterally: x ∈ [−w/2, w/2].
    np.testing.assert_allclose([translation[0], translation[0] + scale * W], [-WIDTH / 2 * 1e3, WIDTH / 2 * 1e3])


def test_geom_meshes_match_mujoco_geom_frames(model):
    """Each geom mesh (baked in its body frame) mapped by the body pose, then into MuJoCo's own
    geom frame (geom_xpos, geom_xmat), must be the primitive of size geom_size."""
    data = mujoco.MjData(model)
    data.qpos[:] = [0.3, -0.4, 0.5, 0.6]
    mujoco.mj_kinematics(model, data)
    G = mujoco.mjtGeom
    geoms = visual_geoms(model)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "link1_collision") not in geoms
    assert len(geoms) == model.ngeom - 1
    for g in geoms:
        mesh = geom_trimesh(model, g)
        b = model.geom_bodyid[g]
        world = mesh.vertices @ data.xmat[b].reshape(3, 3).T + data.xpos[b]
        local = (world - data.geom_xpos[g]) @ data.geom_xmat[g].reshape(3, 3)
        size = model.geom_size[g]
        gtype = int(model.geom_type[g])
        if gtype == G.mjGEOM_BOX:
            np.testing.assert_allclose(np.abs(local), np.broadcast_to(size, local.shape), atol=1e-9)
        elif gtype == G.mjGEOM_PLANE:
            np.testing.assert_allclose(np.abs(local[:, :2]), np.broadcast_to(size[:2], (len(local), 2)), atol=1e-9)
            np.testing.assert_allclose(local[:, 2], 0.0, atol=1e-9)
        elif gtype in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID):
            semi_axes = size if gtype == G.mjGEOM_ELLIPSOID else size[0]
            np.testing.assert_allclose(np.linalg.norm(local / semi_axes, axis=1), 1.0, atol=1e-9)
        elif gtype == G.mjGEOM_CAPSULE:  # distance to the axis segment z ∈ [−h, h] is the radius
            z = np.clip(local[:, 2], -size[1], size[1])
            d = np.linalg.norm(local - np.c_[np.zeros((len(z), 2)), z], axis=1)
            np.testing.assert_allclose(d, size[0], atol=1e-9)
        elif gtype == G.mjGEOM_CYLINDER:
            r = np.linalg.norm(local[:, :2], axis=1)
            on_side = np.isclose(r, size[0], atol=1e-9)
            on_cap = np.isclose(np.abs(local[:, 2]), size[1], atol=1e-9)
            assert np.all(on_side | on_cap) and np.all(r <= size[0] + 1e-9)
            np.testing.assert_allclose(np.abs(local[:, 2]).max(), size[1], atol=1e-9)
        elif gtype == G.mjGEOM_MESH:
            m = model.geom_dataid[g]
            ref = model.mesh_vert[model.mesh_vertadr[m]: model.mesh_vertadr[m] + model.mesh_vertnum[m]]
            np.testing.assert_allclose(local, ref, atol=1e-6)
        else:
            pytest.fail(f"unexpected geom type {gtype}")


def test_recording_has_the_entities_and_a_blueprint(recording, model):
    path, _, _, got = recording
    reader = rr.chunk.RrdReader(path)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1
    assert len(reader.store()) > 0  # the footer/manifest is there: the file was closed properly
    for entity in (ORGAN, ORGAN_MESH, PROBE, PROBE_PLANE, PROBE_CONTOUR, PROBE_STAR_CONTOUR, PROBE_PATH,
                   IMAGE_BMODE, IMAGE_CONTOUR, IMAGE_CONTOUR_STAR, IMAGE_CENTROID, *ERROR_ENTITIES, ERROR_NORM,
                   TWIST_CMD_LINEAR, TWIST_CMD_ANGULAR, TWIST_MEAS_LINEAR, TWIST_MEAS_ANGULAR, JOINTS, CONDITION):
        assert entity in got, entity
    geom_entities = {e for e, comps in got.items() if e.startswith(ROBOT) and "Mesh3D:vertex_positions" in comps}
    assert geom_entities == {f"{ROBOT}/{b}/{g}" for b, g in [
        ("world", "floor"), ("stand", "stand_box"), ("base", "base_box"), ("link1", "link1_capsule"),
        ("link2", "link2_cylinder"), ("link2", "link2_ellipsoid"), ("probe", "probe_sphere"), ("probe", "probe_tet")]}
    # The material colour wins over the geom rgba, as MuJoCo renders it.
    (_, rgba), = got[f"{ROBOT}/base/base_box"]["Mesh3D:albedo_factor"]
    logged = np.array([(rgba[0] >> shift) & 0xFF for shift in (24, 16, 8, 0)])  # packed RGBA32
    material = model.mat_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "blue")]
    np.testing.assert_allclose(logged / 255.0, material, atol=0.5 / 255 + 1e-6)


def test_time_series_have_one_row_per_frame_on_sim_time(recording):
    _, frames, _, got = recording
    t_all = [round(f.t * 1e9) for f in frames]
    t_found = [round(f.t * 1e9) for f in frames if f.index not in LOST]
    for entity in (TWIST_CMD_LINEAR, TWIST_CMD_ANGULAR, TWIST_MEAS_LINEAR, TWIST_MEAS_ANGULAR, JOINTS, PROBE):
        comp = "Transform3D:translation" if entity == PROBE else "Scalars:scalars"
        assert [t for t, _ in got[entity][comp]] == t_all, entity
    for entity in (*ERROR_ENTITIES, ERROR_NORM, CONDITION):  # lost frames (NaN) are gaps
        assert [t for t, _ in got[entity]["Scalars:scalars"]] == t_found, entity
    factors = [1e3, 1e3, 180 / np.pi, 1e3, 1e6]
    by_t = {round(f.t * 1e9): f for f in frames}
    for k, entity in enumerate(ERROR_ENTITIES):
        for t, v in got[entity]["Scalars:scalars"]:
            np.testing.assert_allclose(v, [by_t[t].error[k] * factors[k]], rtol=1e-12)
    for t, v in got[TWIST_CMD_ANGULAR]["Scalars:scalars"]:
        np.testing.assert_allclose(v, np.rad2deg(by_t[t].twist[3:]), rtol=1e-12)
    for t, v in got[TWIST_MEAS_LINEAR]["Scalars:scalars"]:
        np.testing.assert_allclose(v, by_t[t].measured_twist[:3] * 1e3, rtol=1e-12)
    for t, v in got[JOINTS]["Scalars:scalars"]:
        np.testing.assert_allclose(v, np.rad2deg(by_t[t].q), rtol=1e-12)
    (_, names), = got[JOINTS]["SeriesLines:names"]
    assert names == ["j1", "j2", "j3", "j4"]


def test_body_and_probe_poses_match_mujoco(recording, model):
    """Rerun quaternions (xyzw) of the moving bodies give MuJoCo's xmat; fixed bodies are static."""
    _, frames, states, got = recording
    for b in range(1, model.nbody):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        rows = got[f"{ROBOT}/{name}"]
        if name == "stand":
            (t, trans), = rows["Transform3D:translation"]
            assert t is None
            np.testing.assert_allclose(trans[0], [0.3, 0.0, 0.05], atol=1e-12)
            continue
        assert len(rows["Transform3D:quaternion"]) == N_FRAMES
        for k, ((_, quat), (_, trans)) in enumerate(zip(rows["Transform3D:quaternion"],
                                                        rows["Transform3D:translation"], strict=True)):
            xpos, _, xmat = states[k]
            np.testing.assert_allclose(Rotation.from_quat(quat[0]).as_matrix(), xmat[b].reshape(3, 3), atol=1e-6)
            np.testing.assert_allclose(trans[0], xpos[b], atol=1e-6)
    for k, (_, flat_columns) in enumerate(got[PROBE]["Transform3D:mat3x3"]):
        np.testing.assert_allclose(np.reshape(flat_columns[0], (3, 3), order="F"), frames[k].wMs[:3, :3], atol=1e-6)
    # The organ moved once: two poses logged.
    organ_z = [trans[0][2] for _, trans in got[ORGAN]["Transform3D:translation"]]
    np.testing.assert_allclose(organ_z, [0.05, 0.06], atol=1e-7)


def test_contours_images_and_path(recording):
    _, frames, _, got = recording
    strips2 = got[IMAGE_CONTOUR]["LineStrips2D:strips"]
    strips3 = got[PROBE_CONTOUR]["LineStrips3D:strips"]
    assert len(strips2) == len(strips3) == N_FRAMES
    for f, (_, s2), (_, s3) in zip(frames, strips2, strips3, strict=True):
        if f.index in LOST:
            assert s2 == [] and s3 == []
            continue
        closed = np.vstack([f.contour, f.contour[:1]])
        np.testing.assert_allclose(np.asarray(s2[0]), closed * 1e3, rtol=1e-5, atol=1e-5)  # mm
        np.testing.assert_allclose(np.asarray(s3[0]), np.c_[closed, np.zeros(len(closed))], atol=1e-7)  # {s}, m
    assert [t for t, _ in got[IMAGE_BMODE]["Image:buffer"]] == [round(frames[i].t * 1e9) for i in sorted(WITH_IMAGE)]
    _, buffer = got[IMAGE_BMODE]["Image:buffer"][0]
    np.testing.assert_array_equal(np.asarray(buffer, np.uint8).reshape(H, W), frames[0].image)
    # The last path strip runs through the probe origins (decimated at 0.5 mm).
    _, path = got[PROBE_PATH]["LineStrips3D:strips"][-1]
    path = np.asarray(path[0])
    np.testing.assert_allclose(path[0], frames[0].wMs[:3, 3], atol=1e-6)
    origins = np.array([f.wMs[:3, 3] for f in frames])
    assert np.all(np.min(np.linalg.norm(origins[:, None] - path[None], axis=2), axis=1) < 5e-4 + 1e-6)


def test_closed_recorder_refuses_frames_and_bad_arguments_raise(model, tmp_path):
    frames, states = make_frames(model)
    path = tmp_path / "r.rrd"
    write_recording(model, path, frames[:2], states[:2])
    rec = Recorder(tmp_path / "s.rrd", model=model, organ_mesh=trimesh.creation.icosphere(1, 0.02),
                   image_width_m=WIDTH, image_depth_m=DEPTH, contour_star=ellipse((0, 0.03), 0.01, 0.005, 0),
                   s_star=np.zeros(5), scene_name="x")
    rec.close()
    rec.close()  # idempotent
    with pytest.raises(RecordError, match="closed"):
        rec.log_frame(frames[0], mujoco.MjData(model))
    with pytest.raises(RecordError, match="contour_star"):
        Recorder(tmp_path / "t.rrd", model=model, organ_mesh=trimesh.creation.icosphere(1, 0.02),
                 image_width_m=WIDTH, image_depth_m=DEPTH, contour_star=np.zeros((2, 2)), s_star=np.zeros(5),
                 scene_name="x")
    # Without flush_every boundaries inside the run, close() still writes every frame.
    assert len(read_back(path)[JOINTS]["Scalars:scalars"]) == 2


# ----------------------------------------------------------------------------- blueprint and close-up


def blueprint_views(part) -> list:
    """The views (leaves) of a blueprint or container, depth first."""
    if isinstance(part, rrb.Blueprint):
        return blueprint_views(part.root_container)
    if hasattr(part, "class_identifier"):
        return [part]
    return [view for child in part.contents for view in blueprint_views(child)]


def view_contents(view) -> list[str]:
    return [view.contents] if isinstance(view.contents, str) else list(view.contents)


def shown_entities(bp: rrb.Blueprint) -> set[str]:
    """Entity paths (without the leading /) the time-series panels show."""
    return {c.lstrip("/") for v in blueprint_views(bp) if v.class_identifier == "TimeSeries" for c in view_contents(v)}


LABEL = RunLabel("egg", "estimated", "paper_chi", "bmode", (("servo.gain", 2.0), ("seed", 3)))


@pytest.mark.parametrize("features", [PaperFeatures(), PaperChiFeatures()])
def test_blueprint_error_panels_follow_the_feature_set(features):
    bp = make_blueprint(WIDTH, DEPTH, features)
    shown = shown_entities(bp)
    assert {entity for entity, *_ in error_series(features)} <= shown
    chi = error_entity("chi", "")
    assert (chi in shown) == ("chi" in features.names)
    assert len(features.names) == (6 if chi in shown else 5)


def test_blueprint_shows_the_interaction_error_only_when_the_run_computes_it():
    assert INTERACTION_ERROR in shown_entities(make_blueprint(WIDTH, DEPTH, interaction_error=True))
    without = make_blueprint(WIDTH, DEPTH, interaction_error=False)
    assert INTERACTION_ERROR not in shown_entities(without)
    assert {ERROR_NORM, CONDITION, JOINTS, TWIST_CMD_LINEAR, TWIST_MEAS_ANGULAR} <= shown_entities(without)


@pytest.mark.parametrize("bmode", [False, True])
def test_blueprint_image_view_hides_the_bmode_entity_in_geometric_mode(bmode):
    views = blueprint_views(make_blueprint(WIDTH, DEPTH, bmode=bmode))
    (image_view,) = [v for v in views if v.class_identifier == "2D"]
    assert image_view.origin == IMAGE
    assert (f"- /{IMAGE_BMODE}" in view_contents(image_view)) == (not bmode)
    assert ("B-mode" in image_view.name) == bmode


def test_blueprint_titles_name_the_model_features_and_imaging_and_the_eye_is_set():
    eye = close_up(np.array([[-0.01, -0.02, -0.03], [0.01, 0.02, 0.03]]), make_pose(translation=(0.4, 0, 0.2)),
                   make_pose(translation=(0.4, 0, 0.25)) @ make_pose(Rotation.from_euler("x", 90, degrees=True)
                                                                     .as_matrix()), WIDTH, DEPTH)
    views = blueprint_views(make_blueprint(WIDTH, DEPTH, PaperChiFeatures(), label=LABEL, bmode=True, eye=eye))
    close, overview = [v for v in views if v.class_identifier == "3D"]
    for word in ("estimated", "paper_chi", "bmode"):
        assert word in close.name
    assert "arm" in overview.name.lower() and "EyeControls3D" not in overview.properties
    controls = close.properties["EyeControls3D"]
    np.testing.assert_allclose(controls.position.as_arrow_array().to_pylist()[0], eye.eye, atol=1e-6)
    np.testing.assert_allclose(controls.look_target.as_arrow_array().to_pylist()[0], eye.target, atol=1e-6)
    names = {v.name for v in views}
    assert "cond(L^ estimated)" in names and "L^ estimated error vs exact L" in names


def probe_pose(rng: np.random.Generator, organ_centre: np.ndarray) -> np.ndarray:
    """A probe above the organ looking roughly down (depth y_s ≈ −z), randomly turned and tilted."""
    R = Rotation.from_euler("zyx", rng.uniform([-np.pi, -0.4, -0.4], [np.pi, 0.4, 0.4])).as_matrix()
    down = R @ Rotation.from_euler("x", 90, degrees=True).as_matrix()  # y_s = −z before R
    return make_pose(down, organ_centre + rng.uniform([-0.01, -0.01, 0.04], [0.01, 0.01, 0.06]))


def test_close_up_aims_at_the_organ_centre_and_frames_organ_plane_and_probe_tightly():
    rng = np.random.default_rng(7)
    for _ in range(20):
        bounds = np.sort(rng.uniform(-0.04, 0.04, (2, 3)), axis=0)
        wMo = make_pose(Rotation.random(random_state=rng).as_matrix(), rng.uniform([0.3, -0.2, 0.1], [0.6, 0.2, 0.3]))
        centre = wMo[:3, :3] @ bounds.mean(0) + wMo[:3, 3]
        wMs = probe_pose(rng, centre)
        eye = close_up(bounds, wMo, wMs, WIDTH, DEPTH, base_w=np.zeros(3))
        np.testing.assert_allclose(eye.target, centre, atol=1e-12)
        points = close_up_points(bounds, wMo, wMs, WIDTH, DEPTH)
        # The 8 box corners map to the organ's box in {w}; the plane corners and probe origin are at wMs.
        np.testing.assert_allclose(np.linalg.inv(wMo)[:3] @ np.c_[points[:8], np.ones(8)].T,
                                   np.array([[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1]
                                             for z in bounds[:, 2]]).T, atol=1e-12)
        np.testing.assert_allclose(points[12], wMs[:3, 3])
        sight = (eye.target - eye.eye) / np.linalg.norm(eye.target - eye.eye)
        angles = np.degrees(np.arccos(np.clip(
            (points - eye.eye) @ sight / np.linalg.norm(points - eye.eye, axis=1), -1, 1)))
        assert angles.max() <= 0.5 * FOV_Y_DEG  # everything in view ...
        assert angles.max() >= 0.5 * FOV_Y_DEG / (CLOSE_UP_MARGIN + 0.05)  # ... and not from far away
        # Close: a distance of the order of the scene, not of the arm (metres).
        assert np.linalg.norm(eye.eye - eye.target) < 4.0 * max(eye.radius_m, 0.05)


def test_eye_direction_sees_the_plane_face_on_from_above_and_away_from_the_arm():
    rng = np.random.default_rng(3)
    for _ in range(20):
        centre = rng.uniform([0.3, -0.3, 0.1], [0.6, 0.3, 0.3])
        wMs = probe_pose(rng, centre)
        away = centre.copy()
        away[2] = 0.0
        d = eye_direction(wMs[:3, :3], away)
        x_s, y_s, z_s = wMs[:3, :3].T
        assert np.isclose(np.linalg.norm(d), 1.0)
        assert d @ -y_s > 0  # above the plane, on the probe's side
        assert abs(d @ z_s) > np.cos(np.radians(45))  # the contours face the eye
        assert np.sign(d @ z_s) == np.sign(z_s @ away) and np.sign(d @ x_s) == np.sign(x_s @ away)


def test_fit_distance_is_the_least_distance_holding_every_point():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(30, 3))
    u = np.array([0.3, -0.2, 0.9])
    d = fit_distance(points, np.zeros(3), u, 50.0)
    u = u / np.linalg.norm(u)

    def max_angle(distance: float) -> float:
        eye = distance * u
        rel = points - eye
        return float(np.degrees(np.arccos(np.min(rel @ -u / np.linalg.norm(rel, axis=1)))))

    assert max_angle(d) == pytest.approx(25.0, abs=1e-6)
    assert max_angle(0.99 * d) > 25.0 and max_angle(1.01 * d) < 25.0


def stored_blueprint(path: Path) -> dict[str, dict[str, list]]:
    """{entity: {component: value}} of the blueprint stored in a recording."""
    reader = rr.chunk.RrdReader(path)
    out: dict[str, dict[str, list]] = defaultdict(dict)
    for chunk in reader.stream(store=reader.blueprints()[0]):
        rb = chunk.to_record_batch()
        for name in rb.schema.names:
            if name.startswith(("ViewBlueprint:", "EyeControls3D:", "ViewContents:")):
                out[chunk.entity_path][name] = rb.column(name).to_pylist()[-1]
    return out


def test_geometric_recording_has_no_image_entity_and_its_blueprint_aims_at_the_organ(model, tmp_path):
    frames, states = make_frames(model)
    frames = [dataclasses.replace(f, image=None) for f in frames[:3]]
    wMo = make_pose(translation=(0.2, 0.0, 0.05))
    organ = trimesh.creation.icosphere(1, 0.02)
    organ.apply_translation([0.01, 0.0, 0.0])
    path = tmp_path / "geometric.rrd"
    data = mujoco.MjData(model)
    with Recorder(path, model=model, organ_mesh=organ, image_width_m=WIDTH, image_depth_m=DEPTH,
                  contour_star=ellipse((0.0, 0.035), 0.012, 0.006, 0.3), s_star=np.array([0, 0.035, 0.3, 0.012, 2e-4]),
                  scene_name="test_scene", wMs_star=make_pose(translation=(0.2, 0.0, 0.1)), wMo=wMo,
                  label=dataclasses.replace(LABEL, features="paper", imaging="geometric"),
                  interaction_error=False) as rec:
        for frame, (xpos, xquat, _) in zip(frames, states[:3], strict=True):
            data.xpos[:], data.xquat[:] = xpos, xquat
            rec.log_frame(frame, data)
    assert IMAGE_BMODE not in read_back(path)
    blueprint = stored_blueprint(path)
    titles = [c["ViewBlueprint:display_name"][0] for c in blueprint.values() if "ViewBlueprint:display_name" in c]
    assert not any("error vs exact L" in t for t in titles)
    assert any("L^ estimated" in t and "geometric" in t for t in titles)
    (eye,) = [c for c in blueprint.values() if "EyeControls3D:look_target" in c]
    np.testing.assert_allclose(eye["EyeControls3D:look_target"][0], [0.21, 0.0, 0.05], atol=1e-6)
    reader = rr.chunk.RrdReader(path)
    names = [chunk.to_record_batch().column(n).to_pylist() for chunk in reader.stream(store=reader.recordings()[0])
             for n in chunk.to_record_batch().schema.names if n.endswith(":name") and "RecordingInfo" in n]
    assert names[-1] == [["test_scene (servo.gain=2.0, seed=3)"]]


TINY = {"paper": ("ellipsoid_short", {}), "boundary": ("ellipsoid_short", {"servo.interaction": "boundary"}),
        "estimated": ("ellipsoid_short", {"servo.interaction": "estimated"}), "paper_bmode": ("bmode_short", {})}


@pytest.mark.parametrize("case", list(TINY))
def test_the_interaction_error_panel_is_there_exactly_when_the_run_records_the_error(case, tmp_path):
    """Real runs of the tiny scenes: the L̂-error series has values iff `Experiment.scores_interaction`, and the
    blueprint shows its panel iff so (paper and estimated in geometric mode; not the exact model, not B-mode)."""
    from usvs.resources import SCENES_DIR
    from usvs.scene import load_scene
    from usvs.sim.experiment import build_experiment
    from usvs.sim.loop import run_loop

    name, overrides = TINY[case]
    scene_file = SCENES_DIR / "tiny" / f"{name}.yaml"
    scene = load_scene(scene_file, overrides)
    exp = build_experiment(scene, scene_file)
    scored = exp.scores_interaction
    assert scored == (case in ("paper", "estimated"))
    width, depth = scene.field_of_view_m
    path = tmp_path / "run.rrd"
    with Recorder(path, model=exp.world.model, organ_mesh=exp.mesh, image_width_m=width, image_depth_m=depth,
                  contour_star=exp.desired.contour, s_star=exp.s_star, scene_name=scene.name, wMs_star=exp.wMs_star,
                  wMo=scene.organ.pose_at(0.0), label=RunLabel.of(scene, overrides), interaction_error=scored) as rec:
        run_loop(exp, duration_s=0.2, recorder=rec, progress=False)
    rows = read_back(path)[INTERACTION_ERROR].get("Scalars:scalars", [])
    assert bool(rows) == scored
    titles = [c["ViewBlueprint:display_name"][0] for c in stored_blueprint(path).values()
              if "ViewBlueprint:display_name" in c]
    assert any("error vs exact L" in t for t in titles) == scored


def test_the_recording_is_the_same_whenever_the_buffer_is_sent(model, recording, tmp_path):
    """Sending the buffered columns after every frame, or only on close, writes the same rows (entities,
    components, times, values) as the module fixture's send every 7 frames; each path row is the path so far."""
    _, frames, states, got = recording
    every = dict(flush_every=1, flush_interval_s=0.0)
    never = dict(flush_every=10**6, flush_interval_s=1e9)
    for name, kwargs in {"every frame": every, "on close": never, "at each image": never}.items():
        path = tmp_path / f"{name.replace(' ', '_')}.rrd"
        with pytest.MonkeyPatch.context() as mp:
            if name == "at each image":  # the kept images' byte bound reached at each one
                mp.setattr("usvs.output.record.IMAGE_SEND_BYTES", 1)
            write_recording(model, path, frames, states, **kwargs)
        other = read_back(path)
        assert other.keys() == got.keys(), name
        for entity, comps in got.items():
            if entity != "__properties":
                assert dict(other[entity]) == dict(comps), (name, entity)
    paths = [np.asarray(strips[0]) for _, strips in got[PROBE_PATH]["LineStrips3D:strips"]]
    assert len(paths) >= 2 and [len(p) for p in paths] == list(range(2, len(paths) + 2))
    for shorter, longer in itertools.pairwise(paths):
        np.testing.assert_array_equal(longer[:-1], shorter)


class _Interrupted(KeyboardInterrupt):
    pass


class _CountingStream:
    """Stands in for the Rerun stream at `send_columns` only: counts rows per entity; on its first call it
    delivers an interruption as the CLI's signal handler does (`usvs.output.interrupts.interrupt`)."""

    def __init__(self) -> None:
        self.rows: dict[str, int] = {}

    def send_columns(self, entity, indexes, columns) -> None:
        if not self.rows:
            interrupt(_Interrupted())
        self.rows[entity] = self.rows.get(entity, 0) + len(indexes[0].as_arrow_array())


def test_a_signal_during_the_column_send_is_raised_after_it_and_no_row_is_sent_twice():
    """A signal landing inside `send` used to leave the buffer half sent and not emptied: closing the recording
    sent those rows again (a recording with more error-norm rows than frames)."""
    buffer, stream = ColumnBuffer(), _CountingStream()
    for k in range(5):
        buffer.pose("world/organ", k, np.zeros(3), np.eye(3))
        buffer.batch("world/probe_path", k, "strips3", np.zeros((k + 2, 3)))
    with pytest.raises(_Interrupted):
        buffer.send(stream)
    assert stream.rows == {"world/organ": 5, "world/probe_path": 5}  # the send went on to its end
    buffer.send(stream)  # what close() does next: nothing left to send
    assert stream.rows == {"world/organ": 5, "world/probe_path": 5}
    with pytest.raises(_Interrupted):  # outside a send, an interruption is raised at once
        interrupt(_Interrupted())


class _FailingSends:
    """Makes the recorder's next `fails` frame sends raise before sending anything (a sink refusing the write)."""

    def __init__(self, mp: pytest.MonkeyPatch, fails: int) -> None:
        self.fails, self.raised = fails, 0
        send_frames = Recorder._send_frames

        def failing(recorder, frames):
            if self.raised < self.fails:
                self.raised += 1
                raise RuntimeError("the sink refused the write")
            send_frames(recorder, frames)

        mp.setattr(Recorder, "_send_frames", failing)


def test_a_failed_send_keeps_its_frames_for_the_next_one(model, recording, tmp_path):
    """A send that fails (the frames every 7, then one that raises) used to drop the frames it was sending: the
    next send sends them, and the recording equals the fixture's, row for row."""
    _, frames, states, got = recording
    path = tmp_path / "failed_send.rrd"
    data = mujoco.MjData(model)
    with pytest.MonkeyPatch.context() as mp, make_recorder(model, path, flush_every=7) as rec:
        failing = _FailingSends(mp, fails=1)
        errors = 0
        for frame, (xpos, xquat, _) in zip(frames, states, strict=True):
            data.xpos[:], data.xquat[:] = xpos, xquat
            try:
                rec.log_frame(frame, data)
            except RuntimeError:
                errors += 1
    assert errors == failing.raised == 1
    other = read_back(path)
    for entity, comps in got.items():
        if entity != "__properties":
            assert dict(other[entity]) == dict(comps), entity


def test_a_close_that_fails_still_writes_the_file_and_does_not_hide_the_loop_error(model, recording, tmp_path):
    """The loop raises, then closing fails in its send: the loop's error goes on with the close's as a note, and the
    file is flushed and closed whole (its static rows and the frames sent before are there); closing again is a
    no-op."""
    _, frames, states, got = recording
    path = tmp_path / "failed_close.rrd"
    with pytest.MonkeyPatch.context() as mp, pytest.raises(ValueError, match="the loop's bug") as info:
        with make_recorder(model, path, flush_every=7, flush_interval_s=1e9) as rec:
            log_frames(rec, model, frames[:10], states[:10])  # 7 sent, 3 kept
            _FailingSends(mp, fails=1)
            raise ValueError("the loop's bug")
    assert any("closing the recording" in note and "refused" in note for note in info.value.__notes__)
    rec.close()
    other = read_back(path)
    assert other[ORGAN_MESH] == got[ORGAN_MESH] and other[PROBE_STAR_CONTOUR] == got[PROBE_STAR_CONTOUR]
    assert [t for t, _ in other[ERROR_NORM]["Scalars:scalars"]] == [round(f.t * 1e9) for f in frames[:7]]


def test_kept_frames_and_images_stay_within_their_bounds(model, tmp_path):
    """300 frames of 256 × 512 B-mode images (39 MB) with no frame-count or time bound: each send holds at most
    `IMAGE_SEND_BYTES` of images and one more image, and every image is sent; with `flush_every` = 10 no more than
    9 frames are ever kept."""
    template = make_frames(model)[0][0]
    image = np.random.default_rng(4).integers(0, 255, (256, 512), dtype=np.uint8)
    frames = [dataclasses.replace(template, index=i, t=0.04 * i, image=image) for i in range(300)]
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    sent: list[int] = []
    with pytest.MonkeyPatch.context() as mp:
        send_images = record_module.send_grey_images

        def counting(rec, entity, times, images):
            sent.append(sum(im.nbytes for im in images))
            send_images(rec, entity, times, images)

        mp.setattr(record_module, "send_grey_images", counting)
        with make_recorder(model, tmp_path / "big.rrd", bmode_image_size=(256, 512, WIDTH / 512),
                           flush_every=10**6, flush_interval_s=1e9) as rec:
            for frame in frames:
                rec.log_frame(frame, data)
                assert rec._image_bytes < IMAGE_SEND_BYTES
    assert sum(sent) == 300 * image.nbytes
    assert len(sent) >= 300 * image.nbytes // (IMAGE_SEND_BYTES + image.nbytes)
    assert max(sent) <= IMAGE_SEND_BYTES + image.nbytes
    with make_recorder(model, tmp_path / "small.rrd", flush_every=10, flush_interval_s=1e9) as rec:
        kept = []
        for frame in frames[:35]:
            rec.log_frame(dataclasses.replace(frame, image=None), data)
            kept.append(len(rec._frames))
    assert kept == [k % 10 for k in range(1, 36)]


def recorded_tiny_run(tmp_path: Path, **recorder_kwargs):
    """A real run of the tiny ellipsoid scene (0.6 s, 16 frames) recorded as `usvs.run` records it: its result and
    the recording read back."""
    from usvs.resources import SCENES_DIR
    from usvs.scene import load_scene
    from usvs.sim.experiment import build_experiment
    from usvs.sim.loop import run_loop

    scene_file = SCENES_DIR / "tiny" / "ellipsoid_short.yaml"
    scene = load_scene(scene_file)
    exp = build_experiment(scene, scene_file)
    width, depth = scene.field_of_view_m
    path = tmp_path / "tiny.rrd"
    with Recorder(path, model=exp.world.model, organ_mesh=exp.mesh, image_width_m=width, image_depth_m=depth,
                  contour_star=exp.desired.contour, s_star=exp.s_star, feature_set=exp.feature_set,
                  scene_name=scene.name, wMs_star=exp.wMs_star, wMo=scene.organ.pose_at(0.0),
                  interaction_error=exp.scores_interaction, **recorder_kwargs) as rec:
        result = run_loop(exp, duration_s=0.6, recorder=rec)
    return exp, result, read_back(path)


def expected_series(exp, frames) -> dict[str, list]:
    """{entity: [(time_ns, [values])]} of every time series, from the run's own trace in display units, computed
    frame by frame (rows with a non-finite value are gaps)."""
    out: dict[str, list] = defaultdict(list)
    for f in frames:
        t = round(f.t * 1e9)
        rows = {entity: [f.error[k] * factor] for k, (entity, _, factor, _) in enumerate(error_series(exp.feature_set))}
        rows |= {ERROR_NORM: [f.error_norm], CONDITION: [f.condition], INTERACTION_ERROR: [f.interaction_error],
                 TWIST_CMD_LINEAR: list(f.twist[:3] * 1e3), TWIST_CMD_ANGULAR: list(np.degrees(f.twist[3:])),
                 TWIST_MEAS_LINEAR: list(f.measured_twist[:3] * 1e3),
                 TWIST_MEAS_ANGULAR: list(np.degrees(f.measured_twist[3:])), JOINTS: list(np.degrees(f.q))}
        for entity, values in rows.items():
            if np.all(np.isfinite(values)):
                out[entity].append((t, [float(v) for v in values]))
    return out


@pytest.mark.parametrize("flush_every", [4, 10**6])
def test_a_recorded_run_holds_its_trace_frame_by_frame(tmp_path, flush_every):
    """Every time series of a real recorded run equals the run's own trace in display units, row for row (sim_time
    of each frame, the same float64), sent every 4 frames or all on close; the probe pose, contours and centroid
    are the trace's in float32; the entities are the module's paths plus the arm's bodies and geoms."""
    exp, result, got = recorded_tiny_run(tmp_path, flush_every=flush_every, flush_interval_s=1e9)
    frames = result.frames
    assert len(frames) == 16 and result.status == "timeout"
    expected_rows = expected_series(exp, frames)
    for entity, rows in expected_rows.items():
        assert got[entity]["Scalars:scalars"] == rows, entity
    # The last frame (the timeout) has no L̂: cond(L̂) and its error are gaps there, every other series has it.
    assert {len(rows) for rows in expected_rows.values()} == {len(frames), len(frames) - 1}
    assert len(expected_rows[CONDITION]) == len(expected_rows[INTERACTION_ERROR]) == len(frames) - 1
    np.testing.assert_allclose(np.array([v[0] for _, v in got[ERROR_NORM]["Scalars:scalars"]]),
                               [f.error_norm for f in frames], rtol=0, atol=0)  # the summary's error norms
    times = [round(f.t * 1e9) for f in frames]
    assert [t for t, _ in got[PROBE]["Transform3D:translation"]] == times
    for f, (_, trans), (_, mat) in zip(frames, got[PROBE]["Transform3D:translation"], got[PROBE]["Transform3D:mat3x3"],
                                       strict=True):
        np.testing.assert_array_equal(trans[0], f.wMs[:3, 3].astype(np.float32))
        np.testing.assert_array_equal(np.reshape(mat[0], (3, 3), order="F"), f.wMs[:3, :3].astype(np.float32))
    strips2 = got[IMAGE_CONTOUR]["LineStrips2D:strips"]
    strips3 = got[PROBE_CONTOUR]["LineStrips3D:strips"]
    centroids = got[IMAGE_CENTROID]["Points2D:positions"]
    assert [t for t, _ in strips2] == [t for t, _ in strips3] == [t for t, _ in centroids] == times
    for f, (_, s2), (_, s3), (_, c) in zip(frames, strips2, strips3, centroids, strict=True):
        c32 = f.contour.astype(np.float32)
        np.testing.assert_array_equal(np.asarray(s2[0]), np.vstack([c32, c32[:1]]) * np.float32(MM))
        np.testing.assert_array_equal(np.asarray(s3[0]), np.c_[np.vstack([c32, c32[:1]]), np.zeros(len(c32) + 1)])
        np.testing.assert_array_equal(c[0], (f.s[:2] * MM).astype(np.float32))
    geoms = {e for e, comps in got.items() if e.startswith(f"{ROBOT}/") and "Mesh3D:vertex_positions" in comps}
    bodies = {e.rsplit("/", 1)[0] for e in geoms}
    moving = {e for e in bodies if "Transform3D:quaternion" in got[e]}
    model = exp.world.model
    welded_to_a_joint = {f"{ROBOT}/{mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)}" for b in range(model.nbody)
                         if model.body_weldid[b] != 0}
    assert moving == bodies & welded_to_a_joint and len(moving) == 7  # the arm's six links and the probe
    assert all([t for t, _ in got[e]["Transform3D:quaternion"]] == times for e in moving)
    expected = (set(ENTITY_PATHS) - {ROBOT, IMAGE_BMODE}) | geoms | bodies  # nothing is logged at world/robot itself
    assert set(got) - {"__properties", "world", "image_plane"} == expected


def test_column_arrays_are_the_ones_rerun_builds_row_by_row():
    """Closed contour strips (2D scaled, 3D at z = 0) and Mat3x3 columns built at once equal Rerun's own
    conversion of each row, to the bit (contours of different lengths, one of a single point)."""
    rng = np.random.default_rng(2)
    contours = [rng.normal(size=(n, 2)) * 0.01 for n in (5, 1, 17, 3)]
    in_image, in_3d = closed_contour_strips(contours, 1e3)
    closed = [np.vstack([c, c[:1]]).astype(np.float32) for c in contours]
    assert in_image == rr.components.LineStrip2DBatch([c * np.float32(1e3) for c in closed]).as_arrow_array()
    assert in_3d == rr.components.LineStrip3DBatch([np.c_[c, np.zeros(len(c), np.float32)]
                                                    for c in closed]).as_arrow_array()
    rotations = Rotation.random(4, random_state=3).as_matrix()
    rows = rr.Transform3D.columns(mat3x3=rotations)
    (column,) = [c for c in rows if c.component_descriptor().component == "Transform3D:mat3x3"]
    assert mat3x3_arrow(rotations) == column.component_batch.as_arrow_array()
