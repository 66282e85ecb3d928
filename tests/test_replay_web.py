"""`iu-tracks replay --web` in a real headless Chromium (Playwright driving Debian's chromium).

The page loads the web viewer from localhost, connects to the replay's gRPC server and shows the
recording; the test fails on any console error that is not the viewer's own attempt to reach the
internet (blocked here: update checks, telemetry, map tiles), and on a blank screenshot. The
screenshot is kept in tests/artifacts/ (gitignored).

CI: apt-get update && apt-get install -y chromium; pip install playwright (never `playwright install`).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import cv2
import numpy as np
import pytest

from test_replay_store import build_virat_store

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
REPO = Path(__file__).resolve().parents[1]
LOADED = 40.0  # pixel spread of the views once the replay is in (an empty viewer: ~20, a blank page: ~0)
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]


def _need_browser():
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("Playwright for Python is not installed (pip install playwright; no `playwright install`: "
                    "the test drives the system chromium)")
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no chromium at {CHROMIUM} (apt-get install -y chromium)")


def _free_port_pair() -> int:
    """A port P with P and P + 1 free (the web viewer and the replay's gRPC server)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = s.getsockname()[1]
        if p < 65000:
            try:
                with socket.socket() as s2:
                    s2.bind(("127.0.0.1", p + 1))
                return p
            except OSError:
                continue
    raise RuntimeError("no free pair of ports")


def _local(url: str) -> bool:
    host = urllib.parse.urlparse(url).hostname or ""
    return host in ("127.0.0.1", "localhost", "::1") or url.startswith(("data:", "blob:"))


def _busy(img: np.ndarray) -> float:
    """Spread of the pixel values: a blank page is ~0."""
    return float(img.astype(np.float32).std())


def test_web_viewer_shows_the_replay(tmp_path):
    _need_browser()
    from playwright.sync_api import sync_playwright

    store = tmp_path / "store"
    build_virat_store(store, second_camera=False)
    port = _free_port_pair()
    proc = subprocess.Popen([sys.executable, "-m", "iu_tracks", "replay", str(store), "--web", "--port", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            env={**os.environ, "RERUN_ANALYTICS": "false"})
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "replay_web.png"
    try:
        url = None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the command prints the URL once the data is served
            line = proc.stdout.readline()
            if not line:
                pytest.fail(f"iu-tracks replay --web exited ({proc.poll()}): {proc.stderr.read()}")
            if "serving the replay at " in line:
                url = line.split("serving the replay at ", 1)[1].split()[0]
                break
        assert url and url.startswith(f"http://127.0.0.1:{port}/")
        errors, blocked = [], []
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1024, "height": 640})

            def route(r):
                if _local(r.request.url):
                    r.continue_()
                else:  # the viewer's update check, telemetry, examples list, map tiles: no internet here
                    blocked.append(r.request.url)
                    r.abort("blockedbyclient")

            page.route("**/*", route)
            page.on("console", lambda m: m.type == "error" and errors.append(m.text))
            page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
            page.goto(url, wait_until="load", timeout=120_000)
            # wait for the recording: the empty viewer's panels spread ~20 grey levels; with the
            # replay's background, boxes, trails and bars the views spread 60+
            t_end = time.monotonic() + 150
            busy = 0.0
            while time.monotonic() < t_end and busy <= LOADED:
                time.sleep(3)
                page.screenshot(path=str(shot), timeout=120_000)
                busy = _busy(cv2.imread(str(shot))[60:520, 200:1024])
            browser.close()
        assert busy > LOADED, f"the screenshot {shot} shows no replay (pixel spread {busy:.1f}, expected > {LOADED})"
        ours = [e for e in errors if not (
            "net::ERR_BLOCKED_BY_CLIENT" in e or "Failed to fetch" in e or "walkers::io::fetch" in e)]
        assert not ours, f"console errors: {ours}"
        assert proc.poll() is None, "the server stopped before the test ended"
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        proc.stdout.close()
        proc.stderr.close()
