"""Reading a MAVLink link without ever blocking or raising (shared by the plant link and the ground stations)."""

from __future__ import annotations

import os
import socket
import time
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
    """Poll the socket without blocking for up to ``spin_s``: the messages of the first bytes that come
    (empty at EOF, the stream then closed), or None when nothing came (the caller then blocks).

    A process blocked in ``select`` is woken by the kernel when the bytes arrive, and on a virtual
    machine whose CPU halted meanwhile that wake-up goes through the hypervisor (tens of
    microseconds per step in lockstep); a bounded spin keeps the CPU running for the answer that is
    about to come.
    """
    sock = stream.sock
    end = time.perf_counter() + spin_s
    while True:
        try:
            data = sock.recv(65536, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            if time.perf_counter() >= end:
                return None
            os.sched_yield()  # the answering process may share this CPU
            continue
        except OSError:
            stream.closed = True
            return []
        return _take(stream, intake, data)
