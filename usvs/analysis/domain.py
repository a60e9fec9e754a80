"""The convergence domain on the CT-like organs: five against six features, exact against estimated L̂.

Paired sweep trials (`usvs.analysis.sweep`, geometric imaging) on the shipped CT-like organs (``kidney``,
``liver``: scenes usvs/scenes/kidney.yaml, liver.yaml, and their six-feature scenes when shipped), from
starts at fixed offset levels: a translation of exactly `Level.position_mm` in a uniformly random
direction and a rotation of exactly `Level.angle_deg` about a uniformly random axis, both in the desired
probe frame {s*}. Trial j of an organ draws its directions once; every cell (feature set × interaction
model) and every level uses them (paired trials). Success:

- five features: the run converged (the scene's tolerance on the scaled error norm) with no limit violation
  (`clean`);
- six features: the final probe pose within `POSE_TOLERANCE_MM` and `POSE_TOLERANCE_DEG` of the desired one
  (`pose_reached`), whatever the image error.

.. code-block:: python

    from usvs.analysis.domain import run_domain, must_show_table
    records = run_domain(trials=4, levels=(LEVELS[0],))
    rows = must_show_table(records, LEVELS[0])
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from usvs.analysis.sweep import DEFAULT_RATES, FIVE_FEATURES, SweepConfig, make_specs, run_batch
from usvs.analysis.sweep_stats import wilson_interval

DOMAIN_ORGANS: tuple[str, ...] = ("kidney", "liver")
#: (feature set, interaction model) cells: "boundary" is the exact L (true normals), "estimated" the model-free L̂.
CELLS: tuple[tuple[str, str], ...] = (("paper", "boundary"), ("paper", "estimated"),
                                      ("paper_chi", "boundary"), ("paper_chi", "estimated"))
CELL_LABELS = {("paper", "boundary"): "5 features, exact L", ("paper", "estimated"): "5 features, estimated L̂",
               ("paper_chi", "boundary"): "6 features, exact L", ("paper_chi", "estimated"): "6 features, estimated L̂"}
POSE_TOLERANCE_MM, POSE_TOLERANCE_DEG = 1.0, 1.0


@dataclass(frozen=True)
class Level:
    """An initial offset level: translation (mm) and rotation (degrees), each in a random direction."""

    position_mm: float
    angle_deg: float

    @property
    def label(self) -> str:
        return f"{self.position_mm:g} mm / {self.angle_deg:g}°"


#: The must-show level first (5 mm / 10°), then larger starts for the domain figure.
LEVELS: tuple[Level, ...] = (Level(2.5, 5.0), Level(5.0, 10.0), Level(10.0, 15.0), Level(15.0, 20.0))
MUST_SHOW = Level(5.0, 10.0)


def level_config(level: Level, duration_s: float, seed: int = 0) -> SweepConfig:
    """The sweep configuration of one offset level (fixed magnitudes, the scenes' gain and tolerance)."""
    p, a = level.position_mm * 1e-3, math.radians(level.angle_deg)
    return SweepConfig(duration_s=duration_s, gain=None, tolerance=None, convergence_frames=None,
                       rates=DEFAULT_RATES, max_position_m=p, max_angle_rad=a, axes_error=0.0,
                       orientation_error_rad=0.0, position_error_m=0.0, seed=seed, min_position_m=p, min_angle_rad=a)


def violated(record: dict) -> bool:
    """Whether a valid trial counted a speed, joint-speed or joint limit violation."""
    return bool(record.get("speed_limit_violations") or record.get("joint_speed_limit_violations")
                or record.get("joint_limit_violations"))


def clean(record: dict) -> bool:
    """Five-feature success: converged and no limit violated."""
    return bool(record["valid"] and record["converged"] and not violated(record))


def pose_reached(record: dict) -> bool:
    """Six-feature success: the final probe pose within (`POSE_TOLERANCE_MM`, `POSE_TOLERANCE_DEG`)."""
    return bool(record["valid"] and record.get("final_position_error_mm") is not None
                and record["final_position_error_mm"] <= POSE_TOLERANCE_MM
                and record["final_angle_error_deg"] <= POSE_TOLERANCE_DEG)


def success(record: dict) -> bool:
    """`clean` for five features, `pose_reached` for six."""
    return clean(record) if record.get("features", FIVE_FEATURES) == FIVE_FEATURES else pose_reached(record)


def run_domain(organs: Sequence[str] = DOMAIN_ORGANS, cells: Sequence[tuple[str, str]] = CELLS,
               levels: Sequence[Level] = LEVELS, trials: int | Sequence[int] = 10, duration_s: float = 20.0,
               seed: int = 0, progress: Callable[[dict], None] | None = None) -> list[dict]:
    """Every trial record (`usvs.analysis.sweep.run_trial`, serial in this process) with its level's
    ``level_position_mm`` and ``level_angle_deg``; trials: per level, or one count for all levels."""
    counts = [trials] * len(levels) if isinstance(trials, int) else list(trials)
    feature_sets = tuple(dict.fromkeys(f for f, _ in cells))
    models = tuple(dict.fromkeys(m for _, m in cells))
    records = []
    for level, n in zip(levels, counts, strict=True):
        config = level_config(level, duration_s, seed)
        specs = [s for s in make_specs(config, organs, models, n, feature_sets) if (s.features, s.model) in cells]
        for spec in specs:
            record = run_batch([spec], config)[0]
            record.update(level_position_mm=level.position_mm, level_angle_deg=level.angle_deg)
            records.append(record)
            if progress is not None:
                progress(record)
    return records


def cell_rate(records: list[dict], organ: str, cell: tuple[str, str], level: Level) -> dict:
    """Success of one organ × cell × level: counts, rate, Wilson 95 % interval, invalid starts, violations."""
    sel = [r for r in records if r["organ"] == organ and (r.get("features", FIVE_FEATURES), r["model"]) == cell
           and r["level_position_mm"] == level.position_mm and r["level_angle_deg"] == level.angle_deg]
    valid = [r for r in sel if r["valid"]]
    k = sum(success(r) for r in valid)
    lo, hi = wilson_interval(k, len(valid))
    return {"organ": organ, "features": cell[0], "model": cell[1], "level": level.label, "trials": len(sel),
            "valid": len(valid), "successes": k, "rate": k / len(valid) if valid else None, "ci95": [lo, hi],
            "converged": sum(r["converged"] for r in valid), "with_violations": sum(violated(r) for r in valid),
            "chattering_deg_mean": (sum(r["chattering_deg"] for r in valid) / len(valid)) if valid else None}


def domain_table(records: list[dict], organs: Sequence[str] = DOMAIN_ORGANS,
                 cells: Sequence[tuple[str, str]] = CELLS, levels: Sequence[Level] = LEVELS) -> list[dict]:
    """`cell_rate` of every organ × cell × level present in the records."""
    present = {(r["level_position_mm"], r["level_angle_deg"]) for r in records}
    return [cell_rate(records, organ, cell, level) for level in levels if (level.position_mm, level.angle_deg)
            in present for organ in organs for cell in cells]


def _percent(row: dict | None) -> str:
    if row is None or row["rate"] is None:
        return "—"
    return f"{row['rate'] * 100:.0f} % ({row['successes']}/{row['valid']})"


def must_show_table(records: list[dict], level: Level = MUST_SHOW, organs: Sequence[str] = DOMAIN_ORGANS) -> str:
    """The issue's table at one level: per organ, five-feature exact / estimated converged with zero violations,
    six-feature estimated (and exact) within 1 mm / 1°, each as percent (successes/valid trials)."""
    rows = {(r["organ"], r["features"], r["model"]): r for r in domain_table(records, organs, CELLS, (level,))}
    head = (f"| organ ({level.label}) | 5 f. exact: converged, 0 violations | 5 f. estimated: converged, "
            f"0 violations | 6 f. estimated: ≤ 1 mm / 1° | 6 f. exact: ≤ 1 mm / 1° |")
    lines = [head, "|" + "---|" * 5]
    for organ in organs:
        cols = [_percent(rows.get((organ, f, m))) for f, m in CELLS[:2] + (CELLS[3], CELLS[2])]
        lines.append(f"| {organ} | " + " | ".join(cols) + " |")
    return "\n".join(lines)


def plot_domain(records: list[dict], path: str, organs: Sequence[str] = DOMAIN_ORGANS,
                cells: Sequence[tuple[str, str]] = CELLS, levels: Sequence[Level] = LEVELS) -> None:
    """Success rate (with Wilson 95 % bars) against the initial offset level: one panel per organ, one line per
    cell (five features: converged with no violation; six: pose within 1 mm / 1°). Writes a PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    present = [lv for lv in levels if any(r["level_position_mm"] == lv.position_mm
                                          and r["level_angle_deg"] == lv.angle_deg for r in records)]
    fig, axes = plt.subplots(1, len(organs), figsize=(5.2 * len(organs), 4.0), sharey=True, squeeze=False)
    x = list(range(len(present)))
    for ax, organ in zip(axes[0], organs, strict=True):
        counts: list[int] = []
        for i, cell in enumerate(cells):
            rows = [cell_rate(records, organ, cell, lv) for lv in present]
            keep = [(xi + 0.06 * (i - 1.5), r) for xi, r in zip(x, rows, strict=True) if r["rate"] is not None]
            if not keep:
                continue
            xs, ys = [k[0] for k in keep], [100 * k[1]["rate"] for k in keep]
            err = [[100 * (k[1]["rate"] - k[1]["ci95"][0]) for k in keep],
                   [100 * (k[1]["ci95"][1] - k[1]["rate"]) for k in keep]]
            counts.extend(k[1]["valid"] for k in keep)
            ax.errorbar(xs, ys, yerr=err, marker="os^v"[i], capsize=3, linestyle="-" if cell[0] == "paper" else "--",
                        label=CELL_LABELS[cell])
        ax.set_xticks(x, [lv.label for lv in present])
        counts = counts or [0]
        span = f"{min(counts)}–{max(counts)}" if min(counts) != max(counts) else f"{counts[0]}"
        ax.set_title(f"{organ} (CT-like): {span} valid paired trials per point")
        ax.set_xlabel("initial offset (random directions)")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success (%), Wilson 95 % bars\n5 f.: converged, 0 violations · 6 f.: pose ≤ 1 mm / 1°")
    axes[0][-1].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
