"""Make ``kidney_phantom.stl``: a kidney-like closed mesh in millimetres, the user mesh of docs/your_own_scene.md.

Run from anywhere: ``python docs/examples/make_kidney_phantom.py`` rewrites ``kidney_phantom.stl`` beside
this script (deterministic: the same file every time; tests/test_docs_examples.py checks the committed file
against it).

The shape, in its own frame (what a CAD export or a segmentation would give; mm, as most STL files are):

- an ellipsoid of half extents (16, 12, 30) mm along x, y, z: the long axis z, like a kidney 6 cm long;
- the hilum: a dent up to 6 mm deep on the +x side, centred at z = −3 mm, 9 mm wide (Gaussian in y and z,
  σ = 9 mm along z and 6 mm along y), pushed along −x so the outline becomes a bean;
- the upper pole (+z) 15 % wider than the lower one, so no plane of mirror symmetry is left but y = 0;
- in scanner coordinates, as a segmentation exported from CT software is: the shape is moved so that the centre
  of its ellipsoid lies at SCANNER_CENTRE_MM, far from the file's origin (the scene places it by its centre
  with ``organ.origin: centroid``).

Built from trimesh's icosphere (subdivision 4: 2562 vertices, 5120 faces), so it is watertight and
consistently wound with outward normals by construction; the dent is a smooth radial map with a depth of
less than half the half-width, so the surface does not fold.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

HALF_EXTENTS_MM = (16.0, 12.0, 30.0)
HILUM_DEPTH_MM = 6.0
HILUM_CENTRE_Z_MM = -3.0
HILUM_SIGMA_Z_MM = 9.0
HILUM_SIGMA_Y_MM = 6.0
UPPER_POLE_WIDENING = 0.15
SCANNER_CENTRE_MM = (-112.4, 63.8, -731.5)
SUBDIVISIONS = 4
OUT_PATH = Path(__file__).with_name("kidney_phantom.stl")


def kidney_phantom(subdivisions: int = SUBDIVISIONS) -> trimesh.Trimesh:
    """The kidney-like mesh (mm, scanner coordinates: long axis z, hilum towards +x, the ellipsoid's centre at
    SCANNER_CENTRE_MM), watertight, outward normals."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = sphere.vertices * np.array(HALF_EXTENTS_MM)
    z = v[:, 2]
    widening = 1.0 + UPPER_POLE_WIDENING * 0.5 * (1.0 + z / HALF_EXTENTS_MM[2])  # 1 at the lower pole
    v[:, :2] *= widening[:, None] / (1.0 + 0.5 * UPPER_POLE_WIDENING)              # mean width unchanged
    dent = HILUM_DEPTH_MM * np.exp(-0.5 * (((z - HILUM_CENTRE_Z_MM) / HILUM_SIGMA_Z_MM) ** 2
                                           + (v[:, 1] / HILUM_SIGMA_Y_MM) ** 2))
    v[:, 0] -= dent * np.clip(v[:, 0] / HALF_EXTENTS_MM[0], 0.0, None)            # only the +x side
    mesh = trimesh.Trimesh(v + np.array(SCANNER_CENTRE_MM), sphere.faces, process=False)
    if not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0):
        raise RuntimeError("kidney_phantom: the generated mesh is not closed with outward normals")
    return mesh


def main() -> None:
    """Write the STL and print what it holds."""
    mesh = kidney_phantom()
    mesh.export(OUT_PATH)
    extents = mesh.bounds[1] - mesh.bounds[0]
    print(f"wrote {OUT_PATH.name}: {len(mesh.faces)} faces, extents {np.round(extents, 1).tolist()} mm, "
          f"volume {mesh.volume / 1000:.1f} cm^3, centre of volume {np.round(mesh.center_mass, 1).tolist()} mm")


if __name__ == "__main__":
    main()
