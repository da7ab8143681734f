#!/usr/bin/env python
"""Takes a screenshot of a Meshcat HTML replay in headless Chromium (Debian's
``chromium`` package: ``apt-get install chromium``), so that anyone can look at the
scene without a browser session."""

import argparse
import shutil
import subprocess
import tempfile
from pathlib import Path


def screenshot(html: Path, png: Path, width: int = 1280, height: int = 900,
               wait_ms: int = 6000) -> Path:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("screenshot_replay: chromium not found (apt-get install chromium)")
    if not html.is_file():
        raise SystemExit(f"screenshot_replay: {html} does not exist")
    png.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as profile:
        command = [
            chromium, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
            "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={profile}", f"--window-size={width},{height}",
            f"--timeout={wait_ms}", f"--screenshot={png.resolve()}",
            html.resolve().as_uri(),
        ]
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    if result.returncode != 0 or not png.is_file():
        raise SystemExit(f"screenshot_replay: chromium failed ({result.returncode}):\n{result.stderr[-2000:]}")
    return png


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("html", type=Path, help="the replay, e.g. results/station/replay.html")
    parser.add_argument("--out", type=Path, default=None, help="PNG (default: next to the HTML)")
    parser.add_argument("--wait-ms", type=int, default=6000,
                        help="upper limit on the page load before the shot [ms] (Chromium's --timeout)")
    arguments = parser.parse_args()
    png = arguments.out or arguments.html.with_suffix(".png")
    print(f"wrote {screenshot(arguments.html, png, wait_ms=arguments.wait_ms)}")


if __name__ == "__main__":
    main()
