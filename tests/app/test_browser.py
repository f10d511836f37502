"""report.html in a real browser: headless Chromium driven over the DevTools protocol.

Chromium talks the protocol over a pipe (``--remote-debugging-pipe``: commands on fd 3,
replies on fd 4, NUL-separated JSON), so nothing beyond the Debian ``chromium`` package is
needed. Checks: the page loads with no console error or uncaught exception, the 3D view
renders a canvas that is not blank (screenshot pixels), the compare table lists every
strategy. Skipped when Chromium is not installed.
"""

from __future__ import annotations

import base64
import io
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = next((p for p in (shutil.which("chromium"), shutil.which("chromium-browser"),
                             shutil.which("google-chrome"), "/usr/bin/chromium")
                 if p and os.path.exists(p)), None)

pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="Chromium not installed (apt-get install -y --no-install-recommends chromium)")

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-first-run",
         "--no-default-browser-check", "--disable-extensions", "--disable-sync",
         "--window-size=1300,1000", "--remote-debugging-pipe"]


class Browser:
    """A minimal DevTools-protocol client over Chromium's debugging pipe."""

    def __init__(self, timeout_s: float = 90.0) -> None:
        self.timeout_s = timeout_s
        self.profile = tempfile.mkdtemp(prefix="ofdpath-chromium-")
        cmd_r, cmd_w = os.pipe()    # we write commands, chromium reads fd 3
        resp_r, resp_w = os.pipe()  # chromium writes fd 4, we read

        def child_fds() -> None:
            a, b = os.dup(cmd_r), os.dup(resp_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(
            [CHROMIUM, *FLAGS, f"--user-data-dir={self.profile}", "about:blank"],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            # close_fds runs after preexec_fn and would close 3 and 4 again; every other
            # descriptor of ours is non-inheritable (closed on exec) anyway.
            preexec_fn=child_fds, close_fds=False)
        os.close(cmd_r)
        os.close(resp_w)
        self._w = os.fdopen(cmd_w, "wb", buffering=0)
        self._r = os.fdopen(resp_r, "rb", buffering=0)
        self._next = 0
        self.replies: dict[int, dict] = {}
        self.events: "queue.Queue[dict]" = queue.Queue()
        self.log: list[dict] = []
        self._lock = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._stderr: list[bytes] = []
        threading.Thread(target=lambda: self._stderr.extend(self.proc.stderr), daemon=True).start()
        self.session: str | None = None
        self.target: str | None = None

    def _read(self) -> None:
        buf = b""
        while True:
            chunk = self._r.read(1 << 16)
            if not chunk:
                break
            buf += chunk
            *msgs, buf = buf.split(b"\0")
            for m in msgs:
                msg = json.loads(m)
                with self._lock:
                    if "id" in msg:
                        self.replies[msg["id"]] = msg
                    else:
                        self.log.append(msg)
                    self._lock.notify_all()

    def send(self, method: str, params: dict | None = None, *, session: bool = True) -> dict:
        self._next += 1
        mid = self._next
        msg = {"id": mid, "method": method, "params": params or {}}
        if session and self.session:
            msg["sessionId"] = self.session
        self._w.write(json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout_s
        with self._lock:
            while mid not in self.replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise TimeoutError(f"{method}: no reply from chromium; stderr: "
                                       f"{b''.join(self._stderr)[-2000:].decode(errors='replace')}")
                self._lock.wait(min(left, 0.5))
            reply = self.replies.pop(mid)
        if "error" in reply:
            raise RuntimeError(f"{method}: {reply['error']}")
        return reply.get("result", {})

    def open(self, url: str) -> None:
        """Load ``url`` in a fresh tab (the previous one is closed, the log cleared)."""
        if self.session is not None:
            self.send("Target.closeTarget", {"targetId": self.target}, session=False)
        with self._lock:
            self.log.clear()
        self.target = target = self.send("Target.createTarget", {"url": "about:blank"},
                                         session=False)["targetId"]
        self.session = self.send("Target.attachToTarget", {"targetId": target, "flatten": True},
                                 session=False)["sessionId"]
        for dom in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.send(dom)
        self.send("Emulation.setDeviceMetricsOverride",
                  {"width": 1300, "height": 1000, "deviceScaleFactor": 1, "mobile": False})
        self.send("Page.navigate", {"url": url})

    def evaluate(self, expr: str):
        r = self.send("Runtime.evaluate", {"expression": expr, "returnByValue": True,
                                           "awaitPromise": True})
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def wait_for(self, expr: str, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                v = self.evaluate(expr)
            except RuntimeError:
                v = None
            if v:
                return v
            time.sleep(0.25)
        raise TimeoutError(f"page never satisfied {expr!r}; console: {self.errors()}")

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error log entries seen so far."""
        out = []
        with self._lock:
            log = list(self.log)
        for ev in log:
            m, p = ev.get("method"), ev.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append("console: " + " ".join(str(a.get("value", a.get("description")))
                                                  for a in p.get("args", [])))
            elif m == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append("exception: " + str(d.get("exception", {}).get("description", d.get("text"))))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append("log: " + p["entry"].get("text", ""))
        return out

    def requests_outside_file(self) -> list[str]:
        with self._lock:
            log = list(self.log)
        urls = [ev["params"]["entry"].get("url", "") for ev in log
                if ev.get("method") == "Log.entryAdded" and ev["params"]["entry"].get("source") == "network"]
        return [u for u in urls if u and not u.startswith(("file:", "data:", "blob:"))]

    def screenshot(self, selector: str) -> np.ndarray:
        """RGB pixels (h, w, 3) uint8 of the element ``selector`` (scrolled into view)."""
        rect = self.evaluate(
            f"(function(){{var e=document.querySelector({json.dumps(selector)});"
            "e.scrollIntoView();var r=e.getBoundingClientRect();"
            "return {x:r.left+window.scrollX,y:r.top+window.scrollY,w:r.width,h:r.height};})()")
        time.sleep(0.5)
        png = self.send("Page.captureScreenshot", {
            "format": "png", "captureBeyondViewport": True,
            "clip": {"x": rect["x"], "y": rect["y"], "width": rect["w"], "height": rect["h"],
                     "scale": 1}})["data"]
        import matplotlib.image as mpimg

        img = mpimg.imread(io.BytesIO(base64.b64decode(png)), format="png")
        return (np.asarray(img)[..., :3] * 255).astype(np.uint8)

    def close(self) -> None:
        try:
            self.send("Browser.close", session=False)
        except Exception:  # noqa: BLE001 - best effort, terminated below anyway
            pass
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def browser():
    b = Browser()
    try:
        yield b
    finally:
        b.close()


def synthetic_report(out: Path) -> tuple[Path, list[str]]:
    """A report from synthetic arrays (no pipeline): a wavy sheet, a zigzag with links and a
    retract, tool axes, a compare table of four strategies."""
    from ofdpath.report.html import write_report
    from ofdpath.surface.builtin import grid_faces

    n = 60
    x, y = np.meshgrid(np.linspace(-40, 40, n), np.linspace(-30, 30, n))
    z = 4 * np.sin(x / 12) * np.cos(y / 15)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    F = grid_faces(n, n)
    t = np.linspace(-40, 40, 400)
    rows = []
    link = []
    for k, yy in enumerate(np.linspace(-28, 28, 25)):
        xs = t if k % 2 == 0 else t[::-1]
        rows.append(np.column_stack([xs, np.full_like(xs, yy), 4 * np.sin(xs / 12) * np.cos(yy / 15)]))
        link.append(np.r_[2 if k in (0, 12) else 1, np.zeros(len(xs) - 1)])
    cc = np.vstack(rows)
    link = np.concatenate(link).astype(np.int8)
    feed = 20 + 15 * np.abs(np.sin(cc[:, 0] / 9))
    axis = np.tile([0.0, 0.0, 1.0], (len(cc), 1))
    strategies = ["auto", "iso-u", "iso-v", "zigzag"]
    compare = [{"strategy": s, "n_cc": 1000 + i, "length_mm": 500.0 + i, "time_s": 100.0 + 20 * i,
                "max_scallop_mm": 0.09, "scallop_ok_fraction": 0.999, "max_gouge_mm": 0.0,
                "improvement_pct": 0.0 if i == 0 else 100 * (20 * i) / (100 + 20 * i)}
               for i, s in enumerate(strategies)]
    summary = {"version": 1, "mesh": {"path": "synthetic", "vertices": len(V), "faces": len(F),
                                      "bbox_mm": [80, 60, 8]},
               "params": {"tool": {"radius_mm": 2.0}}, "timings_s": {"a": 0.1}}
    path = write_report(out / "report.html", summary, V=V, F=F, cc=cc, link=link,
                        feed_mm_s=feed, axis=axis, compare=compare, title="synthetic report")
    return path, strategies


def blank_reason(img: np.ndarray) -> str | None:
    """Why a screenshot of the 3D view looks blank, or None when something is drawn."""
    h, w = img.shape[:2]
    # The plot area: drop the legend/colour-bar margins, look at the middle.
    mid = img[h // 5: 4 * h // 5, w // 5: 4 * w // 5].reshape(-1, 3).astype(int)
    if mid.std(axis=0).max() <= 10:
        return "3D view is uniform (blank canvas)"
    colours = len(np.unique(mid // 8, axis=0))
    if colours <= 30:
        return f"3D view has only {colours} colours"
    non_white = float(np.mean(np.any(mid < 235, axis=1)))
    if non_white <= 0.05:
        return f"only {non_white:.1%} of the 3D view is drawn"
    return None


def test_checks_can_fail(browser, tmp_path):
    """The console and pixel checks catch a broken page: a script error, an empty view."""
    page = tmp_path / "broken.html"
    page.write_text("<!DOCTYPE html><html><body><div id='viewer' style='width:900px;"
                    "height:500px;background:#fff'>x</div><script>console.error('deliberate');"
                    "document.body.setAttribute('data-viewer','ready');undefinedFunction();"
                    "</script></body></html>")
    browser.open(page.resolve().as_uri())
    browser.wait_for("document.body && document.body.getAttribute('data-viewer') === 'ready'")
    time.sleep(0.3)
    errs = browser.errors()
    assert any("deliberate" in e for e in errs) and any("undefinedFunction" in e for e in errs)
    assert blank_reason(browser.screenshot("#viewer")) is not None


def _check_page(browser: Browser, path: Path) -> None:
    browser.open(path.resolve().as_uri())
    browser.wait_for("document.body && document.body.getAttribute('data-viewer') === 'ready'")
    assert browser.evaluate("document.querySelectorAll('#viewer canvas').length") > 0
    # plotly writes this notice when WebGL is unavailable; the view would be empty.
    assert not browser.evaluate("document.body.innerText.includes('WebGL is not supported')")
    img = browser.screenshot("#viewer")
    assert img.shape[0] > 300 and img.shape[1] > 600
    problem = blank_reason(img)
    assert problem is None, problem
    errs = browser.errors()
    assert not errs, errs
    assert not browser.requests_outside_file()


def test_synthetic_report_renders(browser, tmp_path):
    path, strategies = synthetic_report(tmp_path)
    _check_page(browser, path)
    names = browser.evaluate(
        "Array.from(document.querySelectorAll('#compare tbody tr td:first-child'))"
        ".map(function(e){return e.textContent;})")
    assert names == strategies
    assert browser.wait_for("document.querySelectorAll('#compare-chart .bars path').length") >= len(strategies)
    note = browser.evaluate("document.getElementById('decimation').innerText")
    assert "Tool axes" in note


@pytest.mark.slow
def test_cli_demo_report_renders(browser, tmp_path):
    """``ofdpath demo --out DIR`` writes a report.html that renders (the shipped command): the
    real pipeline's report on the built-in surface, every section and image there."""
    import sys

    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "ofdpath", "demo", "--out", str(out),
                           "--verify-samples", "20000", "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr.strip()[-300:]
    assert (out / "report.html").exists()
    assert proc.stderr == ""  # --quiet: no progress output
    _check_page(browser, out / "report.html")
    text = browser.evaluate("document.body.innerText")
    for word in ("Cut simulation", "Parameters", "Stage timings", "max_scallop_mm"):
        assert word in text
    n_img = browser.evaluate("Array.from(document.images).filter(function(i){"
                             "return i.complete && i.naturalWidth > 0;}).length")
    assert n_img >= 6
