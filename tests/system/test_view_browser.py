"""The live view of a distributed run in a browser: ``quadcascade run --view`` opened in headless Chromium
while the vehicle flies (the vehicle, its trail and the predicted trajectory found by their colours in
the screenshots of Rerun's WebGL canvas, rendered by SwiftShader), then the run's ``flight.rrd`` read
back with Rerun's own reader (entities, counts, the verdict)."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from foundation.config import Config
from quadcascade import view

pytestmark = pytest.mark.slow

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: hue windows (PIL's HSV, 0..255) of the entities' colours (quadcascade.view), saturated and bright
HUES = {"vehicle": (17, 29), "trail": (204, 221), "prediction": (129, 143)}
MIN_PIXELS = 200
BAR = 40  #: the viewer's top bar (its "Software rasterizer" notice is orange too) and time panel: not searched
FLIGHT = 0.58  #: the 3D view's share of the width (quadcascade.view's blueprint: 3 of 5; notices pop up right)


def entity_pixels(png: Path) -> dict[str, int]:
    """Pixels of each entity's colour in the 3D view of a screenshot."""
    from PIL import Image

    img = Image.open(png).convert("RGB")
    hsv = np.asarray(img.convert("HSV"), dtype=int)[BAR:img.height - BAR, :int(FLIGHT * img.width)]
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    vivid = (s > 150) & (v > 90)
    return {name: int((vivid & (h >= lo) & (h <= hi)).sum()) for name, (lo, hi) in HUES.items()}


class Chromium:
    """Headless Chromium driven over the DevTools protocol (WebGL by SwiftShader, no GPU)."""

    def __init__(self) -> None:
        import websocket

        assert CHROMIUM is not None
        self.profile = tempfile.mkdtemp(prefix="qc-chromium-")
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-gl=angle",
             "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=960,600",
             # loopback only: no host name resolves (the viewer's examples, Chromium's own services)
             "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE localhost , EXCLUDE 127.0.0.1",
             "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
             "--remote-debugging-port=0", f"--user-data-dir={self.profile}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        assert self.proc.stderr is not None
        port = None
        for line in self.proc.stderr:
            if "DevTools listening on ws://" in line:
                port = int(line.split("ws://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])
                break
        assert port is not None, "chromium did not start its DevTools server"
        # drain its chatter (D-Bus, GPU notices) so that a full pipe never blocks it
        threading.Thread(target=lambda: [None for _ in self.proc.stderr or ()], daemon=True).start()
        tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=10))
        page = next(t for t in tabs if t["type"] == "page")
        self.ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=60)
        self._id = 0

    def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(self.ws.recv())
            if reply.get("id") == self._id:
                assert "error" not in reply, reply
                return dict(reply["result"])

    def open(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def screenshot(self, path: Path) -> None:
        path.write_bytes(base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"]))

    def webgl(self) -> str:
        """The WebGL renderer the page gets (SwiftShader here), or why there is none."""
        expr = ("(() => { const g = document.createElement('canvas').getContext('webgl2'); if (!g) return 'none';"
                " const d = g.getExtension('WEBGL_debug_renderer_info');"
                " return d ? g.getParameter(d.UNMASKED_RENDERER_WEBGL) : g.getParameter(g.RENDERER); })()")
        return str(self.call("Runtime.evaluate", expression=expr)["result"].get("value"))

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            shutil.rmtree(self.profile, ignore_errors=True)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium on this machine (apt-get install chromium; .ci/run does)")
def test_the_live_view_shows_the_flight_in_a_browser_and_records_it(tmp_path: Path, cfg: Config) -> None:
    pytest.importorskip("websocket", reason="websocket-client (the dev extra) drives Chromium")
    # the web viewer's WebAssembly starts in some 5-40 s on a loaded 2-core machine, and then takes in the
    # stream slower than it flies when the machine is loaded (SwiftShader draws on the CPU)
    duration = 60.0
    out = tmp_path / "run"
    port = view.free_port()
    err = tmp_path / "run.stderr"
    with err.open("w") as f:
        # the rectangle: the vehicle moves from 1 s to 17 s, so its prediction reaches ahead of it (in a hover the
        # prediction is a point under the vehicle's model)
        run = subprocess.Popen([sys.executable, "-m", "quadcascade", "run", "--mode", "realtime", "--scenario",
                                "rectangle", "--duration", str(duration), "--view", str(port), "--out", str(out),
                                "--json"],
                               stdout=subprocess.PIPE, stderr=f, text=True)
    shots: list[Path] = []
    found: dict[str, int] = {}
    browser = None
    try:
        deadline = time.monotonic() + 120
        url = None
        while url is None and time.monotonic() < deadline and run.poll() is None:
            for line in err.read_text().splitlines():
                if line.startswith("run: live view at "):
                    url = line.split(" at ", 1)[1].strip()
            time.sleep(0.1)
        assert url is not None and url.startswith(f"http://127.0.0.1:{port}/?url="), err.read_text()
        while not (out / "view.log").exists() or "live view:" not in (out / "view.log").read_text():
            assert run.poll() is None and time.monotonic() < deadline, err.read_text()
            time.sleep(0.1)
        browser = Chromium()
        browser.open(url)
        renderer = browser.webgl()
        print(f"WebGL renderer: {renderer}")
        assert renderer != "none", "headless Chromium has no WebGL here"
        flying = False
        while run.poll() is None:  # during the flight: until all three show up
            shot = tmp_path / f"view-{len(shots):02d}.png"
            flying = run.poll() is None and not (out / "metrics.json").exists()  # the flight goes on
            browser.screenshot(shot)
            shots.append(shot)
            found = entity_pixels(shot)
            if all(n >= MIN_PIXELS for n in found.values()):
                break
            flying = False
            time.sleep(1.0)
    finally:
        if browser is not None:
            browser.close()
        stdout, _ = run.communicate(timeout=300)
    assert shots, "no screenshot was taken while the run flew"
    print(f"screenshot of the live view: {shots[-1]} (pixels of each entity's colour: {found})")
    assert flying, f"the flight ended before the view showed the vehicle, trail and prediction: {found}"
    assert all(n >= MIN_PIXELS for n in found.values()), f"not all on the page in {shots[-1]}: {found}"

    m = json.loads(stdout)
    assert (run.returncode == 0) == m["verdict"]["ok"], err.read_text()  # a starved host may say host_overloaded
    # the recorded stream, read back
    ticks = view.rrd_ticks(out / view.RRD)
    n = round(duration / cfg.sim.dt)
    poses = ticks["/world/ned/vehicle"]
    # the ground-station stream: at most 20 a second of the plant's wall clock (the flight; its start a margin)
    assert len(set(poses)) == len(poses) and duration * 2 <= len(poses) <= 20 * (m["wall_s"] + 2), len(poses)
    assert ticks["/world/ned/setpoint"] and ticks["/world/ned/trail"]
    with np.load(out / "position.npz") as z:
        sent = sorted(int(k) for k in z["ticks"])
    assert ticks["/world/ned/prediction"] == sent  # every prediction the position stage sent, as it came
    every = max(1, round(1.0 / (view.POSE_HZ * cfg.sim.dt)))
    assert [k for k in ticks["/motors/omega_0"] if k >= 0] == list(range(0, n, every))  # from plant.npz
    assert len([k for k in ticks["/latency/control_us"] if k >= 0]) > 0  # realtime: the plant's hop records
    kinds = ", ".join(r["kind"] for r in m["verdict"]["reasons"])
    (shown,) = view.rrd_texts(out / view.RRD, "/verdict")
    assert shown == "verdict ok" if m["verdict"]["ok"] else shown.startswith(f"verdict NOT ok: {kinds} (")
    assert "/world/ned/attitude_reference" not in ticks  # not on any wire off the loop (docs/view.md)


def test_a_lockstep_run_view_records_each_source_once(tmp_path: Path, cfg: Config) -> None:
    """Without a browser: what ``run --view`` streamed, read back from ``flight.rrd`` (Rerun's reader)."""
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--scenario", "step", "--duration", "2",
                        "--view", str(view.free_port()), "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout)
    assert "live view at http://127.0.0.1:" in r.stderr and "the live view exited" not in r.stderr
    ticks = view.rrd_ticks(out / view.RRD)
    n = round(2.0 / cfg.sim.dt)
    with np.load(out / "position.npz") as z:
        assert ticks["/world/ned/prediction"] == sorted(int(k) for k in z["ticks"])
    every = max(1, round(1.0 / (view.POSE_HZ * cfg.sim.dt)))
    for i in range(4):
        assert [k for k in ticks[f"/motors/omega_{i}"] if k >= 0] == list(range(0, n, every))
    poses = ticks["/world/ned/vehicle"]
    assert poses == sorted(set(poses)) and 0 <= poses[0] and poses[-1] <= n and len(poses) >= 2
    assert ticks["/world/ned/setpoint"] and len(ticks["/world/ned/trail"]) == len(poses) - 1
    assert [k for k in ticks["/latency/control_us"] if k >= 0] == []  # lockstep: no hop records
    assert "/world/ned/attitude_reference" not in ticks
    events = view.rrd_texts(out / view.RRD, "/events")
    assert events.count("[bridge] quadcascade: run complete") == 1, events  # said three times, shown once
    assert view.rrd_texts(out / view.RRD, "/verdict") == ["verdict ok"] and m["verdict"]["ok"]
    assert (out / "view.log").read_text().count("live view: http://127.0.0.1:") == 1
