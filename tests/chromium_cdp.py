"""Headless Chromium driven over the DevTools protocol on a pipe (--remote-debugging-pipe: no port).

Used by the browser test of the replay: load a local HTML file offline, collect console errors,
uncaught exceptions and network requests, evaluate JavaScript and take a screenshot.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

CHROMIUM = "/usr/lib/chromium/chromium"  # the binary; /usr/bin/chromium is a shell wrapper


def unavailable_reason() -> str | None:
    """Why headless Chromium cannot run here (None when it can)."""
    if not os.path.isfile(CHROMIUM) or not os.access(CHROMIUM, os.X_OK):
        return f"{CHROMIUM} not found (Debian package 'chromium'; .ci/run installs it)"
    if shutil.which("timeout") is None:
        return "coreutils 'timeout' not found"
    try:
        out = subprocess.run([CHROMIUM, "--version"], capture_output=True, timeout=30, text=True)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{CHROMIUM} --version failed: {exc}"
    if out.returncode != 0:
        return f"{CHROMIUM} --version exited {out.returncode}: {out.stderr.strip()[:200]}"
    return None


class Browser:
    """One headless Chromium process with a single page, spoken to over fds 3 / 4."""

    def __init__(self, width: int = 1280, height: int = 800, timeout_s: int = 120):
        self.profile = tempfile.mkdtemp(prefix="plfsep-chromium-")
        cmd_r, cmd_w = os.pipe()
        res_r, res_w = os.pipe()
        # move the child's ends above the low fds so dup2 onto 3 and 4 cannot clobber one another
        child_in = fcntl.fcntl(cmd_r, fcntl.F_DUPFD_CLOEXEC, 10)
        child_out = fcntl.fcntl(res_w, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(cmd_r)
        os.close(res_w)

        def in_child():
            os.dup2(child_in, 3)
            os.dup2(child_out, 4)

        args = ["timeout", "-s", "KILL", str(timeout_s), CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
                "--no-first-run", "--no-default-browser-check", "--disable-extensions",
                "--host-resolver-rules=MAP * ~NOTFOUND",  # offline: any host lookup fails
                f"--user-data-dir={self.profile}", f"--window-size={width},{height}",
                "--remote-debugging-pipe", "about:blank"]
        self.stderr = open(os.path.join(self.profile, "stderr.log"), "wb")
        self.proc = subprocess.Popen(args, preexec_fn=in_child, close_fds=False, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=self.stderr, start_new_session=True)
        os.close(child_in)
        os.close(child_out)
        self.w, self.r = cmd_w, res_r
        self.buf = b""
        self.next_id = 0
        self.events: list[dict] = []
        self.session = None

    # -- protocol ------------------------------------------------------------------------------------
    def _read(self, timeout: float) -> list[dict]:
        ready, _, _ = select.select([self.r], [], [], timeout)
        if not ready:
            return []
        chunk = os.read(self.r, 1 << 20)
        if not chunk:
            raise RuntimeError("chromium closed the DevTools pipe; stderr: " + self._stderr_tail())
        self.buf += chunk
        *msgs, self.buf = self.buf.split(b"\0")
        return [json.loads(m) for m in msgs if m]

    def _stderr_tail(self) -> str:
        self.stderr.flush()
        try:
            return Path(self.stderr.name).read_text(errors="replace")[-1500:]
        except OSError:
            return ""

    def call(self, method: str, params: dict | None = None, timeout: float = 60.0, session: bool = True) -> dict:
        """Send one command and wait for its result (events arriving meanwhile are kept)."""
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params or {}}
        if session and self.session:
            msg["sessionId"] = self.session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self._read(0.2):
                if m.get("id") == self.next_id:
                    if "error" in m:
                        raise RuntimeError(f"{method}: {m['error']}")
                    return m.get("result", {})
                self.events.append(m)
        raise TimeoutError(f"{method}: no answer within {timeout} s; stderr: {self._stderr_tail()}")

    def wait_event(self, method: str, timeout: float = 60.0) -> dict:
        """Wait for an event (also one that already arrived)."""
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            for m in self.events[seen:]:
                if m.get("method") == method:
                    return m
            seen = len(self.events)
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {method} within {timeout} s")
            self.events.extend(self._read(0.2))

    def pump(self, seconds: float) -> None:
        """Collect events for a while."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.events.extend(self._read(min(0.2, max(end - time.monotonic(), 0.0))))

    # -- page ------------------------------------------------------------------------------------------
    def open(self, path: Path, load_timeout: float = 90.0) -> None:
        """Attach to the page and load a local file."""
        targets = []
        deadline = time.monotonic() + 30
        while not targets and time.monotonic() < deadline:
            targets = [t for t in self.call("Target.getTargets", session=False)["targetInfos"] if t["type"] == "page"]
            if not targets:
                time.sleep(0.2)
        if not targets:
            raise RuntimeError("chromium opened no page")
        self.session = self.call("Target.attachToTarget", {"targetId": targets[0]["targetId"], "flatten": True},
                                 session=False)["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            self.call(f"{domain}.enable")
        self.call("Page.navigate", {"url": Path(path).resolve().as_uri()})
        self.wait_event("Page.loadEventFired", load_timeout)

    def evaluate(self, expression: str, timeout: float = 60.0):
        """Value of a JavaScript expression (returned by value)."""
        res = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                             "awaitPromise": True}, timeout=timeout)
        if "exceptionDetails" in res:
            raise RuntimeError(f"JavaScript error: {res['exceptionDetails']}")
        return res["result"].get("value")

    def screenshot(self, path: Path) -> Path:
        """Write a PNG of the viewport."""
        data = self.call("Page.captureScreenshot", {"format": "png"}, timeout=120)["data"]
        Path(path).write_bytes(base64.b64decode(data))
        return Path(path)

    def errors(self) -> list[str]:
        """Console errors, uncaught exceptions and error log entries seen so far."""
        out = []
        for m in self.events:
            meth, p = m.get("method"), m.get("params", {})
            if meth == "Runtime.exceptionThrown":
                d = p.get("exceptionDetails", {})
                out.append("exception: " + str(d.get("exception", {}).get("description") or d.get("text")))
            elif meth == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append("console.error: " + " ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif meth == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append("log: " + p["entry"].get("text", ""))
        return out

    def requests(self) -> list[str]:
        """URLs of every network request the page made."""
        return [m["params"]["request"]["url"] for m in self.events if m.get("method") == "Network.requestWillBeSent"]

    def close(self) -> None:
        """End the Chromium we started (its whole process group, by id) and remove its profile."""
        try:
            os.write(self.w, json.dumps({"id": 0, "method": "Browser.close"}).encode() + b"\0")
            self.proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            pass
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()
        for fd in (self.w, self.r):
            try:
                os.close(fd)
            except OSError:
                pass
        self.stderr.close()
        shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
