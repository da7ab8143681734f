"""The console page in headless Chromium (Debian's ``chromium``): load it, click Halt in
Meshcat's control panel as an operator would, see the robot stop, and keep a screenshot
(``results/console_halt.png``). Skipped where no Chromium is installed
(``apt-get install chromium``). Chromium is driven over its DevTools protocol with
tornado's websocket client (a test dependency through Dask)."""

import base64
import json
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import msgpack
import numpy as np
import pytest

from optiguide.experiments.console_run import Console
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")


class DevTools:
    """A minimal DevTools-protocol client: one page, commands in order."""

    def __init__(self, websocket_url: str):
        from tornado.ioloop import IOLoop
        from tornado.websocket import websocket_connect

        self._loop = IOLoop()
        self._connection = self._loop.run_sync(lambda: websocket_connect(websocket_url), timeout=20)
        self._next = 0

    def call(self, method: str, **params):
        self._next += 1
        identifier = self._next

        async def exchange():
            await self._connection.write_message(json.dumps({"id": identifier, "method": method, "params": params}))
            while True:
                reply = json.loads(await self._connection.read_message())
                if reply.get("id") == identifier:
                    return reply

        reply = self._loop.run_sync(exchange, timeout=30)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply["result"]

    def evaluate(self, expression: str):
        return self.call("Runtime.evaluate", expression=expression, returnByValue=True)["result"].get("value")

    def close(self):
        self._connection.close()
        self._loop.close()


# Finds the control-panel element labelled exactly ``name`` and clicks it (Meshcat's
# panel is dat.gui / lil-gui: the label sits inside the clickable row or button).
CLICK = """(() => {{
  const label = Array.from(document.querySelectorAll('*')).find(
      e => e.children.length === 0 && e.textContent.trim() === {name!r});
  if (!label) return false;
  const target = label.closest('button, li, .controller') || label;
  target.click();
  return true;
}})()"""


def _launch(url: str, profile: Path) -> tuple[subprocess.Popen, DevTools]:
    process = subprocess.Popen(
        [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={profile}", "--remote-debugging-port=0", "--window-size=1280,900", url],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + 30
    while not port_file.exists() or not port_file.read_text().strip():
        if time.monotonic() > deadline or process.poll() is not None:
            process.kill()
            pytest.fail("Chromium did not open its DevTools port")
        time.sleep(0.1)
    try:
        port = int(port_file.read_text().split()[0])
        while True:
            targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=5).read())
            pages = [t for t in targets if t.get("type") == "page"]
            if pages:
                return process, DevTools(pages[0]["webSocketDebuggerUrl"])
            if time.monotonic() > deadline:
                pytest.fail("Chromium opened no page")
            time.sleep(0.1)
    except BaseException:
        process.kill()
        process.wait(timeout=10)
        raise


def test_clicking_halt_in_the_browser_stops_the_robot(tmp_path):
    scenario = load_scenario(REPOSITORY / "diagrams" / "stationary.yaml", ["duration=0"])
    console = Console(scenario, tmp_path, realtime_rate=0.0, say=lambda m: None)
    console.advance(0.5)
    process, browser = _launch(console.meshcat.web_url(), tmp_path / "chromium")
    try:
        deadline = time.monotonic() + 30
        while not browser.evaluate(CLICK.format(name="Mode: Hand").replace(".click();", ";")):
            assert time.monotonic() < deadline, "the console's panel never appeared in the page"
            console.advance(0.05)
            time.sleep(0.05)
        assert browser.evaluate(CLICK.format(name="Mode: Hand"))
        deadline = time.monotonic() + 10
        while console.mode != "hand":  # the click travels page -> websocket -> panel
            assert time.monotonic() < deadline, "the click on Mode: Hand never reached the console"
            console.advance(0.01)
        console.advance(0.05)  # the panel has zeroed the jog sliders for the new mode
        console.meshcat._InjectWebsocketMessage(  # a slider drag, as the browser would send it
            msgpack.packb({"type": "slider", "name": "Hand q1 [deg]", "value": 20.0}))
        for _ in range(40):
            console.advance(0.02)
            time.sleep(0.01)  # let the page follow
        moving = abs(console.port("robot.velocity_estimated")[0])
        assert console.mode == "hand" and moving > 0.05, "the jog runs"
        assert browser.evaluate(CLICK.format(name="Halt")), "Halt is on the page"
        deadline = time.monotonic() + 10
        while not console.halted:
            assert time.monotonic() < deadline, "the click on Halt never reached the console"
            console.advance(0.005)
        q = np.array(console.port("robot.position_measured"))
        for _ in range(20):
            console.advance(0.02)
            time.sleep(0.01)
        assert abs(console.port("robot.velocity_estimated")[0]) < 0.01 * moving
        np.testing.assert_allclose(console.port("robot.position_measured"), q, atol=np.radians(0.05),
                                   err_msg="the robot stays where Halt caught it")
        browser.evaluate(CLICK.format(name="Open Controls"))  # show the panel in the picture
        time.sleep(0.3)
        screenshot = REPOSITORY / "results" / "console_halt.png"
        screenshot.parent.mkdir(exist_ok=True)
        data = browser.call("Page.captureScreenshot", format="png")["data"]
        screenshot.write_bytes(base64.b64decode(data))
        assert screenshot.stat().st_size > 10_000
    finally:
        browser.close()
        process.kill()
        process.wait(timeout=10)
