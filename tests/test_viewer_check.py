"""Tests for usvs.output.viewer_check: the render test on images, the loopback URL, the command line's refusals;
and, with ``USVS_VIEWER_CHECK=1`` and Chromium, chromedriver and selenium installed, the real check of a tiny
run's recording in Rerun's web viewer (one to three minutes on software GL: out of the default suite)."""

from __future__ import annotations

import os
import subprocess
import sys
from urllib.parse import parse_qs, urlparse

import cv2
import numpy as np
import pytest

from usvs.output.record import CURRENT_COLOR, DESIRED_COLOR
from usvs.output.viewer_check import (
    MIN_CONTOUR_PIXELS,
    ViewerCheckError,
    color_pixels,
    find_tools,
    main,
    rendered,
    viewer_url,
)


def canvas(*rgb_lines: tuple[int, int, int]) -> np.ndarray:
    """A grey 200 × 300 BGR image with one anti-aliased ring per colour."""
    image = np.full((200, 300, 3), 240, np.uint8)
    for k, rgb in enumerate(rgb_lines):
        cv2.ellipse(image, (150, 100), (60 - 8 * k, 40 - 8 * k), 20, 0, 360, rgb[::-1], 2, cv2.LINE_AA)
    return image


def test_rendered_needs_both_contour_colours():
    assert rendered(canvas(CURRENT_COLOR, DESIRED_COLOR))
    assert not rendered(canvas(CURRENT_COLOR))
    assert not rendered(canvas(DESIRED_COLOR))
    assert not rendered(canvas((40, 40, 200), (200, 200, 40)))  # other colours do not count
    assert color_pixels(canvas(DESIRED_COLOR), DESIRED_COLOR) >= MIN_CONTOUR_PIXELS


def test_viewer_url_points_the_web_viewer_at_the_loopback_proxy():
    url = urlparse(viewer_url(9100, 9200))
    assert (url.scheme, url.hostname, url.port) == ("http", "127.0.0.1", 9100)
    (proxy,) = parse_qs(url.query)["url"]
    assert proxy == "rerun+http://127.0.0.1:9200/proxy"


def test_command_line_refuses_a_missing_recording_and_a_bad_size(tmp_path, capsys):
    assert main([str(tmp_path / "none.rrd")]) == 2
    assert "none.rrd: no such recording" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["--size", "10x10"])
    assert exc.value.code == 2


def _tools_present() -> bool:
    try:
        find_tools()
    except ViewerCheckError:
        return False
    return True


@pytest.mark.skipif(os.environ.get("USVS_VIEWER_CHECK") != "1" or not _tools_present(),
                    reason="slow browser check: set USVS_VIEWER_CHECK=1 (needs chromium, chromedriver, selenium)")
def test_a_tiny_run_renders_in_the_web_viewer(tmp_path):
    from usvs.resources import SCENES_DIR

    run = subprocess.run([sys.executable, "-m", "usvs.run", str(SCENES_DIR / "tiny" / "ellipsoid_short.yaml"),
                          "--out", str(tmp_path / "run"), "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    out = tmp_path / "viewer.png"
    check = subprocess.run([sys.executable, "-m", "usvs.output.viewer_check", str(tmp_path / "run" / "recording.rrd"),
                            "--out", str(out), "--size", "1200x800"], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr
    image = cv2.imread(str(out))
    assert image.shape == (800, 1200, 3) and rendered(image)
