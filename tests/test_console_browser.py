"""The console page in headless Chromium: load it, click Halt in Meshcat's control panel
as an operator would, see the robot stop, and keep a screenshot (under the test's
tmp_path). Needs Debian's ``chromium`` (tests/chromium.py: skipped without it, failed
under CI)."""

import base64
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from chromium import launch, require_chromium
from optiguide.experiments.console_run import Console
from optiguide.scenario import load_scenario

REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _chromium():
    require_chromium()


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


def test_clicking_halt_in_the_browser_stops_the_robot(tmp_path):
    scenario = load_scenario(REPOSITORY / "diagrams" / "stationary.yaml", ["duration=0"])
    console = Console(scenario, tmp_path, realtime_rate=0.0, say=lambda m: None)
    console.advance(0.5)
    process, browser = launch(console.meshcat.web_url(), tmp_path / "chromium")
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
        screenshot = tmp_path / "console_halt.png"
        data = browser.call("Page.captureScreenshot", format="png")["data"]
        screenshot.write_bytes(base64.b64decode(data))
        assert screenshot.stat().st_size > 10_000
    finally:
        browser.close()
        process.kill()
        process.wait(timeout=10)
