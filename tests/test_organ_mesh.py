"""OrganMesh: the properties a run reads, computed without trimesh, equal bit for bit to trimesh's own."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh

from usvs.imaging.organ_mesh import OrganMesh
from usvs.imaging.organs import ICOSAHEDRON_FACES, ICOSAHEDRON_VERTICES, make_organ_mesh
from usvs.imaging.section import section

OWN_PROPERTIES = ("vertices", "faces", "triangles", "volume", "bounds", "face_normals", "edges_unique",
                  "edges_unique_inverse", "is_watertight", "is_winding_consistent")

MESHES = [("ellipsoid", {"semi_axes": (0.01, 0.025, 0.04), "frequency": 5}),
          ("ellipsoid", {"semi_axes": (0.03, 0.02, 0.05), "frequency": 3}),
          ("egg", {"asymmetry": 0.15, "frequency": 4}),
          ("egg", {"asymmetry": 0.0, "frequency": 3})]


def reference(mesh: OrganMesh) -> trimesh.Trimesh:
    """trimesh's mesh of the same arrays, built independently of `OrganMesh.to_trimesh`."""
    return trimesh.Trimesh(np.array(mesh.vertices), np.array(mesh.faces), process=False)


@pytest.mark.parametrize(("kind", "params"), MESHES)
def test_own_properties_equal_trimeshs_bit_for_bit(kind, params):
    mesh = make_organ_mesh(kind, **params)
    assert isinstance(mesh, OrganMesh)
    ref = reference(mesh)
    for name in OWN_PROPERTIES:
        ours, theirs = np.asarray(getattr(mesh, name)), np.asarray(getattr(ref, name))
        assert ours.dtype == theirs.dtype and ours.shape == theirs.shape, name
        assert np.array_equal(ours, theirs), name
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0


def test_open_inward_and_inconsistent_meshes_are_told_as_trimesh_tells_them():
    sphere = make_organ_mesh("ellipsoid", semi_axes=(0.01, 0.01, 0.01), frequency=2)
    faces = np.array(sphere.faces)
    flipped_one = faces.copy()
    flipped_one[0] = flipped_one[0, ::-1]
    for variant in (OrganMesh(sphere.vertices, faces[:-1]), OrganMesh(sphere.vertices, faces[:, ::-1]),
                    OrganMesh(sphere.vertices, flipped_one)):
        ref = reference(variant)
        assert (variant.is_watertight, variant.is_winding_consistent) == (ref.is_watertight, ref.is_winding_consistent)
        assert variant.volume == ref.volume
    assert not OrganMesh(sphere.vertices, faces[:-1]).is_watertight
    assert OrganMesh(sphere.vertices, faces[:, ::-1]).volume < 0
    assert not OrganMesh(sphere.vertices, flipped_one).is_winding_consistent


def test_icosahedron_is_trimeshs():
    ico = trimesh.creation.icosahedron()
    assert np.array_equal(ICOSAHEDRON_VERTICES, ico.vertices) and np.array_equal(ICOSAHEDRON_FACES, ico.faces)


def test_immutable_pickled_and_other_attributes_from_trimesh():
    mesh = make_organ_mesh("ellipsoid", frequency=3)
    with pytest.raises(ValueError, match="read-only"):
        mesh.vertices[0, 0] = 1.0
    with pytest.raises(AttributeError):  # no new arrays under the cached properties either
        mesh.vertices = mesh.vertices * 2.0
    with pytest.raises(AttributeError, match="immutable"):
        mesh.apply_scale(2.0)
    moved = mesh.copy()  # trimesh's, free to change
    assert isinstance(moved, trimesh.Trimesh)
    moved.apply_scale(2.0)
    assert mesh.volume == reference(mesh).volume
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-12)  # from trimesh
    assert mesh.to_trimesh() is mesh.to_trimesh()
    mesh.metadata["note"] = "kept"
    again = pickle.loads(pickle.dumps(mesh))
    assert np.array_equal(again.vertices, mesh.vertices) and np.array_equal(again.faces, mesh.faces)
    assert again.metadata == {"note": "kept"}
    assert hash(again.vertices) == hash(mesh.vertices)


def test_section_of_an_organ_mesh_is_the_section_of_its_trimesh():
    mesh = make_organ_mesh("egg", frequency=6)
    sMo = np.eye(4)
    sMo[:3, 3] = (0.001, -0.002, 0.003)
    ours, theirs = section(mesh, sMo), section(reference(mesh), sMo)
    assert np.array_equal(ours.contour, theirs.contour) and np.array_equal(ours.normals, theirs.normals)
