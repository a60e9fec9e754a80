"""Conditioning of the 6×6 L̂ of each candidate sixth feature on random cuts of any organ kind (e.g. the CT-like
kidney and liver, which have no mirror plane), for choosing the sixth feature on those shapes.

The rows are those of `usvs.analysis.conditioning` (exact boundary form with the cut faces' normals, ∂s6/∂m by
central differences): L = [L5; row of s6] (6, 6). Each candidate's unit is refitted on the organs studied (its
median row norm equals that of l1 per 1 mm, pooled over them), so a candidate is not penalised for a unit chosen
on other shapes; the shipped χ is also reported with its own unit (`usvs.vision.features6.SCALE6`). Reported per
organ: the median and 90th percentile of cond(diag(1/scale)·L·diag(1 mm, 1°)) and the fraction above 1e3.
"""

from __future__ import annotations

import numpy as np

from usvs.analysis.conditioning import CUT_DEPTH, NEAR_SINGULAR_ROWS_COLUMNS, conditions, rows_of_section
from usvs.analysis.cuts import is_single_loop, min_section_area, random_cut
from usvs.analysis.sixth_feature import NAMES
from usvs.imaging.organs import build_organ_mesh, half_extents
from usvs.imaging.section import section
from usvs.scene import Organ
from usvs.vision.features import SCALE
from usvs.vision.features6 import SCALE6, boundary_interaction6

SHIPPED_CHI = "chi (shipped unit)"


def organ_rows(kind: str, n_cuts: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """On n_cuts random single-loop cuts of the organ kind's mesh (area ≥ 20 % of π·(the two smallest
    half-extents)): "L5" (n, 5, 6), candidate "rows" (n, C, 6) and the shipped six-feature "L6" (n, 6, 6)."""
    mesh = build_organ_mesh(Organ(type=kind, pose={"position_m": (0.0, 0.0, 0.0)}))
    ext = half_extents(mesh)
    min_area = min_section_area(ext)
    out: dict[str, list] = {"L5": [], "rows": [], "L6": []}
    while len(out["L5"]) < n_cuts:
        sec = section(mesh, random_cut(rng, ext, CUT_DEPTH))
        if not is_single_loop(sec, min_area):
            continue
        L5, rows = rows_of_section(sec.contour, sec.normals)
        out["L5"].append(L5)
        out["rows"].append(rows)
        out["L6"].append(boundary_interaction6(sec.contour, sec.normals))
    return {k: np.array(v) for k, v in out.items()}


def _summary(crc: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(crc)), "p90": float(np.percentile(crc, 90)),
            "near_singular": float(np.mean(crc > NEAR_SINGULAR_ROWS_COLUMNS))}


def organ_conditioning(kinds: tuple[str, ...] = ("kidney", "liver"), n_cuts: int = 150, seed: int = 0) -> dict:
    """{candidate: {"unit": refitted unit, kind: `_summary`}} plus `SHIPPED_CHI`, sorted by the mean over the
    organs of the median condition (best first)."""
    rng = np.random.default_rng(seed)
    data = {kind: organ_rows(kind, n_cuts, rng) for kind in kinds}
    l1_norm = np.median(np.concatenate([np.linalg.norm(d["L5"][:, 3], axis=1) for d in data.values()])) / SCALE[3]
    out: dict[str, dict] = {SHIPPED_CHI: {"unit": float(SCALE6[5])}}
    for kind, d in data.items():
        out[SHIPPED_CHI][kind] = _summary(conditions(d["L6"], SCALE6)[1])
    for c, name in enumerate(NAMES):
        rows = np.concatenate([d["rows"][:, c] for d in data.values()])
        unit = float(np.median(np.linalg.norm(rows, axis=1)) / l1_norm)
        scale = np.append(SCALE, unit)
        out[name] = {"unit": unit}
        for kind, d in data.items():
            L = np.concatenate([d["L5"], d["rows"][:, c : c + 1]], axis=1)
            out[name][kind] = _summary(conditions(L, scale)[1])
    order = sorted(out, key=lambda n: np.mean([out[n][k]["median"] for k in kinds]))
    return {name: out[name] for name in order}
