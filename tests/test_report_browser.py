"""The HTML reports (a small study's and a fleet's) opened in a real browser, as a new reader would open them.

Headless Chromium (Debian's ``chromium`` package, installed by ``.ci/run``) is driven over the
DevTools protocol (a websocket, with the ``websockets`` package): the page is loaded at 1280 x 900
CSS px and 100 % zoom, then checked for console errors, figures that failed to load
(``naturalWidth == 0``), horizontal scrolling, and figure text smaller than 9 px as rendered
(the smallest font of each figure in points, from its ``data-min-text-pt``, scaled by the width
the browser gave the image). A full-page screenshot is kept under pytest's tmp path and its path
printed, for the eye.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest


CHROMIUM = next((p for p in (os.environ.get("CASAPEAK_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium"))
                 if p and Path(p).is_file()), None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT_PX = (1280, 900)
MIN_TEXT_PX = 9.0

websockets_sync = pytest.importorskip("websockets.sync.client", reason="the browser test drives Chromium with the "
                                      "'websockets' package (pip install websockets)")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (apt-get install chromium; "
                                                         ".ci/run installs it)")

# What the page reports about itself once loaded (run in the page by Runtime.evaluate); decode()
# fails for an image whose header is readable but whose data is not.
_PROBE = """Promise.all(Array.from(document.images).map(img => img.decode().then(() => true, () => false)))
.then(decoded => JSON.stringify({
  scrollWidth: document.documentElement.scrollWidth,
  innerWidth: window.innerWidth,
  images: Array.from(document.images).map((img, i) => ({
    alt: img.alt, complete: img.complete, naturalWidth: img.naturalWidth, decoded: decoded[i],
    shownWidth: img.getBoundingClientRect().width,
    widthIn: parseFloat(img.dataset.widthIn), minTextPt: parseFloat(img.dataset.minTextPt)}))
}))"""


class DevTools:
    """The smallest DevTools-protocol client: send a command, collect the events that came first."""

    def __init__(self, ws):
        self.ws = ws
        self.next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, timeout_s: float = 60.0, **params) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        end = time.monotonic() + timeout_s
        while True:
            msg = json.loads(self.ws.recv(timeout=max(end - time.monotonic(), 0.1)))
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def wait_for(self, event: str, timeout_s: float = 60.0) -> dict:
        for msg in self.events:
            if msg.get("method") == event:
                return msg
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            msg = json.loads(self.ws.recv(timeout=max(end - time.monotonic(), 0.1)))
            self.events.append(msg)
            if msg.get("method") == event:
                return msg
        raise TimeoutError(f"no {event} within {timeout_s} s")


def _start_chromium(profile: Path) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0",
                             "--remote-allow-origins=*", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    port_file = profile / "DevToolsActivePort"
    end = time.monotonic() + 60
    while not port_file.exists() or not port_file.read_text().strip():
        if proc.poll() is not None or time.monotonic() > end:
            proc.kill()
            pytest.fail(f"Chromium ({CHROMIUM}) did not open its DevTools port (exit code {proc.poll()})")
        time.sleep(0.1)
    port = int(port_file.read_text().split()[0])
    opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback, never a proxy
    for _ in range(100):
        try:
            targets = json.loads(opener.open(f"http://127.0.0.1:{port}/json/list", timeout=5).read())
            pages = [t for t in targets if t.get("type") == "page"]
            if pages:
                return proc, pages[0]["webSocketDebuggerUrl"]
        except OSError:
            pass
        time.sleep(0.1)
    proc.kill()
    pytest.fail("Chromium opened no page target")


def test_report_in_headless_chromium(small_report, tmp_path):
    # the report casapeak.report.study_report wrote for the small study (tests/conftest.py)
    _check_html_in_browser(small_report / "report.html", tmp_path, min_figures=8)


def test_report_of_a_2x2_plant_in_mm_in_headless_chromium(stranger_report, tmp_path):
    # a plant that is not the stage: its own names (enc_alpha, drive_beta, ...), a 2x2 Bode matrix
    _check_html_in_browser(stranger_report / "report.html", tmp_path, min_figures=8)


def test_fleet_report_in_headless_chromium(tmp_path):
    # the fleet summary of tests/test_fleet_report.py, one variant's rho off 1 by rounding
    from casapeak.fleet.report import write_fleet_report

    summary = json.loads((Path(__file__).parent / "data" / "fleet_summary.json").read_text())
    summary["variants"][1]["rho"] = 0.99999999997
    _check_html_in_browser(write_fleet_report(tmp_path / "fleet", summary), tmp_path, min_figures=5)


def test_nlp_vs_cccp_report_in_headless_chromium(tmp_path):
    # the study's report (studies/nlp_vs_cccp.py) from two made-up rows and one profile figure
    import numpy as np

    from casapeak.report.plots import draw_alpha_profile, save_png
    from studies import nlp_vs_cccp

    rho = np.logspace(-6, 0, 60)
    drawn = draw_alpha_profile(rho, 8e5 * (1 + 0.1 * np.log10(rho) / 6), markers={"NLP (IPOPT)": (1.0, 8e5)},
                               title="alpha vs rho: baseline")
    png = save_png(drawn, tmp_path / "alpha_profile_baseline.png")
    rows = []
    for name, a in (("baseline", 8.3e5), ("grid 2000", 8.4e5)):
        r = {k: None for k in nlp_vs_cccp.COLUMNS}
        r.update(setting=name, alpha_exact=a, rho_exact=1.0, alpha_nlp=a, alpha_cccp=a, alpha_cccp_paper=0.996 * a,
                 outcome_cccp_paper="converged", exact_proved=True, notes="", decided_by_cccp="certificate 1")
        r["verdict"] = nlp_vs_cccp.verdict(r)
        rows.append(r)
    html = nlp_vs_cccp.write_report(rows, {"baseline": png}, tmp_path / "nlp_vs_cccp.html", 6.665,
                                    {"baseline": (drawn.size_in[0], drawn.smallest_text_pt(draw=False))})
    assert "the CCCP as the paper states it reaches it (-0.4 %)" in html.read_text()
    _check_html_in_browser(html, tmp_path, min_figures=1)


def _check_html_in_browser(html: Path, tmp_path: Path, min_figures: int) -> None:
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    proc, ws_url = _start_chromium(profile)
    try:
        with websockets_sync.connect(ws_url, max_size=2**28, open_timeout=20, proxy=None) as ws:
            probe, errors, screenshot = _inspect(DevTools(ws), html, tmp_path)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    print(f"\nscreenshot of the report at {VIEWPORT_PX[0]} px: {screenshot}")
    assert errors == [], f"console errors: {errors}"
    images = probe["images"]
    assert len(images) >= min_figures
    assert all(img["complete"] and img["naturalWidth"] > 0 and img["decoded"] for img in images), images
    assert probe["scrollWidth"] <= probe["innerWidth"], f"horizontal scrolling: {probe}"
    for img in images:
        px_per_pt = img["shownWidth"] / img["widthIn"] / 72.0
        assert img["minTextPt"] * px_per_pt >= MIN_TEXT_PX, (img["alt"], img["minTextPt"], img["shownWidth"])


def _inspect(dt: DevTools, html: Path, tmp_path: Path) -> tuple[dict, list, Path]:
    """Load the report at the test's viewport; return the page's probe, its errors, a screenshot."""
    for domain in ("Page", "Runtime", "Log"):
        dt.call(f"{domain}.enable")
    dt.call("Emulation.setDeviceMetricsOverride", width=VIEWPORT_PX[0], height=VIEWPORT_PX[1],
            deviceScaleFactor=1, mobile=False)
    dt.call("Page.navigate", url=html.as_uri())
    dt.wait_for("Page.loadEventFired")
    probe = json.loads(dt.call("Runtime.evaluate", expression=_PROBE, returnByValue=True, awaitPromise=True)["result"]["value"])
    height = dt.call("Page.getLayoutMetrics")["cssContentSize"]["height"]
    shot = dt.call("Page.captureScreenshot", format="png", captureBeyondViewport=True,
                   clip={"x": 0, "y": 0, "width": VIEWPORT_PX[0], "height": height, "scale": 1})
    screenshot = tmp_path / "report_1280px.png"
    screenshot.write_bytes(base64.b64decode(shot["data"]))
    errors = [m for m in dt.events
              if m.get("method") == "Runtime.exceptionThrown"
              or (m.get("method") == "Runtime.consoleAPICalled" and m["params"].get("type") == "error")
              or (m.get("method") == "Log.entryAdded" and m["params"]["entry"].get("level") == "error")]
    return probe, errors, screenshot
