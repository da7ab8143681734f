"""The Meshcat HTML replay of a short run, opened in headless Chromium as a user would
open replay.html: the scene tree holds the named robot, slide and cameras, and they are
drawn (hiding the diagram's objects changes the picture). Needs Debian's ``chromium``
(tests/chromium.py: skipped without it, failed under CI)."""

import base64
import io
import time

import matplotlib.image
import numpy as np
import pytest

from chromium import launch, require_chromium
from optiguide.servers import make_meshcat
from optiguide.experiments.closed_loop import run_closed_loop
from optiguide.scenario import load_scenario

# The objects a replay of the cell must contain: the arm's last link, the carriage
# with the object frame O, both cameras and the four diodes (optiguide.station).
NAMED = ("amtec_r7", "link_1", "link_7", "carriage", "camera_1_body", "camera_2_body", "lit_1", "lit_4")
NAMES = "(() => { const n = []; viewer.scene.traverse(o => { if (o.name) n.push(o.name); }); return n; })()"


def _screenshot(browser) -> np.ndarray:
    data = browser.call("Page.captureScreenshot", format="png")["data"]
    return matplotlib.image.imread(io.BytesIO(base64.b64decode(data)))[..., :3]


def test_replay_html_draws_the_cell(tmp_path):
    require_chromium()
    scenario = load_scenario("stationary", ["duration=0.3", "camera.disturbances=none"])
    run_closed_loop(scenario, tmp_path, meshcat=make_meshcat(None), progress=False)
    replay = tmp_path / "replay.html"
    assert replay.stat().st_size > 100_000
    process, browser = launch(replay.resolve().as_uri(), tmp_path / "chromium",
                              flags=("--use-gl=swiftshader", "--enable-unsafe-swiftshader"))
    try:
        deadline = time.monotonic() + 60
        names = []
        while not set(NAMED) <= set(names):
            if time.monotonic() > deadline:
                pytest.fail(f"the replay's scene lacks {sorted(set(NAMED) - set(names))}")
            time.sleep(0.2)
            names = browser.evaluate(f"typeof viewer === 'undefined' ? [] : {NAMES}") or []
        time.sleep(1.0)  # a few frames drawn
        drawn = _screenshot(browser)
        assert browser.evaluate(
            "(() => { viewer.scene.getObjectByName('drake').visible = false; viewer.set_dirty(); return true; })()")
        time.sleep(1.0)
        empty = _screenshot(browser)
        changed = np.mean(np.any(np.abs(drawn - empty) > 0.05, axis=-1))
        # The cell covers about 8 % of the 1280 x 900 window at the default camera.
        assert changed > 0.02, f"only {100 * changed:.2f} % of the pixels show the cell"
    finally:
        browser.close()
        process.kill()
        process.wait(timeout=10)


def test_a_missing_chromium_fails_under_ci_and_skips_elsewhere(monkeypatch):
    import chromium

    monkeypatch.setattr(chromium, "CHROMIUM", None)
    monkeypatch.setenv("CI", "1")
    with pytest.raises(pytest.fail.Exception, match="CI is set"):
        chromium.require_chromium()
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception):
        chromium.require_chromium()
