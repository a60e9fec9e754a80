"""Conditioning of the 6×6 L̂ with each candidate sixth feature (`usvs.analysis.sixth_feature`), on random
cuts of the shipped meshes and of their reference shapes.

L is the exact boundary form of the moments (`usvs.vision.interaction.boundary_moment_rows`, true normals)
chained with ∂s6/∂m (central differences in dimensionless moments), so every candidate is treated alike.
Each candidate's unit is chosen so that its median row norm equals that of l1 per 1 mm (pooled over the
reference shapes). Columns: the probe twist (m/s, rad/s); `COLUMN_SCALE` makes them (1 mm, 1°).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import trimesh

from usvs.analysis.cuts import is_single_loop, min_section_area, random_cut
from usvs.analysis.egg_surface import exact_egg_section
from usvs.analysis.sixth_feature import INDICES, NAMES, ORDER, candidate_gradients
from usvs.imaging.organs import egg_mesh, half_extents, heart_mesh
from usvs.imaging.section import section
from usvs.vision.features import SCALE
from usvs.vision.features6 import SCALE6, boundary_interaction6
from usvs.vision.interaction import boundary_interaction, boundary_moment_rows
from usvs.vision.moments import polygon_moments

COLUMN_SCALE = np.array([1e-3] * 3 + [math.radians(1.0)] * 3)  # 1 mm, 1°
NEAR_SINGULAR_ROWS = 1e4
NEAR_SINGULAR_ROWS_COLUMNS = 1e3
#: Random cuts pass through points within this fraction of the half-extents.
CUT_DEPTH = 0.6


def fine_heart(frequency: int = 42) -> trimesh.Trimesh:
    """The heart surface of `usvs/models/make_heart.py` at a higher geodesic frequency (20·f² faces)."""
    from usvs.models.make_heart import make_heart

    return make_heart(frequency)


def rows_of_section(contour: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L5 (5, 6), candidate rows (C, 6)) of one section (contour (N, 2) m, normals (N, 3)), exact
    boundary form."""
    M = polygon_moments(contour, ORDER)
    Lm = boundary_moment_rows(contour, normals, INDICES)
    return boundary_interaction(contour, normals), candidate_gradients(M) @ Lm


def _reference_section(fine: trimesh.Trimesh | None, sMo: np.ndarray, inside_point: np.ndarray,
                       min_area: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(contour, normals) of the reference shape on the same cut: the fine mesh (None when unusable) or,
    without one, the analytic egg."""
    if fine is None:
        return exact_egg_section(sMo, inside_point)
    ref = section(fine, sMo)
    return (ref.contour, ref.normals) if is_single_loop(ref, min_area) else None


def collect(kind: str, n_cuts: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Rows on n_cuts valid cuts of a shipped mesh and its reference shape (same cuts).

    kind: "heart" (reference: frequency 42) or "egg" (reference: the analytic egg). A cut is valid when the
    plane cuts one loop of area ≥ 20 % of π·(the two smallest half-extents) in both. Returns stacks
    "L5", "L5_ref" (n, 5, 6), "rows", "rows_ref" (n, C, 6), "L6_chosen", "L6_chosen_ref" (n, 6, 6).
    """
    shipped, fine = (heart_mesh(), fine_heart()) if kind == "heart" else (egg_mesh(), None)
    ext = half_extents(shipped)
    min_area = min_section_area(ext)
    out: dict[str, list] = {"L5": [], "rows": [], "L5_ref": [], "rows_ref": [], "L6_chosen": [], "L6_chosen_ref": []}
    while len(out["L5"]) < n_cuts:
        sMo = random_cut(rng, ext, CUT_DEPTH)
        sec = section(shipped, sMo)
        if not is_single_loop(sec, min_area):
            continue
        ref = _reference_section(fine, sMo, sec.contour.mean(axis=0), min_area)
        if ref is None:
            continue
        for suffix, (P, n) in (("", (sec.contour, sec.normals)), ("_ref", ref)):
            L5, rows = rows_of_section(P, n)
            out["L5" + suffix].append(L5)
            out["rows" + suffix].append(rows)
            out["L6_chosen" + suffix].append(boundary_interaction6(P, n))
    return {k: np.array(v) for k, v in out.items()}


def conditions(L: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cond of diag(1/scale)·L (rows) and of diag(1/scale)·L·diag(COLUMN_SCALE) for a stack (n, 6, 6)."""
    rows = L / scale[:, None]
    return np.linalg.cond(rows), np.linalg.cond(rows * COLUMN_SCALE)


def condition_summary(cr: np.ndarray, crc: np.ndarray) -> dict[str, float]:
    """Median, p90 and near-singular fraction of the row-scaled conditions `cr` (n,), median and fraction of
    the row- and column-scaled ones `crc` (n,)."""
    return {
        "median_rows": float(np.median(cr)),
        "p90_rows": float(np.percentile(cr, 90)),
        "near_singular_rows": float(np.mean(cr > NEAR_SINGULAR_ROWS)),
        "median_rows_columns": float(np.median(crc)),
        "near_singular_rows_columns": float(np.mean(crc > NEAR_SINGULAR_ROWS_COLUMNS)),
    }


def relative_row_error(rows: np.ndarray, ref: np.ndarray) -> float:
    """Median over cuts of ‖row − row_ref‖/‖row_ref‖ (rows (n, 6))."""
    return float(np.median(np.linalg.norm(rows - ref, axis=1) / np.linalg.norm(ref, axis=1)))


def _labels(data: dict[str, dict[str, np.ndarray]]) -> Iterator[tuple[str, dict[str, np.ndarray], str, str]]:
    """(kind, data of the kind, key suffix, label) for the shipped mesh and the reference of each kind."""
    for kind, d in data.items():
        for suffix, label in (("", kind), ("_ref", f"{kind} ref")):
            yield kind, d, suffix, label


def study(data: dict[str, dict[str, np.ndarray]]) -> dict:
    """Units, conditioning per shape and facet error for every candidate (data: `collect` per kind)."""
    l1_norm = np.median(np.concatenate([np.linalg.norm(d["L5_ref"][:, 3], axis=1) for d in data.values()]))
    l1_norm /= SCALE[3]
    out = {}
    for c, name in enumerate(NAMES):
        ref_rows = np.concatenate([d["rows_ref"][:, c] for d in data.values()])
        unit = float(np.median(np.linalg.norm(ref_rows, axis=1)) / l1_norm)
        scale = np.append(SCALE, unit)
        entry: dict = {"unit": unit}
        for kind, d, suffix, label in _labels(data):
            L = np.concatenate([d["L5" + suffix], d["rows" + suffix][:, c : c + 1]], axis=1)
            entry[label] = condition_summary(*conditions(L, scale))
            if suffix:
                entry[f"{kind} facet_error"] = relative_row_error(d["rows"][:, c], d["rows_ref"][:, c])
        out[name] = entry
    return out


def five_feature_conditions(data: dict[str, dict[str, np.ndarray]]) -> dict[str, float]:
    """Median cond of the 5×6 row-scaled L5 (the reference: rank 5)."""
    return {label: float(np.median(np.linalg.cond(d["L5" + suffix] / SCALE[:, None])))
            for _, d, suffix, label in _labels(data)}


def chosen_check(data: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, float]]:
    """Conditioning of `usvs.vision.features6.boundary_interaction6` with SCALE6 (the shipped feature and unit)."""
    return {label: condition_summary(*conditions(d["L6_chosen" + suffix], SCALE6))
            for _, d, suffix, label in _labels(data)}
