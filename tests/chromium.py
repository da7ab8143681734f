"""Headless Chromium for the browser tests (Debian's ``chromium``), driven over its
DevTools protocol with tornado's websocket client (a test dependency through Dask).

Where Chromium is missing the browser tests skip, except under CI (``CI`` set in the
environment, as .ci/run sets it after installing Chromium), where they fail: a browser
test that silently skips in CI tests nothing.
"""

import json
import os
import shutil
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def require_chromium() -> None:
    """Skip (or, under CI, fail) the calling test when Chromium is not installed."""
    if CHROMIUM is None:
        message = "Debian's chromium is not installed (apt-get install chromium)"
        if os.environ.get("CI"):
            pytest.fail(message + "; CI is set, so the browser test must run")
        pytest.skip(message)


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


def launch(url: str, profile: Path, flags=()) -> tuple[subprocess.Popen, DevTools]:
    """Headless Chromium on ``url`` with its own profile folder, and a DevTools client on
    its page."""
    process = subprocess.Popen(
        [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", *flags,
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
