"""Open a recording in Rerun's web viewer in a real, headless browser and save a screenshot.

    python -m usvs.output.viewer_check [RECORDING.rrd] [--out docs/viewer.png] [--size 1400x900]

Without a recording, the default scene is run first (``python -m usvs.run --out <temporary folder>``) and its
``recording.rrd`` is shown. The recording is served on the loopback interface only by the ``rerun`` executable of
rerun-sdk (``rerun --serve-web FILE --bind 127.0.0.1``: a gRPC proxy holding the file and the web viewer over
HTTP); Chromium, driven by selenium (the ``viewer`` extra) through Debian's ``chromium-driver``, opens the viewer
headless with software GL (SwiftShader through ANGLE).

The viewer has rendered when both contour colours of the image-plane view (`usvs.output.record.CURRENT_COLOR`,
`DESIRED_COLOR`) cover at least `MIN_CONTOUR_PIXELS` pixels each and two screenshots `SETTLE_S` apart are the same
(the viewer stopped loading and drawing); the check then saves the last one (PNG, optimised). Exit codes: 0 the
screenshot is saved; 1 the viewer did not render in time (the last screenshot is saved beside, ``*.failed.png``);
2 a tool is missing (chromium, chromedriver, selenium or rerun) or the arguments are bad, one line on stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import cv2
import numpy as np

from usvs.output.record import CURRENT_COLOR, DESIRED_COLOR

LOOPBACK = "127.0.0.1"
BROWSERS = ("chromium", "chromium-browser", "google-chrome")
DRIVERS = ("chromedriver",)
BROWSER_FLAGS = ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-gl=angle",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars",
                 "--force-device-scale-factor=1")
"""Headless Chromium with software GL: WebGL 2 through ANGLE on SwiftShader (no GPU, no display)."""
DEFAULT_SIZE = (1400, 900)
MIN_CONTOUR_PIXELS = 40
"""Pixels of each contour colour (within `COLOR_TOLERANCE` per channel) that show both contours are drawn."""
COLOR_TOLERANCE = 12
SETTLE_S = 3.0
TIMEOUT_S = 150.0
SERVER_START_S = 20.0


class ViewerCheckError(RuntimeError):
    """A tool the check needs is missing (the message says which and how to install it)."""


@dataclass(frozen=True)
class Tools:
    """Executables of the check: the browser, its driver and rerun."""

    browser: str
    driver: str
    rerun: str


def find_tools() -> Tools:
    """The browser, driver and ``rerun`` executables; raises `ViewerCheckError` naming the first missing one
    (selenium included)."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        raise ViewerCheckError("selenium is not installed (pip install 'usvs[viewer]')") from None
    browser = next((p for p in map(shutil.which, BROWSERS) if p), None)
    driver = next((p for p in map(shutil.which, DRIVERS) if p), None)
    rerun = shutil.which("rerun") or shutil.which("rerun", path=str(Path(sys.executable).parent))
    if browser is None or driver is None:
        raise ViewerCheckError("chromium or chromedriver not found (apt-get install -y chromium chromium-driver)")
    if rerun is None:
        raise ViewerCheckError("the rerun executable of rerun-sdk is not on PATH")
    return Tools(browser, driver, rerun)


def free_port() -> int:
    """A TCP port free on the loopback interface (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's address with the served recording's gRPC proxy as its ``url`` query (loopback)."""
    return f"http://{LOOPBACK}:{web_port}/?url={quote(f'rerun+http://{LOOPBACK}:{grpc_port}/proxy', safe='')}"


def _wait_for_port(port: int, process: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"rerun exited with code {process.returncode} before serving")
        with contextlib.suppress(OSError), socket.create_connection((LOOPBACK, port), timeout=0.5):
            return
        time.sleep(0.2)
    raise RuntimeError(f"rerun did not listen on {LOOPBACK}:{port} within {timeout_s:.0f} s")


@contextlib.contextmanager
def serve(recording: Path, rerun: str, log: Path) -> Iterator[str]:
    """Serve `recording` with ``rerun --serve-web`` on free loopback ports; yields the viewer's URL and stops the
    server (the process this started, by its id) on exit. The server's output goes to `log`."""
    web_port, grpc_port = free_port(), free_port()
    with open(log, "w") as out:
        process = subprocess.Popen(
            [rerun, "--serve-web", str(recording), "--bind", LOOPBACK, "--web-viewer-port", str(web_port),
             "--port", str(grpc_port), "--hide-welcome-screen"], stdout=out, stderr=subprocess.STDOUT,
            start_new_session=True)  # its own process group: the rerun wrapper and the viewer binary it starts
        try:
            _wait_for_port(web_port, process, SERVER_START_S)
            _wait_for_port(grpc_port, process, SERVER_START_S)
            yield viewer_url(web_port, grpc_port)
        finally:
            _stop_group(process)


def _stop_group(process: subprocess.Popen) -> None:
    """Stop the process group this check started (by its id): SIGTERM, a grace period, then SIGKILL for any
    process of the group still there (the viewer binary may outlive its wrapper)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=10)
    time.sleep(0.5)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    process.wait()


def color_pixels(image_bgr: np.ndarray, rgb: tuple[int, int, int], tolerance: int = COLOR_TOLERANCE) -> int:
    """Number of pixels of an (H, W, 3) BGR image within `tolerance` of `rgb` in every channel."""
    target = np.array(rgb[::-1], int)
    return int(np.count_nonzero(np.all(np.abs(image_bgr.astype(int) - target) <= tolerance, axis=2)))


def rendered(image_bgr: np.ndarray) -> bool:
    """Both contours (current green, desired red) are on screen."""
    return all(color_pixels(image_bgr, c) >= MIN_CONTOUR_PIXELS for c in (CURRENT_COLOR, DESIRED_COLOR))


@contextlib.contextmanager
def browser(tools: Tools, size: tuple[int, int]) -> Iterator[object]:
    """A headless Chromium driven by selenium, window `size` (width, height) px; quit on exit."""
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    options = Options()
    options.binary_location = tools.browser
    for flag in (*BROWSER_FLAGS, f"--window-size={size[0]},{size[1]}"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(tools.driver), options=options)
    try:
        driver.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",  # the page itself gets exactly `size`
                               {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False})
        yield driver
    finally:
        driver.quit()


def _screenshot(driver) -> np.ndarray | None:
    """The page as a BGR image, or None when the renderer is too busy to answer (software GL while loading)."""
    from selenium.common.exceptions import TimeoutException

    try:
        png = driver.get_screenshot_as_png()
    except TimeoutException:
        return None
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def wait_rendered(driver, url: str, timeout_s: float = TIMEOUT_S) -> tuple[bool, np.ndarray | None]:
    """Open `url` and wait until the viewer shows both contours and stops changing; (rendered, last BGR image)."""
    driver.get(url)
    deadline = time.monotonic() + timeout_s
    previous = None
    while time.monotonic() < deadline:
        time.sleep(SETTLE_S)
        image = _screenshot(driver)
        if image is None:
            continue
        if previous is not None and image.shape == previous.shape and rendered(image) \
                and np.array_equal(image, previous):
            return True, image
        previous = image
    return False, previous


def save_png(image_bgr: np.ndarray, path: Path) -> Path:
    """Write the screenshot as a maximally compressed PNG (parent folders are created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, data = cv2.imencode(".png", image_bgr, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError(f"cannot encode {path}")
    path.write_bytes(data.tobytes())
    return path


def check_recording(recording: Path, out: Path, size: tuple[int, int] = DEFAULT_SIZE,
                    timeout_s: float = TIMEOUT_S) -> bool:
    """Show `recording` in the web viewer and save its screenshot to `out` (``*.failed.png`` beside it when the
    viewer did not render in `timeout_s`); returns whether it rendered. Raises `ViewerCheckError` if a tool is
    missing."""
    tools = find_tools()
    with tempfile.TemporaryDirectory(prefix="usvs-viewer-") as tmp:
        with serve(Path(recording), tools.rerun, Path(tmp) / "rerun.log") as url, browser(tools, size) as driver:
            ok, image = wait_rendered(driver, url, timeout_s)
    if image is not None:
        save_png(image, out if ok else out.with_suffix(".failed.png"))
    return ok


def record_default_run(folder: Path) -> Path:
    """Run the default scene with the command line into `folder`; its ``recording.rrd``."""
    subprocess.run([sys.executable, "-m", "usvs.run", "--out", str(folder), "--quiet"], check=True)
    return folder / "recording.rrd"


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if not (320 <= width <= 4000 and 240 <= height <= 4000):
        raise argparse.ArgumentTypeError(f"size {text} outside 320x240 .. 4000x4000")
    return width, height


def main(argv: list[str] | None = None) -> int:
    """The command line; returns the exit code (module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m usvs.output.viewer_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("recording", nargs="?", type=Path, help="a .rrd file (default: record the default scene)")
    parser.add_argument("--out", type=Path, default=Path("viewer.png"), help="screenshot PNG (default viewer.png)")
    parser.add_argument("--size", type=_size, default=DEFAULT_SIZE, help="window size, e.g. 1400x900")
    parser.add_argument("--timeout", type=float, default=TIMEOUT_S, help="seconds to wait for the viewer")
    args = parser.parse_args(argv)
    if args.recording is not None and not args.recording.is_file():
        print(f"viewer_check: {args.recording}: no such recording", file=sys.stderr)
        return 2
    try:
        find_tools()
        with tempfile.TemporaryDirectory(prefix="usvs-run-") as tmp:
            recording = args.recording or record_default_run(Path(tmp))
            ok = check_recording(recording, args.out, args.size, args.timeout)
    except ViewerCheckError as err:
        print(f"viewer_check: {err}", file=sys.stderr)
        return 2
    target = args.out if ok else args.out.with_suffix(".failed.png")
    print(f"viewer_check: {'rendered' if ok else 'NOT rendered within the timeout'}; screenshot {target}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
