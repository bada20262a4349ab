"""Reading a MAVLink link without ever blocking or raising (shared by the plant link and the ground stations)."""

from __future__ import annotations

from typing import Any

from interfaces.frames import FrameIntake
from interfaces.mavlink import MavlinkStream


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
    if not data:
        stream.closed = True
        return intake.flush()
    msgs = intake.feed(data)
    stream.messages_received += len(msgs)
    return msgs
