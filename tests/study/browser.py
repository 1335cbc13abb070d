"""A headless Chromium for the page tests, driven over the DevTools protocol on a pipe (no Python
dependency beyond the standard library): load a page from disk with the network off, collect console
errors, exceptions and every request that is not for a file or data URL, check that every image
decoded, and take a screenshot.

:func:`find_chromium` names the browser or None; :class:`Browser` is a context manager::

    with Browser(find_chromium()) as b:
        report = b.load(Path("reports/thesis/summary.html"), screenshot=Path("shot.png"), width=1024)
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

#: The names Chromium goes by in the distributions' packages.
NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium():
    """The path of a Chromium on the ``PATH`` (or ``$CHROMIUM``), else None."""
    given = os.environ.get("CHROMIUM")
    if given:
        return shutil.which(given) or (given if Path(given).is_file() else None)
    for name in NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


@dataclass
class PageReport:
    """What loading one page showed."""

    url: str
    title: str = ""
    console_errors: list = field(default_factory=list)
    external_requests: list = field(default_factory=list)
    images: int = 0
    broken_images: list = field(default_factory=list)
    screenshot: Path | None = None


class Browser:
    """One headless Chromium process, its DevTools protocol on the file descriptors 3 (in) and 4 (out)."""

    def __init__(self, executable, timeout=60.0):
        self.executable, self.timeout = executable, timeout
        self._id = 0
        self._buffer = b""
        self._events = []

    def __enter__(self):
        self._profile = tempfile.TemporaryDirectory(prefix="fastslam-browser-")
        self._log = open(Path(self._profile.name) / "chromium.log", "wb")
        to_child, self._write = os.pipe()
        self._read, from_child = os.pipe()
        # The child reads commands on fd 3 and writes answers on fd 4.
        def wire():
            os.dup2(to_child, 3)
            os.dup2(from_child, 4)

        self._proc = subprocess.Popen(
            [self.executable, "--headless=new", "--remote-debugging-pipe", "--no-sandbox", "--disable-gpu",
             "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--disable-sync",
             "--disable-background-networking", "--disable-component-update", "--metrics-recording-only",
             "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={self._profile.name}", "about:blank"],
            # close_fds would close 3 and 4 again after the preexec function has made them.
            close_fds=False, preexec_fn=wire, stdout=subprocess.DEVNULL, stderr=self._log)
        os.close(to_child)
        os.close(from_child)
        return self

    def __exit__(self, *exc):
        try:
            self.send("Browser.close")
        except Exception:  # noqa: BLE001 - the browser may be gone already
            pass
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        for fd in (self._write, self._read):
            try:
                os.close(fd)
            except OSError:
                pass
        self._log.close()
        self._profile.cleanup()

    # ------------------------------------------------------------------ the protocol

    def _message(self, deadline):
        import select

        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("Chromium did not answer in time")
            ready, _, _ = select.select([self._read], [], [], left)
            if ready:
                chunk = os.read(self._read, 1 << 20)
                if not chunk:
                    self._log.flush()
                    log = (Path(self._profile.name) / "chromium.log").read_text(errors="replace")[-2000:]
                    raise RuntimeError(f"Chromium closed its DevTools pipe; its log ends: {log}")
                self._buffer += chunk
        raw, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(raw)

    def send(self, method, params=None, session=None):
        """Send one command and wait for its answer; the events that arrive meanwhile are kept."""
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._write, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            reply = self._message(deadline)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self._events.append(reply)

    def wait_for(self, method, session, timeout=None):
        deadline = time.monotonic() + (timeout or self.timeout)
        while True:
            for i, e in enumerate(self._events):
                if e.get("method") == method and e.get("sessionId") == session:
                    return self._events.pop(i)
            self._events.append(self._message(deadline))

    # ------------------------------------------------------------------ a page

    def load(self, page: Path, screenshot: Path | None = None, width=1024, height=768) -> PageReport:
        """Load ``page`` (a file) offline at ``width`` x ``height`` CSS pixels; see :class:`PageReport`."""
        url = Path(page).resolve().as_uri()
        target = self.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(f"{domain}.enable", session=session)
        self.send("Network.emulateNetworkConditions", {"offline": True, "latency": 0, "downloadThroughput": -1,
                                                       "uploadThroughput": -1}, session=session)
        self.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": height, "deviceScaleFactor": 1,
                                                         "mobile": False}, session=session)
        self._events = [e for e in self._events if e.get("sessionId") != session]
        self.send("Page.navigate", {"url": url}, session=session)
        self.wait_for("Page.loadEventFired", session)
        # Every image decoded: complete with a natural size (data URIs and files alike).
        result = self.send("Runtime.evaluate", {"expression": """(async () => {
            const imgs = Array.from(document.images);
            await Promise.all(imgs.map(i => i.decode().catch(() => null)));
            return JSON.stringify({title: document.title, images: imgs.length,
                broken: imgs.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src.slice(0, 80))});
        })()""", "awaitPromise": True, "returnByValue": True}, session=session)
        info = json.loads(result["result"]["value"])
        report = PageReport(url=url, title=info["title"], images=info["images"], broken_images=info["broken"])
        if screenshot is not None:
            shot = self.send("Page.captureScreenshot", {"format": "png"}, session=session)
            screenshot = Path(screenshot)
            screenshot.parent.mkdir(parents=True, exist_ok=True)
            screenshot.write_bytes(base64.b64decode(shot["data"]))
            report.screenshot = screenshot
        for e in [e for e in self._events if e.get("sessionId") == session]:
            method, params = e.get("method"), e.get("params", {})
            if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                report.console_errors.append(" ".join(str(a.get("value", a.get("description", "")))
                                                      for a in params.get("args", [])))
            elif method == "Runtime.exceptionThrown":
                report.console_errors.append(params.get("exceptionDetails", {}).get("text", "exception"))
            elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
                report.console_errors.append(params["entry"].get("text", ""))
            elif method == "Network.requestWillBeSent":
                requested = params.get("request", {}).get("url", "")
                if not requested.startswith(("file:", "data:", "about:")):
                    report.external_requests.append(requested)
        self._events = [e for e in self._events if e.get("sessionId") != session]
        self.send("Target.closeTarget", {"targetId": target})
        return report
