"""CT-like organ meshes: an implicit shape → a binary label volume → marching cubes (the route of a segmentation).

A real organ mesh from CT or MR is the iso-surface of a label volume: every voxel is in or out, and
marching cubes at level ½ puts each vertex at the midpoint of a grid edge between an inside and an outside
voxel centre. The surface therefore shows the voxel staircase (terraces one pitch high), and every vertex
coordinate is a multiple of half the pitch along its axis. The generators (`make_kidney.py`,
`make_liver.py`) describe a shape by a signed function φ(p) (metres, < 0 inside, roughly a distance near
the surface) built from the pieces below, and `label_volume` + `marching_cubes_mesh` turn it into a mesh:

- `ellipsoid_field`: ≈ signed distance to a rotated, translated ellipsoid;
- `smooth_union`, `smooth_subtract`: polynomial smooth min/max (blend radius k, metres);
- `bumps`: a seeded sum of Gaussian bumps, so no shape has a mirror plane by accident.

Frames: the organ frame {o}; voxel centres lie on the grid pitch·(i, j, k) (metres), so a mesh's vertices
are multiples of pitch/2. The volume is padded by empty voxels so the surface is closed; the largest
connected component is kept and its cavities are filled (a segmentation has one piece and no voids).

Needs scikit-image (the optional extra ``anatomy``) to *generate*; the generated meshes are committed
as binary PLY files, so loading them needs only trimesh.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial.transform import Rotation

_CHUNK = 100_000  # points per evaluation of φ (bounds the memory of `bumps`)

Field = Callable[[np.ndarray], np.ndarray]
"""A signed shape function: points (N, 3) m in {o} → φ (N,) m, negative inside."""


@dataclass(frozen=True)
class LabelVolume:
    """A binary segmentation: labels[i, j, k] is True when the voxel centred at pitch·(i, j, k) + origin is inside.

    labels: (nx, ny, nz) bool; pitch_m: (3,) voxel size per axis (m); origin_m: (3,) centre of voxel (0, 0, 0),
    a whole multiple of the pitch (m).
    """

    labels: np.ndarray
    pitch_m: np.ndarray
    origin_m: np.ndarray


def ellipsoid_field(semi_axes_m, centre_m=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0)) -> Field:
    """φ of an ellipsoid with semi-axes (3,) m, centred at centre_m (3,) m and turned by the xyz Euler
    angles rotation_deg (3,): φ = (‖q/r‖ − 1)·‖q/r‖/‖q/r²‖ with q the point in the ellipsoid's axes (a bound
    of the signed distance, exact on the surface to first order)."""
    r = np.asarray(semi_axes_m, float)
    c = np.asarray(centre_m, float)
    R = Rotation.from_euler("xyz", rotation_deg, degrees=True).as_matrix()

    def field(points: np.ndarray) -> np.ndarray:
        q = (points - c) @ R  # rows: Rᵀ (p − c)
        k0 = np.linalg.norm(q / r, axis=1)
        k1 = np.linalg.norm(q / (r * r), axis=1)
        return (k0 - 1.0) * k0 / np.maximum(k1, 1e-12)

    return field


def smooth_union(a: Field, b: Field, k_m: float) -> Field:
    """φ of a ∪ b with the polynomial smooth minimum of blend radius k_m (m)."""

    def field(points: np.ndarray) -> np.ndarray:
        da, db = a(points), b(points)
        h = np.clip(0.5 + 0.5 * (db - da) / k_m, 0.0, 1.0)
        return db + (da - db) * h - k_m * h * (1.0 - h)

    return field


def smooth_subtract(a: Field, b: Field, k_m: float) -> Field:
    """φ of a minus b (a carved by b) with the polynomial smooth maximum of blend radius k_m (m)."""

    def field(points: np.ndarray) -> np.ndarray:
        da, db = a(points), -b(points)
        h = np.clip(0.5 - 0.5 * (db - da) / k_m, 0.0, 1.0)
        return db + (da - db) * h + k_m * h * (1.0 - h)

    return field


def bumps(base: Field, *, seed: int, count: int, box_m, height_m: float, width_m: float) -> Field:
    """φ of `base` with `count` seeded Gaussian bumps: φ − Σ hᵢ·exp(−‖p − cᵢ‖²/wᵢ²).

    Centres uniform in the box ±box_m/2 (3,) m, heights uniform in ±height_m (m, outward when positive),
    widths uniform in [width_m/2, width_m]; `numpy.random.default_rng(seed)` draws them in that order.
    """
    rng = np.random.default_rng(seed)
    half = 0.5 * np.asarray(box_m, float)
    centres = rng.uniform(-half, half, size=(count, 3))
    heights = rng.uniform(-height_m, height_m, size=count)
    widths = rng.uniform(0.5 * width_m, width_m, size=count)

    def field(points: np.ndarray) -> np.ndarray:
        d2 = ((points[:, None, :] - centres[None]) ** 2).sum(axis=2)
        return base(points) - (heights * np.exp(-d2 / widths**2)).sum(axis=1)

    return field


def solid_labels(inside: np.ndarray) -> np.ndarray:
    """The largest 6-connected component of a boolean voxel array (nx, ny, nz), its cavities filled (one piece,
    no voids, as a segmentation).

    Raises:
        ValueError: when no voxel is inside.
    """
    components, count = ndimage.label(inside)
    if count == 0:
        raise ValueError("the shape has no voxel inside the sampled box")
    largest = 1 + int(np.argmax(ndimage.sum_labels(inside, components, index=np.arange(1, count + 1))))
    return ndimage.binary_fill_holes(components == largest)


def label_volume(field: Field, half_size_m, pitch_m) -> LabelVolume:
    """Sample φ < 0 on the voxel centres pitch·(i, j, k) within ±half_size_m (3,) m, padded by two empty
    voxels; keep the largest 6-connected component and fill its cavities (`solid_labels`).

    Raises:
        ValueError: when the shape touches the sampled box (it would be cut open) or is empty.
    """
    pitch = np.broadcast_to(np.asarray(pitch_m, float), (3,)).copy()
    n_half = np.ceil(np.asarray(half_size_m, float) / pitch).astype(int) + 2
    axes = [np.arange(-n, n + 1) * p for n, p in zip(n_half, pitch, strict=True)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    values = np.concatenate([field(chunk) for chunk in np.array_split(grid, max(1, len(grid) // _CHUNK))])
    labels = solid_labels((values < 0.0).reshape(tuple(len(a) for a in axes)))
    border = np.ones_like(labels)
    border[2:-2, 2:-2, 2:-2] = False
    if (labels & border).any():
        raise ValueError("the shape reaches the border of the sampled box: enlarge half_size_m")
    return LabelVolume(labels, pitch, -n_half * pitch)


def marching_cubes_mesh(volume: LabelVolume) -> trimesh.Trimesh:
    """The iso-surface at level ½ of the label volume (scikit-image marching cubes, Lewiner), in {o}, metres.

    Vertices are midpoints of grid edges (multiples of pitch/2); faces are wound with outward normals.

    Raises:
        ValueError: if the surface is not a closed, consistently wound 2-manifold.
    """
    from skimage.measure import marching_cubes  # optional dependency: the extra "anatomy"

    verts, faces, _, _ = marching_cubes(volume.labels.astype(np.float32), level=0.5, spacing=tuple(volume.pitch_m),
                                        allow_degenerate=False)
    verts = verts.astype(float) + volume.origin_m
    # snap to the half-pitch lattice the level-½ midpoints lie on (float32 arithmetic in scikit-image)
    half = 0.5 * volume.pitch_m
    verts = np.round(verts / half) * half
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if mesh.volume < 0:
        mesh.invert()
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        raise ValueError("marching cubes gave an open or inconsistently wound surface")
    return mesh


def voxel_organ_mesh(field: Field, half_size_m, pitch_m) -> trimesh.Trimesh:
    """φ → label volume → marching-cubes mesh in {o}, metres (`label_volume`, `marching_cubes_mesh`)."""
    return marching_cubes_mesh(label_volume(field, half_size_m, pitch_m))


def export_organ(field: Field, half_size_m, pitches_m: dict[str, tuple[float, float, float]],
                 out_dir: Path) -> list[Path]:
    """Write ``out_dir/NAME.ply`` (binary PLY) of φ voxelised at each pitch (`voxel_organ_mesh`; pitches_m: file
    name → pitch (3,) m) and print one line per file; returns the paths."""
    paths = []
    for name, pitch in pitches_m.items():
        mesh = voxel_organ_mesh(field, half_size_m, pitch)
        path = Path(out_dir) / f"{name}.ply"
        mesh.export(path, encoding="binary")
        print(f"{path}: {len(mesh.faces)} faces, extents {np.round(mesh.extents * 1e3, 1)} mm, "
              f"volume {mesh.volume * 1e6:.1f} cm³, {path.stat().st_size / 1e6:.2f} MB")
        paths.append(path)
    return paths
