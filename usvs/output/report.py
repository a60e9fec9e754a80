"""Static report of a run: the paper's four-panel figure (Figs 3 and 4), a feature table and the run's label.

`write_figure` draws, from the per-frame records (`usvs.sim.trace.FrameRecord`):
(a) the probe 3D trajectory (probe origin in {w}, cm) with start and end markers; (b) the
initial (green), desired (red) and reached (blue, dashed) section contours in the image plane
(cm, depth pointing down); (c) the feature errors against time in cm, cm, rad, cm and cm² (the paper's five; the run's
feature set in general), as the paper plots them; (d) the commanded probe twist against time (cm/s and rad/s).
`print_table` formats initial, final and desired features for the command line. `RunLabel` says what produced a
run (L̂ model, feature set, imaging mode, overrides) for the figure's title and the recording's view titles.
Matplotlib is imported by `write_figure` only, so the label and the table come without it.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from usvs.sim.trace import FrameRecord
from usvs.vision.feature_set import FeatureSet, PaperFeatures

if TYPE_CHECKING:
    from matplotlib.figure import Figure

CM = 100.0  # metres → centimetres

#: SI unit → (factor, unit) of the paper's plots (Figs 3, 4: cm, rad, cm²).
PAPER_PLOT_UNITS = {"m": (CM, "cm"), "rad": (1.0, "rad"), "m^2": (CM * CM, "cm²"), "1": (1.0, "")}
#: Feature names → math labels for the plots (others are shown as they are named).
FEATURE_LABELS = {"xg": "$x_g$", "yg": "$y_g$", "alpha": r"$\alpha$", "l1": "$l_1$", "a": "$a$", "chi": r"$\chi$"}
TWIST_LABELS = ("$v_x$ (cm/s)", "$v_y$ (cm/s)", "$v_z$ (cm/s)",
                r"$\omega_x$ (rad/s)", r"$\omega_y$ (rad/s)", r"$\omega_z$ (rad/s)")
SERIES_COLORS = ("tab:red", "tab:green", "tab:blue", "tab:orange", "tab:purple", "tab:brown")

FIGURE_SIZE_IN = (11.0, 8.5)
FIGURE_DPI = 150


class ReportError(ValueError):
    """The report cannot be made from the given frames."""


def _override_text(field: str, value: Any) -> str:
    """``field=value`` as typed after ``--set`` (strings bare, the rest as JSON: ``[1, 2]``, ``true``, ``null``)."""
    return f"{field}={value if isinstance(value, str) else json.dumps(value, default=str)}"


@dataclass(frozen=True)
class RunLabel:
    """What produced a run, for titles: the scene, the L̂ model, the feature set, the imaging mode and the overrides.

    Attributes:
        scene: the scene's name; interaction: ``servo.interaction`` (paper, boundary, estimated, …);
        features: ``servo.features`` (paper, paper_chi, …); imaging: ``imaging.mode`` (geometric, bmode, …);
        overrides: the command line's (field, value) pairs in their order (``--set``, ``--seed``, …).
    """

    scene: str
    interaction: str
    features: str
    imaging: str
    overrides: tuple[tuple[str, Any], ...] = ()

    @classmethod
    def of(cls, scene: Any, overrides: Mapping[str, Any] | Iterable[tuple[str, Any]] = ()) -> RunLabel:
        """The label of a validated `usvs.scene.Scene` run with `overrides` (a mapping or (field, value) pairs)."""
        pairs = overrides.items() if isinstance(overrides, Mapping) else overrides
        return cls(scene.name, scene.servo.interaction, scene.servo.features, scene.imaging.mode,
                   tuple((str(k), v) for k, v in pairs))

    @property
    def setup(self) -> str:
        """``L̂ paper · features paper · geometric imaging``."""
        return self.setup_text()

    def setup_text(self, matrix: str = "L̂") -> str:
        """The setup with the interaction matrix written `matrix` (the Rerun viewer's font wants ``L^``)."""
        return f"{matrix} {self.interaction} · features {self.features} · {self.imaging} imaging"

    @property
    def overrides_text(self) -> str:
        """``servo.gain=2, seed=3``, or ``""`` without overrides."""
        return ", ".join(_override_text(k, v) for k, v in self.overrides)

    @property
    def details(self) -> list[str]:
        """Lines under a title: the setup, then ``overrides: …`` when there are any."""
        return [self.setup, *([f"overrides: {self.overrides_text}"] if self.overrides else [])]

    def title(self, status: str | None = None) -> str:
        """``scene: status — L̂ … · features … · … imaging``, with a second line ``overrides: …`` when there are any."""
        head = self.scene if status is None else f"{self.scene}: {status}"
        return "\n".join([f"{head} — {self.setup}", *self.details[1:]])


def _closed(contour: np.ndarray) -> np.ndarray:
    """(N, 2) contour → (N + 1, 2) closed polyline."""
    c = np.asarray(contour, float)
    return np.vstack([c, c[:1]])


def reached_contour(frames: Sequence[FrameRecord]) -> np.ndarray | None:
    """Contour (N, 2) of the last frame that saw the section, or None if none did."""
    for rec in reversed(frames):
        if rec.contour is not None:
            return rec.contour
    return None


def _panel_trajectory(fig: Figure, spec, frames: Sequence[FrameRecord], probe_star: np.ndarray | None) -> None:
    ax = fig.add_subplot(spec, projection="3d")
    p = np.array([rec.wMs[:3, 3] for rec in frames]) * CM
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", lw=1.5, label="probe path")
    ax.scatter(*p[0], color="tab:green", s=40, marker="o", label="start", depthshade=False)
    ax.scatter(*p[-1], color="tab:blue", s=50, marker="s", label="end", depthshade=False)
    pts = p
    if probe_star is not None:
        star = np.asarray(probe_star, float) * CM
        ax.scatter(*star, color="tab:red", s=70, marker="*", label="desired", depthshade=False)
        pts = np.vstack([p, star])
    # Equal scales on the three axes, so the path's shape is true.
    centre = 0.5 * (pts.min(0) + pts.max(0))
    half = max(0.5 * float(np.max(pts.max(0) - pts.min(0))), 0.05)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_zlabel("z (cm)")
    ax.tick_params(labelsize=7)
    ax.set_title("(a) probe 3D trajectory (world, cm)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(-0.12, 1.0))


def _panel_contours(ax, contour_initial, contour_star, contour_reached) -> None:
    if contour_initial is not None:
        c = _closed(contour_initial) * CM
        ax.plot(c[:, 0], c[:, 1], color="tab:green", lw=1.6, label="initial")
    c = _closed(contour_star) * CM
    ax.plot(c[:, 0], c[:, 1], color="tab:red", lw=1.6, label="desired")
    if contour_reached is not None:
        c = _closed(contour_reached) * CM
        ax.plot(c[:, 0], c[:, 1], color="tab:blue", lw=1.6, ls="--", label="reached")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()  # depth down, as in the B-scan
    ax.set_xlabel("x (cm, lateral)")
    ax.set_ylabel("y (cm, depth)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("(b) image sections: initial, desired, reached", fontsize=10)


def _time_panel(ax, t: np.ndarray, series: np.ndarray, factors, labels, ylabel: str, title: str,
                dashed_from: int | None = None) -> None:
    """Columns of `series` (T, k) times `factors` against t, one labelled line each."""
    for k in range(series.shape[1]):
        dashed = dashed_from is not None and k >= dashed_from
        ax.plot(t, series[:, k] * factors[k], color=SERIES_COLORS[k % len(SERIES_COLORS)], lw=1.3,
                ls="--" if dashed else "-", label=labels[k])
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax.set_title(title, fontsize=10)


def _panel_errors(ax, t: np.ndarray, errors: np.ndarray, feature_set: FeatureSet) -> None:
    """The feature errors in the paper's plotting units (cm, rad, cm²; the paper's five: Figs 3c, 4c)."""
    plotted = [PAPER_PLOT_UNITS.get(unit, (1.0, unit)) for unit in feature_set.units]
    labels = [FEATURE_LABELS.get(name, name) + (f" ({unit})" if unit else "")
              for name, (_, unit) in zip(feature_set.names, plotted, strict=True)]
    units = ", ".join(unit or "1" for _, unit in plotted)
    _time_panel(ax, t, errors, [factor for factor, _ in plotted], labels, "feature error s − s*",
                f"(c) visual error ({units})")


def _panel_twist(ax, t: np.ndarray, twists: np.ndarray) -> None:
    _time_panel(ax, t, twists, (CM, CM, CM, 1.0, 1.0, 1.0), TWIST_LABELS, "probe velocity (cm/s, rad/s)",
                "(d) velocity applied to the probe (commanded twist, {s})", dashed_from=3)


def write_figure(
    frames: Sequence[FrameRecord],
    path: Path,
    *,
    contour_initial: np.ndarray | None,
    contour_star: np.ndarray,
    title: str,
    probe_star: np.ndarray | None = None,
    dpi: int = FIGURE_DPI,
    feature_set: FeatureSet | None = None,
    label: RunLabel | None = None,
) -> Path:
    """Write the paper's four-panel figure (Figs 3/4) as a PNG and return its path.

    Args:
        frames: the run's per-frame records, in time order (at least one).
        path: output ``.png`` (parent directories are created).
        contour_initial: (N, 2) initial section contour in {s}, metres (None if there was none).
        contour_star: (M, 2) desired section contour in {s}, metres.
        title: figure title (scene name, status, ...).
        probe_star: (3,) desired probe origin in {w}, metres, marked on panel (a) if given.
        dpi: resolution; the figure is 11 × 8.5 in (1650 × 1275 px at the default 150 dpi).
        feature_set: the features of `FrameRecord.error`; default the paper's five.
        label: what produced the run: its L̂ model, feature set, imaging mode and overrides are added below
            `title` (one or two more lines).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if len(frames) == 0:
        raise ReportError("write_figure needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t = np.array([rec.t for rec in frames], float)
    errors = np.array([rec.error for rec in frames], float)
    twists = np.array([rec.twist for rec in frames], float)

    fig = plt.figure(figsize=FIGURE_SIZE_IN, dpi=dpi)
    try:
        extra_lines = len(label.details) if label is not None else 0  # the title's lines below `title`
        grid = fig.add_gridspec(2, 2, left=0.07, right=0.98, bottom=0.07, top=0.9 - 0.03 * extra_lines, wspace=0.22,
                                hspace=0.32)
        _panel_trajectory(fig, grid[0, 0], frames, probe_star)
        _panel_contours(fig.add_subplot(grid[0, 1]), contour_initial, contour_star, reached_contour(frames))
        _panel_errors(fig.add_subplot(grid[1, 0]), t, errors, feature_set or PaperFeatures())
        _panel_twist(fig.add_subplot(grid[1, 1]), t, twists)
        fig.suptitle(title if label is None else "\n".join([title, *label.details]),
                     fontsize=12 if label is None else 10)
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def print_table(s_initial: np.ndarray, s_final: np.ndarray, s_star: np.ndarray, status: str,
                feature_set: FeatureSet | None = None) -> str:
    """Human-readable table of initial, final and desired features (k,) and the final error.

    One row per feature of `feature_set` (default the paper's five), in its display unit (mm, deg, mm²,
    …); the error column is s_final − s* with angles wrapped into (−π/2, π/2]. NaN (a lost section)
    prints as "—".
    """
    feature_set = feature_set or PaperFeatures()
    s_initial, s_final, s_star = (np.asarray(v, float) for v in (s_initial, s_final, s_star))
    error = feature_set.error(s_final, s_star)
    rows = feature_set.display()
    factors = np.array([factor for _, factor, _ in rows])
    columns = [v * factors for v in (s_initial, s_final, s_star, error)]

    def cell(x: float) -> str:
        return f"{x:>11.3f}" if np.isfinite(x) else f"{'—':>11}"

    lines = [f"status: {status}",
             f"{'feature':<14}{'initial':>11}{'final':>11}{'desired':>11}{'final err':>11}"]
    for k, (name, _, unit) in enumerate(rows):
        label = f"{name} ({unit})" if unit else name
        lines.append(f"{label:<14}" + "".join(cell(col[k]) for col in columns))
    return "\n".join(lines)
