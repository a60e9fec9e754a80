"""Organ meshes: closedness, frames, sizes, the ellipsoid's section accuracy, and user mesh loading."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import shapely
import trimesh
from scipy.spatial.transform import Rotation

from usvs.imaging.ellipsoid import exact_section
from usvs.imaging.organs import (
    ELLIPSOID_FREQUENCY,
    HEART_PATH,
    ORGAN_KINDS,
    PAPER_EGG_AXES,
    PAPER_ELLIPSOID_AXES,
    OrganError,
    OrganKind,
    build_organ_mesh,
    egg_mesh,
    egg_profile,
    ellipsoid_mesh,
    geodesic_sphere,
    half_extents,
    heart_mesh,
    make_organ_mesh,
    mesh_file_faces,
    user_mesh,
)
from usvs.imaging.section import section, section_loops
from usvs.limits import BudgetError
from usvs.resources import MODELS_DIR
from usvs.scene import Organ, Pose

MAKE_HEART = MODELS_DIR / "make_heart.py"


def closed_outward(mesh: trimesh.Trimesh) -> bool:
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def oblique_pose(axes: np.ndarray, rotation: np.ndarray, d: float, rng: np.random.Generator) -> np.ndarray:
    """sMo whose image plane cuts the ellipsoid at normalised distance d from its centre.

    The plane z_s = 0 is m·oP + tz = 0 with m = sRo[2]; under oP = diag(a)·q it is the plane at
    distance |tz| / |a ∘ m| from the centre of the unit sphere, whose section area is π(1 − d²) times
    that of the largest parallel section.
    """
    sMo = np.eye(4)
    sMo[:3, :3] = rotation
    sMo[:2, 3] = rng.uniform(-0.02, 0.02, 2)
    sMo[2, 3] = -d * np.linalg.norm(axes * rotation[2])
    return sMo


@pytest.mark.parametrize("frequency", [1, 3, 6])
def test_geodesic_sphere(frequency):
    s = geodesic_sphere(frequency)
    assert len(s.faces) == 20 * frequency**2
    assert len(s.vertices) == 10 * frequency**2 + 2
    assert closed_outward(s) and s.euler_number == 2
    np.testing.assert_allclose(np.linalg.norm(s.vertices, axis=1), 1.0, atol=1e-12)
    assert np.isclose(s.vertices[:, 2].max(), 1.0) and np.isclose(s.vertices[:, 2].min(), -1.0)


def test_ellipsoid_mesh_is_closed_balanced_and_sized():
    axes = np.array(PAPER_ELLIPSOID_AXES)
    m = ellipsoid_mesh(axes)
    assert closed_outward(m) and m.euler_number == 2
    assert len(m.faces) == 20 * ELLIPSOID_FREQUENCY**2 == 2000
    # volume-balanced: the mesh volume is the exact one, vertices slightly outside the surface
    assert m.volume == pytest.approx(4 / 3 * np.pi * axes.prod(), rel=1e-9)
    level = np.sum((m.vertices / axes) ** 2, axis=1)
    assert np.all(level > 1.0) and np.all(level < 1.01)
    np.testing.assert_allclose(half_extents(m), axes, rtol=0.005)


def test_ellipsoid_section_area_within_half_percent_over_random_oblique_planes():
    """Worst case over 600 random oblique planes whose section is ≥ 10 % of the largest parallel one."""
    axes = np.array(PAPER_ELLIPSOID_AXES)
    m = ellipsoid_mesh(axes)
    rng = np.random.default_rng(7)
    rotations = Rotation.random(600, random_state=8).as_matrix()
    d_max = np.sqrt(0.9)  # π(1 − d²) ≥ 10 % of the largest parallel section
    errors = []
    for R, d in zip(rotations, rng.uniform(0.0, d_max, len(rotations)), strict=True):
        sMo = oblique_pose(axes, R, d, rng)
        exact = exact_section(axes, sMo)
        errors.append(section(m, sMo).area / exact.area - 1.0)
    errors = np.array(errors)
    assert np.abs(errors).max() < 0.005
    assert abs(errors.mean()) < 0.001  # balanced: no systematic under-estimate


def test_inscribed_mesh_would_underestimate():
    """The volume balance matters: the same geodesic mesh inscribed in the ellipsoid loses ~0.35 %."""
    axes = np.array(PAPER_ELLIPSOID_AXES)
    s = geodesic_sphere(ELLIPSOID_FREQUENCY)
    inscribed = trimesh.Trimesh(s.vertices * axes, s.faces, process=False)
    sMo = oblique_pose(axes, Rotation.from_rotvec([0.3, 0.5, 0.2]).as_matrix(), 0.2, np.random.default_rng(0))
    ratio = section(inscribed, sMo).area / exact_section(axes, sMo).area
    assert ratio < 0.998
    assert abs(section(ellipsoid_mesh(axes), sMo).area / exact_section(axes, sMo).area - 1) < 0.001


def test_egg_is_convex_centred_and_blunt_at_minus_z():
    axes = np.array(PAPER_EGG_AXES)
    m = egg_mesh(axes, asymmetry=0.1)
    assert closed_outward(m) and m.is_convex
    lo, hi = m.bounds
    np.testing.assert_allclose(0.5 * (lo + hi), 0.0, atol=2e-3 * axes.max())  # bounding-box centre
    np.testing.assert_allclose(0.5 * (hi - lo), axes, rtol=0.005)
    # vertices on the Hügelschäffer surface (x/a1)² + (y/a2)² = ρ(z/a3)², once the volume balance
    # (a uniform scale about the origin, read off the +z tip vertex) is undone
    balance = hi[2] / axes[2]
    assert 1.0 < balance < 1.005
    p = m.vertices / (balance * axes)
    np.testing.assert_allclose(p[:, 0] ** 2 + p[:, 1] ** 2, egg_profile(p[:, 2], 0.1) ** 2, atol=1e-9)
    # not an ellipsoid: the surface leaves the inscribed ellipsoid by far more than the mesh error
    assert np.max(np.abs(np.sum(p**2, axis=1) - 1.0)) > 0.1

    # blunt end at −z: the section at z = −a3/2 is larger than at +a3/2
    def area_at(z):
        sMo = np.eye(4)
        sMo[2, 3] = -z
        return section(m, sMo).area

    assert area_at(-0.5 * axes[2]) > 1.2 * area_at(0.5 * axes[2])


def test_egg_without_asymmetry_is_the_ellipsoid():
    axes = np.array(PAPER_EGG_AXES)
    m = egg_mesh(axes, asymmetry=0.0)
    np.testing.assert_allclose(m.vertices, ellipsoid_mesh(axes, frequency=10).vertices, atol=1e-9)


def test_egg_rejects_bad_asymmetry():
    with pytest.raises(OrganError, match="asymmetry"):
        egg_mesh(asymmetry=0.4)


def test_heart_is_closed_genus0_smooth_and_rabbit_sized():
    m = heart_mesh()
    assert closed_outward(m) and m.euler_number == 2
    assert 2000 <= len(m.faces) <= 6000
    np.testing.assert_allclose(m.extents, [0.030, 0.025, 0.040], rtol=1e-6)
    np.testing.assert_allclose(m.bounds.mean(axis=0), 0.0, atol=1e-9)
    assert np.degrees(m.face_adjacency_angles.max()) < 20.0  # smooth: no crease sharper than 20°
    # not symmetric: the centre of mass is off the bounding-box centre in x, y and z
    assert np.all(np.abs(m.center_mass) > 1e-4)

    # apex (+z) pointed, base (−z) blunt: sections near the apex are much smaller than near the base
    def area_at(z):
        sMo = np.eye(4)
        sMo[2, 3] = -z
        return section(m, sMo).area

    assert area_at(0.015) < 0.4 * area_at(-0.015)


def test_heart_sections_are_simple_disjoint_loops():
    """No self-intersection: every loop of 100 random sections is a simple ring, loops pairwise disjoint."""
    m = heart_mesh()
    rng = np.random.default_rng(9)
    for R in Rotation.random(100, random_state=10).as_matrix():
        sMo = np.eye(4)
        sMo[:3, :3] = R
        sMo[:3, 3] = -R @ (rng.uniform(-0.2, 0.2, 3) * m.extents)
        rings = [shapely.LinearRing(s.contour) for s in section_loops(m, sMo)]
        assert rings and all(r.is_simple for r in rings)
        assert not any(a.intersects(b) for i, a in enumerate(rings) for b in rings[i + 1 :])


def test_heart_file_is_what_the_script_makes():
    spec = importlib.util.spec_from_file_location("make_heart", MAKE_HEART)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    made = module.make_heart()
    loaded = heart_mesh()
    np.testing.assert_allclose(loaded.vertices, made.vertices, atol=1e-12)
    np.testing.assert_array_equal(loaded.faces, made.faces)
    assert HEART_PATH.name == "heart.ply"


@pytest.mark.parametrize("ext", ["stl", "obj", "ply"])
def test_user_mesh_scales_mm_to_m(tmp_path, ext):
    box_mm = trimesh.creation.box(extents=[20.0, 30.0, 40.0])
    box_mm.apply_translation([5.0, 0.0, 0.0])
    path = tmp_path / f"box.{ext}"
    box_mm.export(path)
    m = user_mesh(path, scale=0.001)
    np.testing.assert_allclose(m.extents, [0.02, 0.03, 0.04], rtol=1e-9)
    assert m.bounds[0, 0] == pytest.approx(-0.005)
    assert closed_outward(m)
    centred = user_mesh(path, scale=0.001, center=True)
    np.testing.assert_allclose(centred.bounds.mean(axis=0), 0.0, atol=1e-12)


def test_user_mesh_inverts_an_inward_mesh(tmp_path):
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    box.invert()
    path = tmp_path / "inward.stl"
    box.export(path)
    assert user_mesh(path).volume == pytest.approx(1.0)


def test_user_mesh_refuses_an_open_mesh(tmp_path):
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1], process=False)
    path = tmp_path / "open_box.stl"
    open_box.export(path)
    with pytest.raises(OrganError, match=r"open_box\.stl.*not closed \(3 open and 0 non-manifold edges\).*open "
                       r"curves; organ.repair: fill closes it") as info:
        user_mesh(path)
    assert info.value.field == "file"


def test_user_mesh_refuses_a_missing_or_unreadable_file(tmp_path):
    with pytest.raises(OrganError, match=r"nowhere\.stl: no such mesh file"):
        user_mesh(tmp_path / "nowhere.stl")
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"this is not a mesh\x00\x01")
    with pytest.raises(OrganError, match=r"garbage\.ply"):
        user_mesh(garbage)


def test_make_organ_mesh_dispatches_and_reports_bad_input():
    assert len(make_organ_mesh("ellipsoid", semi_axes=(0.01, 0.02, 0.03), frequency=4).faces) == 320
    assert make_organ_mesh("egg", asymmetry=0.05).is_convex
    assert len(make_organ_mesh("heart").faces) == len(heart_mesh().faces)
    with pytest.raises(OrganError, match="unknown organ kind 'spleen'"):
        make_organ_mesh("spleen")
    with pytest.raises(OrganError, match="bad parameters"):
        make_organ_mesh("ellipsoid", radius=3)
    with pytest.raises(OrganError, match="semi_axes"):
        make_organ_mesh("ellipsoid", semi_axes=(0.01, -0.02, 0.03))


# ---------------------------------------------------------------------------------------------
# The organ kinds a scene names (ORGAN_KINDS) and the mesh of a scene's organ section


def organ_section(**fields) -> Organ:
    return Organ(pose=Pose(position_m=(0.45, 0.0, 0.2)), **fields)


BUILTIN_KINDS = ("ellipsoid", "egg", "heart", "kidney", "kidney_tiny", "liver", "liver_tiny", "mesh")


def test_builtin_organ_kinds():
    assert ORGAN_KINDS.builtin_names() == BUILTIN_KINDS
    assert {name: ORGAN_KINDS.get(name).convex for name in ORGAN_KINDS.names()} == {
        "ellipsoid": True, "egg": True, "heart": False, "kidney": False, "kidney_tiny": False, "liver": False,
        "liver_tiny": False, "mesh": False}  # fmt: skip
    assert ORGAN_KINDS.get("ellipsoid").takes == ("semi_axes_m", "resolution_m")
    assert ORGAN_KINDS.get("mesh").requires == ("file",) and ORGAN_KINDS.get("heart").takes == ("origin", "decimate_to")
    assert ORGAN_KINDS.get("mesh").accepts == ("scale", "units", "origin", "repair", "repair_pitch_m", "decimate_to")


def test_build_organ_mesh_from_the_scene_section(tmp_path):
    axes = (0.01, 0.025, 0.04)
    default = build_organ_mesh(organ_section(type="ellipsoid", semi_axes_m=axes))
    np.testing.assert_array_equal(default.vertices, ellipsoid_mesh(axes).vertices)
    # resolution_m picks the geodesic frequency: edges ≈ 1.05 · max(axes) / frequency
    coarse = build_organ_mesh(organ_section(type="egg", semi_axes_m=axes, resolution_m=0.01))
    assert len(coarse.faces) == 20 * 5**2
    np.testing.assert_array_equal(coarse.vertices, egg_mesh(axes, frequency=5).vertices)
    assert len(build_organ_mesh(organ_section(type="ellipsoid", semi_axes_m=axes, resolution_m=1.0)).faces) == 80
    assert len(build_organ_mesh(organ_section(type="heart")).faces) == len(heart_mesh().faces)
    box = tmp_path / "box.stl"
    trimesh.creation.box((20.0, 30.0, 40.0)).export(box)
    mesh = build_organ_mesh(organ_section(type="mesh", file=box, scale=0.001))
    np.testing.assert_allclose(half_extents(mesh), (0.01, 0.015, 0.02))


def test_a_registered_organ_kind_is_one_registration():
    cube = OrganKind(build=lambda organ: trimesh.creation.box((0.02, 0.02, 0.02)), convex=True,
                     make=lambda side=0.02: trimesh.creation.box((side, side, side)))
    with ORGAN_KINDS.scoped():
        ORGAN_KINDS.register("cube", cube)
        assert build_organ_mesh(organ_section(type="cube")).is_convex
        assert half_extents(make_organ_mesh("cube", side=0.04)) == pytest.approx([0.02] * 3)
        assert ORGAN_KINDS.builtin_names() == BUILTIN_KINDS
    assert "cube" not in ORGAN_KINDS
    with pytest.raises(OrganError, match="unknown organ kind 'cube'; expected one of " + ", ".join(BUILTIN_KINDS)):
        make_organ_mesh("cube")



# ---------------------------------------------------------------------------------------------
# Face budget: estimates made without building, checked against what is built


@pytest.mark.parametrize(("kind", "axes", "resolution"), [
    ("ellipsoid", (0.01, 0.025, 0.04), None), ("ellipsoid", (0.01, 0.025, 0.04), 0.004),
    ("egg", (0.006, 0.008, 0.016), 0.002), ("egg", (0.006, 0.008, 0.016), None), ("heart", None, None)])
def test_face_estimate_is_the_built_mesh_faces(kind, axes, resolution):
    organ = organ_section(type=kind, semi_axes_m=axes, resolution_m=resolution)
    assert ORGAN_KINDS.get(kind).faces(organ) == len(build_organ_mesh(organ).faces)


def test_mesh_file_faces_from_headers_and_a_lower_bound_otherwise(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.02)  # 1280 faces
    for suffix in ("stl", "ply"):
        path = tmp_path / f"organ.{suffix}"
        sphere.export(path)
        assert mesh_file_faces(path) == 1280, suffix
    obj = tmp_path / "organ.obj"
    sphere.export(obj)
    assert 1 <= mesh_file_faces(obj) <= 1280


def test_face_budget_is_checked_before_building_and_names_the_field(tmp_path):
    fine = organ_section(type="ellipsoid", semi_axes_m=(0.01, 0.025, 0.04), resolution_m=0.004)
    with pytest.raises(BudgetError) as info:
        build_organ_mesh(fine, max_faces=1000)
    assert info.value.field == "organ.resolution_m" and info.value.needed == 2420
    path = tmp_path / "organ.stl"
    trimesh.creation.icosphere(subdivisions=3, radius=0.02).export(path)
    with pytest.raises(BudgetError, match="1.28e.03 mesh faces in organ.stl exceed the budget of 100"):
        user_mesh(path, max_faces=100)


def test_an_unphysical_mesh_size_names_the_scale(tmp_path):
    path = tmp_path / "organ.stl"
    trimesh.creation.icosphere(subdivisions=2, radius=0.02).export(path)
    with pytest.raises(OrganError) as info:
        build_organ_mesh(organ_section(type="mesh", file=path, scale=1000.0))
    assert info.value.field == "scale" and "40 x 40 x 40 m" in str(info.value)


def test_speckle_estimate_is_the_field_size():
    from usvs.imaging.bmode import SpeckleField, speckle_elements

    bounds = np.array([[-0.004, -0.003, -0.0052], [0.004, 0.0031, 0.005]])
    assert speckle_elements(bounds) == SpeckleField(0, bounds).n_scatterers
    with pytest.raises(BudgetError) as info:
        SpeckleField(0, bounds, max_elements=1000)
    assert info.value.field == "limits.speckle_elements"  # a scene field that exists (the budget itself)
    assert "limits.speckle_elements" in str(info.value) and "organ.semi_axes_m" in str(info.value)


@pytest.mark.parametrize("kind", ["kidney", "kidney_tiny", "liver", "liver_tiny"])
def test_ct_like_organs_are_shipped_kinds(kind):
    """The CT-like meshes are organ kinds a scene names: closed, in metres, centred near the origin, and their
    face count is known before building (the face budget)."""
    organ = organ_section(type=kind)
    mesh = build_organ_mesh(organ)
    assert mesh.is_watertight and mesh.volume > 0
    assert 0.04 < float(np.max(mesh.extents)) < 0.13
    assert np.all(np.abs(mesh.bounds.mean(axis=0)) < 0.01)
    assert ORGAN_KINDS.get(kind).faces(organ) == len(mesh.faces)
    assert not ORGAN_KINDS.get(kind).convex
