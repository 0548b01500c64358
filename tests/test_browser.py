"""report.html in a real browser: headless Chromium (Debian's ``chromium`` package; .ci/run installs
it) renders the page at 1400 px, driven over the DevTools protocol on loopback.  Checks that every
figure decodes, that no table is wider than its column (nor the page than the window) and that no
number wraps inside its cell.  The full-page screenshot is kept as a test artefact:
``<pytest tmp dir>/test_report_renders_in_chromi0/report_1400px.png`` (pytest keeps the last three
runs' tmp dirs; ``pytest --basetemp=DIR`` puts them where you want).

Without Chromium the test skips on a developer's machine and fails in CI (CI=true)."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import re
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest
import websockets
from conftest import save_png_only

WIDTH = 1400
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars", "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0")


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("CI") == "true":
        pytest.fail("Chromium is not installed (.ci/run installs the Debian package `chromium`)")
    pytest.skip("Chromium is not installed (apt-get install -y --no-install-recommends chromium)")


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    """A report of two real 3 s runs (MPC and VAN-MPC, Δv = 0.2v), built in-process."""
    from sphere_track.compose import compose, to_plain
    from sphere_track.experiment import build, run, write_metrics
    from sphere_track.log import RunLogWriter
    from sphere_track.report.document import build_report

    root = tmp_path_factory.mktemp("browser_runs")
    for i, planner in enumerate(("mpc", "vanmpc")):
        cfg = to_plain(compose([f"planner={planner}", "terrain=flat", "uncertainty=dv02", "trajectory.t_end=3",
                                "progress=false"]))
        d = root / f"{i}_{planner}"
        d.mkdir()
        import yaml

        with RunLogWriter(d / "run.mcap") as w:
            w.metadata("run", {"config": yaml.safe_dump(cfg), "git_commit": "test"})
            result = run(build(cfg), log=w)
        write_metrics(d / "metrics.json", result.metrics)
    out = root / "report"
    from sphere_track.report import figures as F

    with pytest.MonkeyPatch.context() as m:
        m.setattr(F, "save", save_png_only)  # the browser loads report.html and its PNGs, never a PDF
        build_report(root, out, style="screen")
    assert not list((out / "figures").glob("*.pdf"))
    return out / "report.html"


CHECK_JS = r"""
(() => {
  const imgs = [...document.images].map(i => ({alt: i.alt.slice(0, 60), ok: i.complete && i.naturalWidth > 0,
                                              w: i.naturalWidth}));
  const tables = [...document.querySelectorAll('table')].map((t, k) => {
    const r = t.getBoundingClientRect(), p = t.parentElement.getBoundingClientRect();
    return {k, right: r.right, parentRight: p.right, scroll: t.scrollWidth, client: t.clientWidth};
  });
  const wrapped = [];
  for (const td of document.querySelectorAll('td')) {
    for (const node of td.childNodes) {
      const el = node.nodeType === 3 ? null : node;
      const text = (el ? el.textContent : node.textContent).trim();
      if (!/^[-+]?\d+\.\d+(E[-+]\d+)?$/.test(text)) continue;
      const range = document.createRange();
      range.selectNodeContents(node);
      const lines = new Set([...range.getClientRects()].map(r => Math.round(r.top)));
      if (lines.size > 1) wrapped.push(text);
    }
  }
  return {imgs, tables, wrapped, pageWidth: document.documentElement.scrollWidth, innerWidth: window.innerWidth,
          height: document.documentElement.scrollHeight};
})()
"""


class DevTools:
    """A minimal Chrome DevTools protocol client over one page's WebSocket."""

    def __init__(self, ws) -> None:
        self.ws, self.n = ws, 0

    async def call(self, method: str, **params):
        self.n += 1
        await self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), timeout=60))
            if msg.get("id") == self.n:
                if "error" in msg:
                    raise AssertionError(f"{method}: {msg['error']}")
                return msg["result"]


async def _inspect(ws_url: str, url: str, shot: Path) -> dict:
    async with websockets.connect(ws_url, max_size=256 * 2**20, open_timeout=30) as ws:
        dt = DevTools(ws)
        await dt.call("Page.enable")
        await dt.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=900, deviceScaleFactor=1, mobile=False)
        await dt.call("Page.navigate", url=url)
        for _ in range(200):  # until the page and its embedded images have loaded
            state = await dt.call("Runtime.evaluate", expression="document.readyState", returnByValue=True)
            if state["result"]["value"] == "complete":
                break
            await asyncio.sleep(0.1)
        res = await dt.call("Runtime.evaluate", expression=CHECK_JS, returnByValue=True)
        found = res["result"]["value"]
        height = min(int(found["height"]), 16000)
        await dt.call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=height, deviceScaleFactor=1, mobile=False)
        png = await dt.call("Page.captureScreenshot", format="png", captureBeyondViewport=True)
        shot.write_bytes(base64.b64decode(png["data"]))
        return found


def test_report_renders_in_chromium_at_1400px(report: Path, tmp_path: Path):
    exe = _chromium()
    profile = tmp_path / "profile"  # a fresh profile: no state from an earlier run
    proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        port = None
        end = time.monotonic() + 60
        while time.monotonic() < end and port is None:
            line = proc.stderr.readline()
            m = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
            if m:
                port = int(m.group(1))
            elif not line and proc.poll() is not None:
                break
        assert port, "Chromium did not start its DevTools endpoint"
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            pages = [t for t in json.load(r) if t["type"] == "page"]
        shot = tmp_path / "report_1400px.png"
        found = asyncio.run(_inspect(pages[0]["webSocketDebuggerUrl"], report.as_uri(), shot))
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    print(f"screenshot: {shot}")
    assert shot.stat().st_size > 10_000
    assert len(found["imgs"]) >= 4, found["imgs"]
    bad = [i for i in found["imgs"] if not i["ok"]]
    assert not bad, f"figures that did not decode: {bad}"
    wide = [t for t in found["tables"] if t["right"] > t["parentRight"] + 0.5 or t["scroll"] > t["client"] + 1]
    assert not wide, f"tables wider than their column at {WIDTH} px: {wide}"
    assert found["pageWidth"] <= found["innerWidth"], "the page scrolls sideways"
    assert not found["wrapped"], f"numbers wrapped inside their cells: {found['wrapped'][:5]}"
