"""Generate models/heart.ply: a smooth, asymmetric, heart-like closed mesh of rabbit-heart size.

Deterministic: `python usvs/models/make_heart.py` rewrites the same file. The surface is the unit
geodesic sphere (`usvs.imaging.organs.geodesic_sphere`, frequency 14: 3920 faces) mapped height by height:
the point (x, y, z) of the sphere keeps its height ζ = z and its azimuth φ, and moves to the
cross-section at that height, a star-shaped closed curve

    r(ζ, φ) = ρ(ζ) · e(φ) · (1 + bulge(ζ, φ)),

rotated by a twist angle τ(ζ) about the long axis and shifted sideways by a bend c(ζ). Every height
maps to one simple star-shaped curve, so the map is an embedding of the sphere: a closed genus-0
surface with no cavity. The pieces:

- ρ(ζ) = √(1 − ζ²) · (ε + (1 − ε)·√((1 − ζ)/2)): round blunt base at ζ = −1, narrowing to a
  rounded point (radius of curvature ∝ ε²) at the apex ζ = +1;
- e(φ): an elliptic girth, wider along x than along y;
- bulge: a smooth bump on one side (−x, +y), over the base half, for the right ventricle;
- τ(ζ): 25° of twist from base to apex; c(ζ): the apex bent towards +x.

The result is scaled per axis to a 30 × 25 × 40 mm bounding box (x × y × z) centred at the origin
of {o}: base towards −z, apex towards +z.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from usvs.imaging.organs import geodesic_sphere

FREQUENCY = 14
SIZE_M = np.array([0.030, 0.025, 0.040])  # bounding box x, y, z
APEX_ROUNDNESS = 0.3  # ε
GIRTH_RATIO = 0.85  # y / x half-width of the elliptic girth
BULGE = 0.3  # relative height of the right-ventricle bump
BULGE_AZIMUTH = np.deg2rad(135.0)
BULGE_WIDTH = np.deg2rad(45.0)
BULGE_HEIGHT = -0.35  # ζ of the bump centre
BULGE_SPREAD = 0.4
TWIST = np.deg2rad(25.0)
BEND = 0.12  # sideways apex offset, in units of the girth half-width

OUT = Path(__file__).resolve().parent / "heart.ply"


def heart_vertices(sphere_vertices: np.ndarray) -> np.ndarray:
    """Map unit-sphere vertices (V, 3) to the heart surface (V, 3), before the final scaling."""
    x, y, zeta = sphere_vertices.T
    phi = np.arctan2(y, x)
    sin_polar = np.sqrt(np.clip(1.0 - zeta**2, 0.0, None))
    rho = sin_polar * (APEX_ROUNDNESS + (1.0 - APEX_ROUNDNESS) * np.sqrt((1.0 - zeta) / 2.0))
    ellipse = 1.0 / np.sqrt(np.cos(phi) ** 2 + (np.sin(phi) / GIRTH_RATIO) ** 2)
    dphi = np.angle(np.exp(1j * (phi - BULGE_AZIMUTH)))
    bulge = BULGE * np.exp(-((dphi / BULGE_WIDTH) ** 2)) * np.exp(-(((zeta - BULGE_HEIGHT) / BULGE_SPREAD) ** 2))
    r = rho * ellipse * (1.0 + bulge)
    twist = TWIST * (zeta + 1.0) / 2.0
    bend = BEND * ((zeta + 1.0) / 2.0) ** 2
    return np.stack([r * np.cos(phi + twist) + bend, r * np.sin(phi + twist), zeta], axis=1)


def make_heart(frequency: int = FREQUENCY) -> trimesh.Trimesh:
    """The heart mesh in {o}, metres, outward normals, bounding box SIZE_M centred at the origin."""
    sphere = geodesic_sphere(frequency)
    v = heart_vertices(np.asarray(sphere.vertices))
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - 0.5 * (lo + hi)) * (SIZE_M / (hi - lo))
    mesh = trimesh.Trimesh(v, sphere.faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    return mesh


if __name__ == "__main__":
    heart = make_heart()
    heart.export(OUT)
    print(
        f"{OUT}: {len(heart.faces)} faces, {len(heart.vertices)} vertices, "
        f"extents {np.round(heart.extents * 1e3, 2)} mm, volume {heart.volume * 1e6:.2f} cm³"
    )
