"""The plant's end of the controller link: the TCP listener or the serial device, and reading it.

Kept apart from the stepping loop (:mod:`plant_sim.process`).
"""

from __future__ import annotations

import selectors
import socket
import time
from typing import Any

from interfaces.frames import FrameIntake
from interfaces.mavlink import MavlinkStream
from interfaces.realtime import poll_recv
from interfaces.serial_link import open_serial
from plant_sim.plant_io import PlantConfig

IDLE_FLUSH_S = 0.002
"""A link idle this long with a partial frame held back is flushed (:meth:`FrameIntake.flush`)."""


class PlantLinkError(RuntimeError):
    """The flight controller did not connect, disconnected, or stopped answering."""


def listen(host: str, port: int) -> socket.socket:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind((host, port))
    srv.listen(1)
    return srv


def open_link(cfg: PlantConfig, srv: socket.socket | None, why: str) -> socket.socket:
    """The controller's byte stream: the next TCP connection on ``srv``, or the serial device opened."""
    if cfg.serial_device:
        try:
            return open_serial(cfg.serial_device, cfg.baud, cfg.accept_timeout_s).as_socket()
        except ConnectionError as exc:
            raise PlantLinkError(f"{exc} ({why})") from exc
    assert srv is not None
    srv.settimeout(cfg.accept_timeout_s)
    try:
        conn, _ = srv.accept()
    except TimeoutError as exc:
        raise PlantLinkError(f"no flight controller connected within {cfg.accept_timeout_s} s ({why})") from exc
    return conn


def read_link(link: MavlinkStream, sel: selectors.BaseSelector, intake: FrameIntake, spin_s: float,
               timeout_s: float) -> list[Any]:
    """Messages that arrive on the plant link within ``timeout_s`` (empty on timeout), through the never-raising
    intake; with ``spin_s`` (:attr:`PlantConfig.spin_s`, lockstep) the socket is polled that long before the
    blocking wait. A closed socket marks ``link.closed`` and flushes the intake."""
    if spin_s > 0 and not intake.pending_bytes:
        start = time.perf_counter()
        data = poll_recv(link.sock, min(timeout_s, spin_s))
        if data is not None:
            if not data:
                link.closed = True
                return intake.flush()
            return intake.feed(data)
        timeout_s -= time.perf_counter() - start
    if intake.pending_bytes:
        # a false start (a stray start marker) may hold a real frame back until more bytes come;
        # a stream idle for IDLE_FLUSH_S releases it (in lockstep nothing else would come)
        if not sel.select(max(0.0, min(timeout_s, IDLE_FLUSH_S))):
            return intake.flush()
    elif not sel.select(max(0.0, timeout_s)):
        return []
    try:
        data = link.sock.recv(65536)
    except (BlockingIOError, InterruptedError):
        return []
    except OSError:
        data = b""
    if not data:
        link.closed = True
        return intake.flush()
    return intake.feed(data)
