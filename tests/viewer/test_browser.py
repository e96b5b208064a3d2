"""Acceptance: the viewer in a real headless browser (Debian's chromium, driven by playwright).

Starts the viewer on a free port, waits for the scene, checks from screenshots that the
panorama and the eye view are drawn, presses Step and checks the eye view changed, finds the
controls by their labels, shows a bad checkpoint's error, then stops the server and checks the
port is free. Without chromium (or playwright) the test skips, unless EYERL_REQUIRE_BROWSER=1
(set by .ci/run), where it fails.
"""

from __future__ import annotations

import dataclasses
import io
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from eyerl.data import assets_dir
from eyerl.viewer import GazeViewer

from .conftest import port_is_free, small_config

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip
VIEWPORT = {"width": 960, "height": 640}  # small: software WebGL renders every pixel on the CPU
PANEL_PX = 420  # the GUI panel on the right; the 3D canvas is what lies left of it
BLUE_MARBLE = assets_dir() / "earth_blue_marble_1024x512.jpg"  # colourful everywhere


def _require_browser():
    why = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        why = "playwright is not installed (pip install -e '.[dev]')"
    if why is None and not (CHROMIUM.exists() or shutil.which("chromium")):
        why = f"no chromium at {CHROMIUM} (apt-get install -y chromium)"
    if why is not None:
        if os.environ.get("EYERL_REQUIRE_BROWSER") == "1":
            pytest.fail(f"the browser test must run here (EYERL_REQUIRE_BROWSER=1): {why}")
        pytest.skip(why)
    return sync_playwright


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.float64)


def _wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return
        time.sleep(0.25)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _scene_is_drawn(page) -> bool:
    """The 3D canvas shows the (colourful) panorama: mostly non-white, varied and coloured
    pixels; a blank viser canvas is a flat white background, its GUI grey and blue."""
    shot = _pixels(page.screenshot())
    canvas = shot[:, : VIEWPORT["width"] - PANEL_PX]
    not_white = (canvas.min(-1) < 235).mean()
    coloured = (canvas.max(-1) - canvas.min(-1) > 30).mean()
    return not_white > 0.6 and canvas.std() > 20 and coloured > 0.2


def test_viewer_in_a_headless_browser(tmp_path):
    sync_playwright = _require_browser()
    config = small_config()
    session = dataclasses.replace(config.session, panorama=BLUE_MARBLE)
    viewer = GazeViewer(dataclasses.replace(config, session=session)).start()
    port = viewer.port
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True
            )
            page = browser.new_page(viewport=VIEWPORT)
            page.goto(viewer.url)
            page.get_by_role("button", name="Step").wait_for(timeout=30_000)
            _wait_for(lambda: _scene_is_drawn(page), 60.0, "the panorama on the canvas")
            page.screenshot(path=str(tmp_path / "viewer.png"))

            # The eye view is drawn (a GUI image, not a blank one).
            eye_view = page.locator("xpath=//p[normalize-space()='eye view']/following::img[1]")
            before = _pixels(eye_view.screenshot())
            assert before.std() > 10, "the eye view image is blank"

            # Pressing Step changes the eye view (press again if the policy chose to stay).
            step = page.get_by_role("button", name="Step")
            changed = False
            for _ in range(3):
                n = viewer.last.step if viewer.last else 0
                step.click()
                _wait_for(
                    lambda n=n: viewer.last is not None and viewer.last.step > n, 20.0, "a step"
                )
                try:
                    _wait_for(
                        lambda: np.abs(_pixels(eye_view.screenshot()) - before).mean() > 2.0,
                        5.0, "the new eye view",
                    )  # fmt: skip
                    changed = True
                    break
                except AssertionError:
                    continue
            assert changed, "pressing Step did not change the eye view"

            # The controls exist, found by their labels in the DOM.
            buttons = page.eval_on_selector_all("button", "bs => bs.map(b => b.innerText.trim())")
            for name in ("Play", "Step", "Reset", "Load checkpoint", "↑", "←", "→", "↓"):
                assert name in buttons, f"no {name!r} button"
            text = page.inner_text("body")
            for label in (
                "Speed (steps/s)", "Deterministic actions", "Checkpoint", "Take over the eye",
                "Panorama", "Step (deg)", "Click on the sphere sets the target", "eye view",
                "foveal pyramid (fovea first)", "target view", "action probabilities",
            ):  # fmt: skip
                assert label in text, f"no {label!r} in the GUI"

            # A bad checkpoint shows an error in the GUI; the app keeps going.
            assert not viewer.load_checkpoint(tmp_path / "no_such_run")
            page.get_by_text("could not load checkpoint").first.wait_for(timeout=10_000)
            n = viewer.last.step
            step.click()
            _wait_for(lambda: viewer.last.step > n, 20.0, "a step after the error")
            browser.close()
    finally:
        viewer.stop()
    assert port_is_free(port), f"port {port} is still taken after stop()"
