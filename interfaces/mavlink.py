"""The project's MAVLink 2 dialect: generated from ``interfaces/dialect/hsv.xml`` at start time.

The dialect includes pymavlink's ``common.xml`` and adds five private messages with float
fields (ids 52000+; SERVICE.md: the standard HIL messages overflow at hypersonic speed):

``HSV_VEHICLE_STATE`` (52000)
    plant -> controller, one per control step k: ``time_usec`` (simulated, us), ``step`` (k),
    ``plant_step``, the 9 states of :mod:`interfaces.state` as IEEE doubles (ft, ft/s, rad),
    the plant's deadline-miss counter and flags (lockstep, final).
``HSV_ACTUATOR_COMMAND`` (52001)
    controller -> plant, answering step k: ``phi``, ``delta_e_rad`` (doubles), the active mode,
    saturation flags and the controller's compute time.
``HSV_CONTROLLER_STATUS`` (52002)
    controller -> ground stations (from :data:`COMPONENT_ID_HSV`, as ``HSV_TELEMETRY``): mode sigma,
    proposed mode, waiting flag, scheduling point, dwell timers, the six polytope weights, the Lyapunov
    value, references, counters.
``HSV_INJECTION`` (52003)
    controller -> plant, a fault or disturbance injection (:mod:`interfaces.injection`), sent just
    before the command of the control step it starts at.
``HSV_TELEMETRY`` (52004)
    controller -> a ground station that asked for it (``MAV_CMD_SET_MESSAGE_INTERVAL``): one
    control step, the fields and types of :class:`interfaces.topics.TelemetrySample` (how the C
    flight software, which has no zenoh library, reaches the zenoh topics and the recording).

:func:`load_dialect` runs pymavlink's mavgen once per dialect content (about 0.1 s) into a
cache directory (``$HSV_MAVLINK_CACHE`` or ``~/.cache/hsv-slpv/mavlink``) and imports the
generated module. :class:`MavlinkStream` frames and parses messages on a connected socket
without pymavlink's connection classes (whose ``tcpin`` accepts one peer lazily).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import selectors
import shutil
import socket
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any, Final

from interfaces.topics import TelemetrySample

DIALECT_XML: Final[Path] = Path(__file__).with_name("dialect") / "hsv.xml"
"""The dialect definition (includes common.xml)."""

MSG_ID_VEHICLE_STATE: Final[int] = 52000
MSG_ID_ACTUATOR_COMMAND: Final[int] = 52001
MSG_ID_CONTROLLER_STATUS: Final[int] = 52002
MSG_ID_INJECTION: Final[int] = 52003
MSG_ID_TELEMETRY: Final[int] = 52004

SYSTEM_ID_VEHICLE: Final[int] = 1
"""MAVLink system id of the vehicle (plant and flight controller)."""
COMPONENT_ID_AUTOPILOT: Final[int] = 1
"""Component id of the flight controller (MAV_COMP_ID_AUTOPILOT1)."""
COMPONENT_ID_HSV: Final[int] = 25
"""Component id of the flight controller's HSV_* messages to ground stations (MAV_COMP_ID_USER1, a private id).

A station that knows only the common dialect cannot parse them; sent by the autopilot component they
would show as gaps in its sequence numbers (pymavlink, QGroundControl count them as lost). From a
component of their own they leave the autopilot's sequence whole, and count consecutively themselves."""
FIRST_HSV_MSG_ID: Final[int] = 52000
"""The private messages' ids start here (:data:`MSG_ID_VEHICLE_STATE`)."""
COMPONENT_ID_SIMULATOR: Final[int] = 200
"""Component id of the plant simulator (a private component id)."""
SYSTEM_ID_GCS: Final[int] = 255
"""System id ground stations use by convention."""
COMPONENT_ID_GCS: Final[int] = 190
"""MAV_COMP_ID_MISSIONPLANNER, the usual ground-station component id."""
MAV_CMD_SET_MESSAGE_INTERVAL: Final[int] = 511
"""common.xml's command a ground station streams a message with (param1 its id, param2 the interval in us)."""

STATE_FLAG_LOCKSTEP: Final[int] = 1
"""HSV_STATE_FLAGS: the plant waits for the command answering this step."""
STATE_FLAG_FINAL: Final[int] = 2
"""HSV_STATE_FLAGS: last state of the flight, no command expected."""
STATE_FLAG_INPUT_SATURATED: Final[int] = 4
"""HSV_STATE_FLAGS: the previous command was clipped by the plant."""
STATE_FLAG_INITIAL: Final[int] = 8
"""HSV_STATE_FLAGS: initial state; the controller resets on it and answers nothing."""
STATE_FLAG_RESUME: Final[int] = 16
"""HSV_STATE_FLAGS: first state sent to a controller that re-joins a running flight."""

_loaded: dict[str, ModuleType] = {}


def _cache_root() -> Path:
    env = os.environ.get("HSV_MAVLINK_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hsv-slpv" / "mavlink"


def _generate(xml_path: Path, out_py: Path) -> None:
    """Run mavgen on ``xml_path`` (with pymavlink's common.xml beside it) into ``out_py``."""
    from pymavlink.generator import mavgen

    common_dir = Path(mavgen.__file__).resolve().parent.parent / "dialects" / "v20"
    out_py.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_py.parent) as tmp:
        tmp_dir = Path(tmp)
        for name in ("common.xml", "standard.xml", "minimal.xml"):
            shutil.copy(common_dir / name, tmp_dir / name)
        shutil.copy(xml_path, tmp_dir / "hsv.xml")
        opts = mavgen.Opts(str(tmp_dir / "hsv"), wire_protocol="2.0", language="Python3", validate=False)
        sink = io.StringIO()
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            ok = mavgen.mavgen(opts, [str(tmp_dir / "hsv.xml")])
        generated = tmp_dir / "hsv.py"
        if ok is False or not generated.exists():
            raise RuntimeError(f"{xml_path}: mavgen failed:\n{sink.getvalue()}")
        os.replace(generated, out_py)  # atomic: concurrent starters never see half a file


def load_dialect(xml_path: Path = DIALECT_XML) -> ModuleType:
    """Return the generated pymavlink module of the project dialect (generated on first use).

    Parameters
    ----------
    xml_path : Path
        Dialect XML; the default is the project's ``interfaces/dialect/hsv.xml``.

    Returns
    -------
    ModuleType
        The mavgen module (``MAVLink`` class, ``MAVLink_*_message`` classes, enums).
    """
    content = xml_path.read_bytes()
    import pymavlink

    key = hashlib.sha256(content + getattr(pymavlink, "__version__", "").encode()).hexdigest()[:16]
    if key in _loaded:
        return _loaded[key]
    out_py = _cache_root() / key / "hsv_dialect.py"
    if not out_py.exists():
        _generate(xml_path, out_py)
    spec = importlib.util.spec_from_file_location(f"hsv_mavlink_dialect_{key}", out_py)
    if spec is None or spec.loader is None:
        raise RuntimeError(f"cannot import the generated dialect {out_py}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    _loaded[key] = module
    return module


def pack_frame(mav: Any, msg: Any) -> bytes:
    """``msg`` framed by the sender ``mav`` (its ids, its signing), whose sequence number then advances.

    pymavlink advances ``seq`` only in ``MAVLink.send``; a frame packed with ``msg.pack(mav)`` and
    written otherwise must advance it here, or every frame goes out with the same number and a station
    counts the link as lossy. One sender object per link and component: each counts on its own.
    """
    data = bytes(msg.pack(mav))
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(data)
    return data


class MavlinkStream:
    """One MAVLink 2 byte stream on a connected TCP socket: encode, send, parse.

    Parameters
    ----------
    sock : socket.socket
        A connected stream socket (TCP_NODELAY is set here on TCP sockets).
    dialect : ModuleType
        The generated dialect module (:func:`load_dialect`), or pymavlink's ``common``.
    source_system, source_component : int
        Ids written in the header of what this side sends.
    """

    def __init__(self, sock: socket.socket, dialect: ModuleType, *, source_system: int, source_component: int) -> None:
        self.sock = sock
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.mav: Any = dialect.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self.closed = False
        self.messages_sent = 0
        self.messages_received = 0
        self._backlog: list[Any] = []

    def fileno(self) -> int:
        """File descriptor, for selectors."""
        return self.sock.fileno()

    def send(self, msg: Any) -> None:
        """Pack ``msg`` with this stream's sequence number (:func:`pack_frame`) and send it (blocking)."""
        self.sock.sendall(pack_frame(self.mav, msg))
        self.messages_sent += 1

    def send_or_close(self, msg: Any) -> bool:
        """:meth:`send`, but a link reset or broken under it (the peer died between our reads:
        ECONNRESET, EPIPE) marks the stream closed and returns False instead of raising; a closed
        stream sends nothing. The owner's next read then reports the loss as for an EOF."""
        if self.closed:
            return False
        try:
            self.send(msg)
        except OSError:
            self.closed = True
            return False
        return True

    def send_bytes(self, data: bytes) -> None:
        """Send pre-packed bytes (one message packed by another stream, for broadcast)."""
        self.sock.sendall(data)
        self.messages_sent += 1

    def read_available(self) -> list[Any]:
        """Read what the socket holds now (one ``recv``) and return the complete messages.

        Marks the stream closed when the peer has closed its end. Bad data is skipped.
        """
        try:
            data = self.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError:
            self.closed = True
            return []
        if not data:
            self.closed = True
            return []
        msgs = self.mav.parse_buffer(data) or []
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        self.messages_received += len(good)
        return good

    def recv_match(self, msg_type: str | None = None, *, timeout_s: float) -> Any:
        """Wait up to ``timeout_s`` for a message (of ``msg_type`` when given); None on timeout.

        Messages of other types that arrive before it are dropped; those after it are kept
        for the next call.
        """
        deadline = time.monotonic() + timeout_s
        with selectors.DefaultSelector() as sel:
            sel.register(self.sock, selectors.EVENT_READ)
            while True:
                while self._backlog:
                    m = self._backlog.pop(0)
                    if msg_type is None or m.get_type() == msg_type:
                        return m
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.closed:
                    return None
                if sel.select(remaining):
                    self._backlog.extend(self.read_available())

    def close(self) -> None:
        """Close the socket."""
        self.closed = True
        with contextlib.suppress(OSError):
            self.sock.close()


def telemetry_message(mav: Any, sample: TelemetrySample) -> Any:
    """``HSV_TELEMETRY`` of one control step (the fields of ``sample`` in order, the weights as one array)."""
    s = tuple(sample)
    return mav.hsv_telemetry_encode(*s[:20], list(s[20:26]), *s[26:])


def telemetry_sample_of(msg: Any) -> TelemetrySample:
    """The :class:`interfaces.topics.TelemetrySample` an ``HSV_TELEMETRY`` carries (float32 fields as
    float32 on both sides, so the packed record is byte for byte the controller's)."""
    weights = list(msg.weights)
    values = [getattr(msg, name) for name in _TELEMETRY_HEAD] + weights + [getattr(msg, n) for n in _TELEMETRY_TAIL]
    return TelemetrySample(*values)


_TELEMETRY_HEAD: Final[tuple[str, ...]] = TelemetrySample._fields[:20]
_TELEMETRY_TAIL: Final[tuple[str, ...]] = TelemetrySample._fields[26:]
