"""The dashboard seen in a real browser: a run with `--viz serve`, the web-viewer URL it prints loaded in headless
Chromium (Debian's package: .ci/run installs it), and the screenshot checked for what the panels draw: every
agent's colour, along lines, not only a recording that parses."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from voltswarm.viz.dashboard import colours

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium")
SHOT = ROOT / "docs/concepts/dashboard-browser.png"  # the picture docs/concepts/dashboard.md shows (written by this test)


def _agent_pixels(png: Path, tol: int = 40) -> list[int]:
    """For each agent's colour, how many pixels of the screenshot are within `tol` of it."""
    img = np.asarray(Image.open(png).convert("RGB"), dtype=int)
    return [int((np.abs(img - rgb.astype(int)).max(axis=2) <= tol).sum()) for rgb in colours(4)]


def _screenshot_when_drawn(url: str, shot: Path, timeout_s: float = 150.0) -> list[int]:
    """Load `url` in headless Chromium (Debian's, driven by Playwright; software WebGL) and take screenshots every
    2 s until every agent's colour is drawn or timeout_s passes (the viewer's wasm bundle compiles first): the
    agents' pixel counts of the last one."""
    from playwright.sync_api import sync_playwright

    args = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"]
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=args)
        try:
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            page.goto(url)
            deadline = time.monotonic() + timeout_s
            while True:
                page.wait_for_timeout(2000)
                page.screenshot(path=str(shot))
                pixels = _agent_pixels(shot)
                if all(n >= 100 for n in pixels) or time.monotonic() > deadline:
                    return pixels
        finally:
            browser.close()


@pytest.mark.slow
def test_the_web_viewer_of_a_served_run_draws_the_dashboard_in_headless_chromium(tmp_path: Path):
    assert CHROMIUM is not None, "headless Chromium is needed (Debian: apt-get install chromium; .ci/run installs it)"
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "voltswarm", "run", "paper-s2", "--engine", "inprocess",
                             "--set", "scenario.duration_s=2", "--set", "expect=[]", "--viz", "serve", "--out", str(out),
                             "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        url, seen = None, []
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = proc.stderr.readline() if proc.stderr is not None else ""
            seen.append(line)
            if m := re.search(r"dashboard stays open at (http://127\.0\.0\.1:\d+/\S+)", line):
                url = m.group(1)  # the run is over: every sample is in the viewer
            elif not line and proc.poll() is not None:
                break
        assert url is not None, "".join(seen)
        shot = tmp_path / "shot.png"
        pixels = _screenshot_when_drawn(url.rstrip(":"), shot)
        assert all(n >= 100 for n in pixels), pixels  # each agent's lines drawn in its colour
        if os.environ.get("VOLTSWARM_KEEP_SHOT"):
            shutil.copy(shot, SHOT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)  # the user's Ctrl-C: the viewer is stopped, the run ends
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
