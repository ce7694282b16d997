"""A screenshot of a page in headless Chromium over the DevTools protocol (tests, docs).

Chromium's own ``--screenshot`` flag takes its picture when the page has loaded, long before
the view's websocket has delivered the scene and WebGL has drawn it; here the page is opened
through the DevTools websocket, given ``wait_s`` of real time, and captured then. WebGL runs
on SwiftShader (software), so no GPU or display is needed. Needs a ``chromium`` on PATH
(Debian: ``apt-get install -y chromium``) and the ``websockets`` package (a viser dependency).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

from rbfm_sdk.errors import ConfigError

CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--use-gl=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-gpu-sandbox", "--hide-scrollbars",
                  "--no-first-run", "--no-default-browser-check", "--mute-audio",
                  "--disable-breakpad", "--disable-crash-reporter")  # no crash handler left


def find_chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    raise ConfigError("no chromium on PATH (Debian: apt-get install -y chromium)")


class Browser:
    """Headless Chromium with one page, driven over its DevTools websocket: :meth:`open` a
    URL, :meth:`capture` PNGs, :meth:`close` (also on leaving a ``with`` block)."""

    def __init__(self, *, width: int = 1280, height: int = 800,
                 timeout_s: float = 180.0) -> None:
        from websockets.sync.client import connect

        self.timeout_s = timeout_s
        self._profile = Path(tempfile.mkdtemp(prefix="rbfm-chromium-"))
        self._proc = subprocess.Popen(
            [find_chromium(), *CHROMIUM_FLAGS, f"--window-size={width},{height}",
             "--remote-debugging-port=0", f"--user-data-dir={self._profile}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True)  # its own process group: Debian's wrapper script forks
        self._seq = 0
        try:
            port = _devtools_port(self._profile, self._proc, timeout_s)
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as r:
                targets = json.loads(r.read())
            page = next(t for t in targets if t.get("type") == "page")
            self._ws = connect(page["webSocketDebuggerUrl"], max_size=64 * 2**20,
                               open_timeout=timeout_s)
            self.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                      deviceScaleFactor=1, mobile=False)
        except BaseException:
            self.close()
            raise

    def call(self, method: str, **params: object) -> dict:
        """One DevTools command; its result (events in between are skipped)."""
        self._seq += 1
        self._ws.send(json.dumps({"id": self._seq, "method": method, "params": params}))
        deadline = time.monotonic() + self.timeout_s
        while time.monotonic() < deadline:
            msg = json.loads(self._ws.recv(timeout=self.timeout_s))
            if msg.get("id") == self._seq:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
        raise TimeoutError(method)

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def capture(self) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def close(self) -> None:
        ws = getattr(self, "_ws", None)
        if ws is not None:
            ws.close()
        for sig in (signal.SIGTERM, signal.SIGKILL):  # the wrapper and the browser under it
            try:
                os.killpg(self._proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self._proc.wait(timeout=10)
                break
            except subprocess.TimeoutExpired:
                continue
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def screenshot(url: str, out: str | Path, *, wait_s: float = 5.0, width: int = 1280,
               height: int = 800, timeout_s: float = 180.0,
               ready: Callable[[bytes], bool] | None = None, poll_s: float = 3.0) -> Path:
    """Open ``url`` in headless Chromium, wait ``wait_s``, write the page as PNG to ``out``.
    With ``ready``: capture every ``poll_s`` until ``ready(png)`` holds or ``timeout_s`` has
    passed since the page was opened (software WebGL on a loaded machine took ~50 s to draw
    the first frame here), and write the last capture."""
    out = Path(out)
    with Browser(width=width, height=height, timeout_s=timeout_s) as browser:
        browser.open(url)
        opened = time.monotonic()
        time.sleep(wait_s)
        while True:
            png = browser.capture()
            if ready is None or ready(png) or time.monotonic() - opened > timeout_s:
                break
            time.sleep(poll_s)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(png)
    return out


def _devtools_port(profile: Path, proc: subprocess.Popen, timeout_s: float) -> int:
    """The DevTools port Chromium picked (it writes it to DevToolsActivePort when ready)."""
    f = profile / "DevToolsActivePort"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"chromium exited with {proc.returncode} before it was ready")
        try:
            return int(f.read_text().splitlines()[0])
        except (OSError, ValueError, IndexError):
            time.sleep(0.1)
    raise TimeoutError(f"chromium: no DevTools port after {timeout_s} s")
