"""The web viewer in a real browser: headless Chromium driven over the DevTools protocol (``hsv gs check-web``).

Chromium (Debian's ``chromium``) runs headless with WebGL through SwiftShader, a private profile,
and a host resolver that resolves nothing but loopback: the viewer's page asks for a web font, its
latest release, its examples and usage analytics from the internet, and those requests fail here
instead of leaving the machine (they are counted as ``blocked``). The page is opened on the viewer's
URL and polled once a second:

* the viewer's own state, from the page's ``_handle.viewer_state()`` (rerun 0.41's web handle; a
  protobuf whose fields were read off this version: the active recording, the time cursor of each
  timeline, the views of the blueprint), gives the recording's application id, the views shown
  (every view of :func:`ground_station.layout.view_titles`: both tabs and the side panels) and how
  far in ``sim_time`` the page has loaded;
* the console: an error or an uncaught exception of the app fails the check, but for the failed
  fetches of the blocked off-machine requests (one ``TypeError: Failed to fetch`` each), and so does
  a failed request to loopback (``ERR_INCOMPLETE_CHUNKED_ENCODING``: the stream cut off) or a panic.

It ends when the time cursor has reached ``until_sim_time_s`` (the flight's end: the summary is
logged at the last step), or at the timeout; it saves a screenshot then and reports the seconds
from the navigation to each milestone.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.parse
import urllib.request
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ground_station.layout import view_titles
from ground_station.viewer import die_with_this_process, is_loopback

__all__ = ["BrowserError", "ViewerState", "check_web_viewer", "find_chromium", "parse_viewer_state"]

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")


class BrowserError(RuntimeError):
    """Chromium could not be started or driven."""


def find_chromium() -> str | None:
    """Path of a Chromium on ``PATH`` (Debian's ``chromium`` first), or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def _fields(data: bytes) -> list[tuple[int, int | bytes]]:
    """The (field number, value) pairs of one protobuf message: varints as int, length-delimited as bytes."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(data, i)
            out.append((number, value))
        elif wire == 2:
            n, i = _varint(data, i)
            out.append((number, data[i:i + n]))
            i += n
        elif wire in (1, 5):
            i += 8 if wire == 1 else 4
        else:
            raise ValueError(f"protobuf wire type {wire}")
    return out


def _sub(data: int | bytes, number: int) -> list[int | bytes]:
    return [v for n, v in _fields(data) if n == number] if isinstance(data, bytes) else []


@dataclass(frozen=True)
class ViewerState:
    """What the viewer shows, from its state message."""

    recording: str
    """The active recording's URL (``about:recording?app_id=...``), empty before one is open."""
    views: tuple[str, ...]
    """The titles of the blueprint's views."""
    times: dict[str, int] = field(default_factory=dict)
    """Time cursor per timeline (nanoseconds for ``sim_time``, the step for ``step``)."""

    @property
    def app_id(self) -> str | None:
        """The active recording's application id."""
        query = urllib.parse.parse_qs(urllib.parse.urlparse(self.recording).query)
        return query.get("app_id", [None])[0]

    @property
    def sim_time_s(self) -> float | None:
        """The time cursor on ``sim_time`` in seconds (the newest data while the view follows it)."""
        ns = self.times.get("sim_time")
        return ns / 1e9 if ns is not None else None


def parse_viewer_state(data: bytes) -> ViewerState:
    """Decode rerun 0.41's viewer state: 1 the active recording, 3 its state (2: one entry per timeline: 1.1
    name, 3 the cursor, its value in the entry's only varint field), 5 one entry per view (3 its title)."""
    recording = next((v.decode(errors="replace") for v in _sub(data, 1) if isinstance(v, bytes)), "")
    views = tuple(t.decode(errors="replace") for view in _sub(data, 5) for t in _sub(view, 3) if isinstance(t, bytes))
    times: dict[str, int] = {}
    for state in _sub(data, 3):
        for timeline in _sub(state, 2):
            names = [n for ident in _sub(timeline, 1) for n in _sub(ident, 1) if isinstance(n, bytes)]
            cursor = [v for c in _sub(timeline, 3) if isinstance(c, bytes) for _, v in _fields(c) if isinstance(v, int)]
            if names and cursor:
                times[names[0].decode(errors="replace")] = cursor[0]
    return ViewerState(recording=recording, views=views, times=times)


class _Session:
    """One page's DevTools websocket: calls answered by id, events kept for :meth:`drain`."""

    def __init__(self, ws_url: str) -> None:
        from websockets.sync.client import connect

        self.ws = connect(ws_url, max_size=None, open_timeout=30)
        self.next_id = 0
        self.events: list[dict[str, Any]] = []

    def call(self, method: str, params: dict[str, Any] | None = None, timeout_s: float = 60.0) -> dict[str, Any]:
        self.next_id += 1
        ident = self.next_id
        self.ws.send(json.dumps({"id": ident, "method": method, "params": params or {}}))
        deadline = time.monotonic() + timeout_s
        while True:
            msg = json.loads(self.ws.recv(max(0.0, deadline - time.monotonic())))
            if msg.get("id") == ident:
                if "error" in msg:
                    raise BrowserError(f"{method}: {msg['error']}")
                return dict(msg.get("result", {}))
            self.events.append(msg)

    def drain(self, seconds: float) -> list[dict[str, Any]]:
        """The events of the next ``seconds``, and those kept since the last drain."""
        deadline = time.monotonic() + seconds
        with contextlib.suppress(TimeoutError):
            while (left := deadline - time.monotonic()) > 0:
                self.events.append(json.loads(self.ws.recv(left)))
        out, self.events = self.events, []
        return out

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        if "exceptionDetails" in result:
            return None
        return result.get("result", {}).get("value")

    def close(self) -> None:
        self.ws.close()


class _Chromium:
    """Headless Chromium with a private profile and the DevTools protocol on a loopback port of its choice."""

    def __init__(self, binary: str, window: tuple[int, int]) -> None:
        self.profile = Path(tempfile.mkdtemp(prefix="hsv-chromium-"))
        self.log = (self.profile / "chromium.log").open("wb")
        argv = [binary, "--headless=new", f"--user-data-dir={self.profile}", "--remote-debugging-address=127.0.0.1",
                "--remote-debugging-port=0", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                f"--window-size={window[0]},{window[1]}", "--no-first-run", "--no-default-browser-check",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-default-apps", "--disable-breakpad", "--metrics-recording-only",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost", "about:blank"]
        if os.geteuid() == 0:
            argv.insert(1, "--no-sandbox")  # Chromium refuses to run as root with its sandbox
        self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True, preexec_fn=die_with_this_process())

    def page_ws_url(self, timeout_s: float = 60.0) -> str:
        """The DevTools websocket of its first page (once it has written its port)."""
        port_file = self.profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise BrowserError(f"chromium exited ({self.proc.returncode}); see {self.profile / 'chromium.log'}")
            text = port_file.read_text() if port_file.is_file() else ""
            if "\n" in text:
                port = int(text.split()[0])
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as resp:
                    pages = [t for t in json.load(resp) if t.get("type") == "page"]
                if pages:
                    return str(pages[0]["webSocketDebuggerUrl"])
            time.sleep(0.1)  # poll period while chromium starts
        raise BrowserError(f"chromium gave no DevTools port within {timeout_s:g} s")

    def stop(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()
        shutil.rmtree(self.profile, ignore_errors=True)


def _host(url: str) -> str:
    return urllib.parse.urlparse(url).hostname or ""


class _Console:
    """The page's errors, the blocked off-machine requests and the failed loopback ones."""

    def __init__(self) -> None:
        self.requests: dict[str, str] = {}
        self.blocked: list[str] = []
        self.failed_fetches = 0
        self.errors: list[str] = []
        self.loopback_failures: list[str] = []

    def see(self, event: dict[str, Any]) -> None:
        method, params = event.get("method"), event.get("params", {})
        if method == "Network.requestWillBeSent":
            self.requests[params["requestId"]] = params["request"]["url"]
        elif method == "Network.loadingFailed":
            url = self.requests.get(params["requestId"], "")
            if url and not is_loopback(_host(url)):
                self.blocked.append(url)
            elif url and not params.get("canceled"):
                self.loopback_failures.append(f"{params.get('errorText')}: {url}")
        elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            if text.startswith("TypeError: Failed to fetch"):  # its stack follows
                self.failed_fetches += 1
            else:
                self.errors.append(text[:500])
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            self.errors.append(str(details.get("exception", {}).get("description", details.get("text")))[:500])

    def app_errors(self) -> list[str]:
        """Errors of the app: all but one failed fetch per blocked request."""
        blocked_fetches = len(self.blocked)
        extra = max(0, self.failed_fetches - blocked_fetches)
        return [*self.errors, *(["TypeError: Failed to fetch (not a blocked request)"] * extra),
                *self.loopback_failures]


def check_web_viewer(url: str, *, until_sim_time_s: float | None, screenshot: Path | None, timeout_s: float = 600.0,
                     window: tuple[int, int] = (1600, 1000), chromium: str | None = None) -> dict[str, Any]:
    """Open the web viewer at ``url`` in headless Chromium and check what it shows (module docstring).

    Parameters
    ----------
    url : str
        The viewer's page (``http://127.0.0.1:9090/?url=rerun%2Bhttp...``).
    until_sim_time_s : float or None
        Wait until the time cursor reaches this simulated time (the flight's end); None: until the layout
        and some data are shown.
    screenshot : Path or None
        Where to save a PNG of the page at the end.
    timeout_s : float
        Give up after this long (the report says how far it got).
    window : tuple of int
        The browser window's size in CSS pixels.
    chromium : str or None
        The browser binary (default: :func:`find_chromium`).

    Returns
    -------
    dict
        ``ok``, ``problems`` (why not), ``app_id``, ``views`` (count), ``missing_views``, ``sim_time_s``
        reached, ``loaded_s`` (navigation to ``until_sim_time_s``), ``layout_s`` (to the layout shown),
        ``progress`` (wall s, sim_time s pairs), ``app_errors``, ``blocked`` (off-machine requests refused),
        ``screenshot``.
    """
    binary = chromium or find_chromium()
    if binary is None:
        raise BrowserError(f"no Chromium found ({', '.join(CHROMIUM_NAMES)}): apt-get install chromium")
    if not is_loopback(_host(url)):
        raise BrowserError(f"the check opens loopback pages only, not {_host(url)!r}")
    browser = _Chromium(binary, window)
    console = _Console()
    progress: list[tuple[float, float]] = []
    state = ViewerState("", ())
    layout_s = loaded_s = None
    panicked = False
    try:
        session = _Session(browser.page_ws_url())
        try:
            for domain in ("Runtime", "Network", "Page"):
                session.call(f"{domain}.enable")
            t0 = time.monotonic()
            session.call("Page.navigate", {"url": url})
            while time.monotonic() - t0 < timeout_s:
                for event in session.drain(1.0):
                    console.see(event)
                raw = session.evaluate("window._handle ? Array.from(window._handle.viewer_state()) : null")
                if raw:
                    state = parse_viewer_state(bytes(raw))
                panicked = bool(session.evaluate("window._handle ? window._handle.has_panicked() : false"))
                now = time.monotonic() - t0
                if state.sim_time_s is not None and (not progress or state.sim_time_s != progress[-1][1]):
                    progress.append((round(now, 2), round(state.sim_time_s, 3)))
                if layout_s is None and state.app_id and state.views:
                    layout_s = round(now, 2)
                if panicked:
                    break
                reached = until_sim_time_s is None or (state.sim_time_s or 0.0) >= until_sim_time_s - 1e-6
                if layout_s is not None and state.sim_time_s is not None and reached:
                    loaded_s = round(now, 2)
                    break
            for event in session.drain(0.5):
                console.see(event)
            if screenshot is not None:
                shot = session.call("Page.captureScreenshot", {"format": "png"})
                screenshot.parent.mkdir(parents=True, exist_ok=True)
                screenshot.write_bytes(base64.b64decode(shot["data"]))
        finally:
            session.close()
    finally:
        browser.stop()
    missing = sorted((Counter(view_titles()) - Counter(state.views)).elements())
    problems = []
    if state.app_id != "hsv_slpv":
        problems.append(f"no hsv_slpv recording open (active: {state.recording or 'none'})")
    if missing:
        problems.append(f"views missing: {missing}")
    if loaded_s is None:
        problems.append(f"sim_time reached {state.sim_time_s} s, not {until_sim_time_s} s, in {timeout_s:g} s")
    if panicked:
        problems.append("the viewer panicked")
    errors = console.app_errors()
    if errors:
        problems.append(f"{len(errors)} console error(s) of the app")
    return {"ok": not problems, "problems": problems, "url": url, "app_id": state.app_id, "views": len(state.views),
            "missing_views": missing, "sim_time_s": state.sim_time_s, "until_sim_time_s": until_sim_time_s,
            "layout_s": layout_s, "loaded_s": loaded_s, "progress": progress, "app_errors": errors,
            "blocked": sorted(set(console.blocked)), "screenshot": str(screenshot) if screenshot else None}
