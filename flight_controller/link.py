"""Reading a MAVLink link without ever blocking or raising (shared by the plant link and the ground stations)."""

from __future__ import annotations

from typing import Any

from interfaces.frames import FrameIntake
from interfaces.mavlink import MavlinkStream
from interfaces.realtime import poll_recv


def receive(stream: MavlinkStream, intake: FrameIntake, max_bytes: int = 65536) -> list[Any]:
    """Read what the socket holds now (up to ``max_bytes``) through the never-raising intake; mark the stream
    closed at EOF."""
    try:
        data = stream.sock.recv(max_bytes)
    except (BlockingIOError, InterruptedError):
        return []
    except OSError:
        stream.closed = True
        return []
    return _take(stream, intake, data)


def _take(stream: MavlinkStream, intake: FrameIntake, data: bytes) -> list[Any]:
    """The messages of ``data`` read from ``stream`` (empty ``data``: the end, the stream then closed)."""
    if not data:
        stream.closed = True
        return intake.flush()
    msgs = intake.feed(data)
    stream.messages_received += len(msgs)
    return msgs


def spin_receive(stream: MavlinkStream, intake: FrameIntake, spin_s: float) -> list[Any] | None:
    """Poll the socket for up to ``spin_s`` (:func:`interfaces.realtime.poll_recv`): the messages of the
    first bytes that come (empty at the end, the stream then closed), or None when nothing came."""
    data = poll_recv(stream.sock, spin_s)
    return None if data is None else _take(stream, intake, data)
