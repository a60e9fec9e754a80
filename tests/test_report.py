"""Tests for usvs.output.report: the four-panel PNG, the feature table and the run's label."""

from __future__ import annotations

import subprocess
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest

from usvs.geometry import pose_from_rotvec
from usvs.output.report import ReportError, RunLabel, print_table, reached_contour, write_figure
from usvs.sim.trace import FrameRecord

S_INITIAL = np.array([0.008, 0.045, 0.6, 0.02, 4e-4])
S_STAR = np.array([-0.003, 0.035, -0.2, 0.014, 2.5e-4])


def ellipse_of(s: np.ndarray, n: int = 80) -> np.ndarray:
    """Contour (n, 2) of the ellipse with features s = (xg, yg, α, l1, a)."""
    A = s[3]
    B = s[4] / (np.pi * A)
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, si = np.cos(s[2]), np.sin(s[2])
    return np.c_[A * np.cos(th), B * np.sin(th)] @ np.array([[c, si], [-si, c]]) + s[:2]


def make_frames(n: int = 60, lost: tuple[int, ...] = (20, 21)) -> list[FrameRecord]:
    """An exponentially converging run (gain 1.5) with a couple of lost frames."""
    frames = []
    for i in range(n):
        t = 0.04 * i
        k = np.exp(-1.5 * t)
        s = S_STAR + (S_INITIAL - S_STAR) * k
        gone = i in lost
        position = [0.4 + 0.03 * (1 - k), 0.1, 0.3 + 0.01 * (1 - k)]
        frames.append(FrameRecord(
            index=i, t=t, wMs=pose_from_rotvec(position, [0.1 * (1 - k), 0, 0]),
            wMo=np.eye(4), q=np.zeros(6), contour=None if gone else ellipse_of(s),
            s=np.full(5, np.nan) if gone else s, error=np.full(5, np.nan) if gone else s - S_STAR,
            error_norm=np.nan if gone else 1.0, twist=np.linspace(-1.0, 1.0, 6) * 1e-2 * k,
            measured_twist=np.zeros(6), condition=np.nan if gone else 4.0,
        ))
    return frames


def color_fraction(img: np.ndarray, rgb) -> float:
    """Fraction of pixels within 25/255 of colour rgb (0–255)."""
    return float(np.mean(np.all(np.abs(img[..., :3] - np.asarray(rgb) / 255.0) < 25 / 255.0, axis=-1)))


def test_write_figure_writes_a_png_of_the_expected_size_with_the_contours(tmp_path):
    frames = make_frames()
    path = write_figure(frames, tmp_path / "out" / "figure.png", contour_initial=frames[0].contour,
                        contour_star=ellipse_of(S_STAR), title="test — converged", probe_star=[0.43, 0.1, 0.31],
                        dpi=60)
    assert path.exists()
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.shape[:2] == (round(8.5 * 60), round(11 * 60))
    # The initial (tab:green) and desired (tab:red) contours are drawn; the page is not blank.
    assert color_fraction(img, (44, 160, 44)) > 1e-4
    assert color_fraction(img, (214, 39, 40)) > 1e-4
    assert color_fraction(img, (255, 255, 255)) < 0.98


def test_write_figure_handles_a_run_that_never_saw_the_section(tmp_path):
    frames = make_frames(n=5, lost=tuple(range(5)))
    assert reached_contour(frames) is None
    path = write_figure(frames, tmp_path / "f.png", contour_initial=None, contour_star=ellipse_of(S_STAR),
                        title="lost", dpi=40)
    assert mpimg.imread(path).shape[:2] == (round(8.5 * 40), round(11 * 40))
    with pytest.raises(ReportError):
        write_figure([], tmp_path / "g.png", contour_initial=None, contour_star=ellipse_of(S_STAR), title="x")


def test_reached_contour_is_the_last_one_seen():
    frames = make_frames(n=10, lost=(9,))
    np.testing.assert_array_equal(reached_contour(frames), frames[8].contour)


def test_print_table_shows_values_in_mm_deg_mm2_and_wraps_alpha():
    s_final = np.array([0.0011, 0.0349, np.deg2rad(89.0), 0.0141, 2.52e-4])
    s_star = np.array([0.001, 0.035, np.deg2rad(-89.0), 0.014, 2.5e-4])
    table = print_table(S_INITIAL, s_final, s_star, "converged")
    lines = table.splitlines()
    assert lines[0] == "status: converged"
    rows = {line.split()[0]: line for line in lines[2:]}
    assert set(rows) == {"xg", "yg", "alpha", "l1", "a"}
    assert "(mm)" in rows["xg"] and "(deg)" in rows["alpha"] and "(mm^2)" in rows["a"]

    def numbers(row: str) -> list[float]:
        return [float(x) for x in row.split(")", 1)[1].split()]

    np.testing.assert_allclose(numbers(rows["xg"]), [8.0, 1.1, 1.0, 0.1], atol=5e-4)
    np.testing.assert_allclose(numbers(rows["alpha"]), [np.degrees(0.6), 89.0, -89.0, -2.0], atol=5e-4)
    np.testing.assert_allclose(numbers(rows["a"]), [400.0, 252.0, 250.0, 2.0], atol=5e-4)
    lost = print_table(S_INITIAL, np.full(5, np.nan), s_star, "target_lost")
    assert lost.splitlines()[0] == "status: target_lost"
    assert lost.count("—") == 10  # final and error columns of the five rows


def title_lines(path) -> int:
    """Lines of the centred title: runs of rows with dark pixels at the top of the page's middle tenth (between the
    panels' own titles)."""
    img = mpimg.imread(path)
    h, w = img.shape[:2]
    band = img[: int(0.12 * h), int(0.45 * w): int(0.55 * w), :3].mean(axis=2) < 0.5
    inked = band.any(axis=1).astype(int)
    return int(np.count_nonzero(np.diff(np.r_[0, inked]) == 1))


def test_run_label_of_a_scene_with_overrides_and_the_figure_title_says_it(tmp_path):
    from usvs.resources import SCENES_DIR
    from usvs.scene import load_scene

    overrides = {"servo.interaction": "boundary", "servo.gain": 2.5, "seed": 4}
    scene = load_scene(SCENES_DIR / "tiny" / "bmode_short.yaml", overrides)
    label = RunLabel.of(scene, overrides)
    assert (label.scene, label.interaction, label.features, label.imaging) == (scene.name, "boundary", "paper",
                                                                                "bmode")
    assert label.setup == "L̂ boundary · features paper · bmode imaging"
    assert label.setup_text("L^").startswith("L^ boundary")
    assert label.overrides_text == "servo.interaction=boundary, servo.gain=2.5, seed=4"
    assert label.details == [label.setup, f"overrides: {label.overrides_text}"]
    assert label.title("converged") == (f"{scene.name}: converged — {label.setup}\n"
                                        f"overrides: {label.overrides_text}")
    bare = RunLabel.of(load_scene(SCENES_DIR / "tiny" / "ellipsoid_short.yaml"))
    assert bare.overrides == () and bare.details == ["L̂ paper · features paper · geometric imaging"]
    assert bare.title() == f"{bare.scene} — {bare.setup}"
    assert RunLabel("s", "paper", "paper", "geometric", (("probe.x", [1, 2]), ("flag", True))).overrides_text \
        == "probe.x=[1, 2], flag=true"
    frames = make_frames(n=20)
    figure = {"contour_initial": frames[0].contour, "contour_star": ellipse_of(S_STAR), "title": "x: converged",
              "dpi": 80}
    assert title_lines(write_figure(frames, tmp_path / "plain.png", **figure)) == 1
    assert title_lines(write_figure(frames, tmp_path / "bare.png", label=bare, **figure)) == 2
    assert title_lines(write_figure(frames, tmp_path / "label.png", label=label, **figure)) == 3


def test_report_imports_without_matplotlib():
    """The label and the table come without matplotlib (only write_figure imports it)."""
    code = "import sys, usvs.output.report, usvs.output.record; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
