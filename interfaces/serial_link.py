"""The plant link on a serial line: pyserial opens the device, the project frames and parses over its descriptor.

A bench flight computer reaches its simulator over a UART, not TCP. :class:`SerialPort` opens a
device with pyserial (raw 8N1 at a baud rate, no flow control, exclusive, the input buffer
flushed on open) and presents the part of :class:`socket.socket` the links use (``recv``,
``sendall``, ``fileno``, ``close``, ``setblocking``, ``settimeout``), so that the same
:class:`interfaces.mavlink.MavlinkStream` and :class:`interfaces.frames.FrameIntake` carry the same
MAVLink 2 byte stream as on TCP. pymavlink's own serial transport is not used: it swaps its
parser for a MAVLink 1 one at the first MAVLink 2 byte unless ``MAVLINK20=1`` is set, losing the
dialect (measured while preparing issue 20), and it would parse differently from TCP.

What differs from TCP:

* no connection: the plant opens its device and waits for the controller's HEARTBEAT (the
  controller speaks first, as on TCP); bytes written before the other end opened its device are
  flushed by that open, and the controller repeats its HEARTBEAT every heartbeat period, so the
  hello is never lost for good;
* no end of stream while the line exists: a vanished peer is seen by the failsafe timeouts (a
  pseudo-terminal whose other side closed reads EIO or end of file, both reported as the end);
* the line has a rate: ``bytes * 10 / baud`` seconds per frame with 8N1 (bench/bench_serial.py
  measures the bytes per step and the baud each control rate needs; docs/service.md).

:class:`PtyPair` joins two pseudo-terminals back to back (``hsv pty-pair``; what socat's
``pty,raw pty,raw`` does) for tests and for ``hsv up --plant-link serial``: the plant opens one
device, the controller the other, and the pair counts the bytes each way. A pseudo-terminal has no
line rate: the baud is set but does not slow it.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import termios
import time
import tty
from typing import Any, Final, cast

DEFAULT_BAUD: Final[int] = 921600
"""Default line rate: the highest rate every common USB-UART bridge (FTDI, CP210x, CH340) and PX4's
companion links use; enough for 100 Hz with room, not for 1 kHz (docs/service.md, the serial link)."""

BITS_PER_BYTE_8N1: Final[int] = 10
"""Start bit, 8 data bits, stop bit."""


class SerialPort:
    """A serial device with the socket methods the plant link uses (module docstring).

    Parameters
    ----------
    device : str
        Path of the device (``/dev/ttyUSB0``, ``/dev/pts/7``).
    baud : int
        Line rate (8N1).
    write_timeout_s : float
        :meth:`sendall` gives up (``TimeoutError``) when the line takes no byte for this long.

    Raises
    ------
    OSError
        The device cannot be opened or configured (pyserial's ``SerialException`` is one).
    """

    family = None
    """Not an IP socket (:class:`interfaces.mavlink.MavlinkStream` sets TCP_NODELAY on those only)."""

    def __init__(self, device: str, baud: int = DEFAULT_BAUD, *, write_timeout_s: float = 5.0) -> None:
        import serial

        if baud <= 0:
            raise ValueError(f"baud must be positive, got {baud}")
        self.device = device
        self.baud = baud
        self.write_timeout_s = write_timeout_s
        self._serial: Any = serial.Serial(device, baudrate=baud, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                                          stopbits=serial.STOPBITS_ONE, timeout=0, xonxoff=False, rtscts=False,
                                          exclusive=True)
        self._fd: int = self._serial.fileno()
        os.set_blocking(self._fd, False)
        # VMIN 1: a read with nothing there fails with EAGAIN (pyserial's VMIN 0 makes it return 0 bytes,
        # which would read as the end of the stream)
        attrs = termios.tcgetattr(self._fd)
        attrs[6][termios.VMIN] = 1
        attrs[6][termios.VTIME] = 0
        termios.tcsetattr(self._fd, termios.TCSANOW, attrs)
        self.bytes_in = 0
        self.bytes_out = 0

    def fileno(self) -> int:
        """The device's descriptor (for selectors)."""
        return self._fd

    def recv(self, bufsize: int, flags: int = 0) -> bytes:
        """What the line holds now, up to ``bufsize`` bytes (the descriptor never blocks: ``flags`` is
        ignored); ``BlockingIOError`` when nothing is there, ``b""`` when the line hung up."""
        try:
            data = os.read(self._fd, bufsize)
        except BlockingIOError:
            raise
        except OSError as exc:
            if exc.errno == errno.EIO:  # a pseudo-terminal whose other side is gone
                return b""
            raise
        self.bytes_in += len(data)
        return data

    def sendall(self, data: bytes | bytearray | memoryview) -> None:
        """Write all of ``data``, waiting while the line's buffer is full (``TimeoutError`` after
        ``write_timeout_s`` without progress)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                n = 0
            if n:
                self.bytes_out += n
                view = view[n:]
                continue
            if not select.select([], [self._fd], [], self.write_timeout_s)[1]:
                raise TimeoutError(f"{self.device}: the line took no byte for {self.write_timeout_s} s")

    def setblocking(self, flag: bool) -> None:
        """Kept non-blocking (:meth:`recv` and :meth:`sendall` handle it)."""

    def settimeout(self, value: float | None) -> None:
        """Kept non-blocking (:meth:`recv` and :meth:`sendall` handle it)."""

    def close(self) -> None:
        """Close the device (idempotent)."""
        self._serial.close()

    def as_socket(self) -> socket.socket:
        """This port typed as the socket it stands in for (:class:`interfaces.mavlink.MavlinkStream`)."""
        return cast(socket.socket, self)


def open_serial(device: str, baud: int, timeout_s: float) -> SerialPort:
    """Open ``device``, retrying for ``timeout_s`` while it does not exist yet or is busy (a pair being
    set up, the other process not yet gone).

    Raises
    ------
    ConnectionError
        The device could not be opened in time (the last reason in the message).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return SerialPort(device, baud)
        except (OSError, ValueError) as exc:
            if isinstance(exc, ValueError) or time.monotonic() > deadline:
                raise ConnectionError(f"serial device {device} not usable within {timeout_s} s: {exc}") from exc
        time.sleep(0.05)  # retry period of the open, not a wait for readiness


def line_seconds(n_bytes: float, baud: float) -> float:
    """Time ``n_bytes`` take on an 8N1 line at ``baud``."""
    return n_bytes * BITS_PER_BYTE_8N1 / baud


class PtyPair:
    """Two pseudo-terminals joined back to back: what one end's process writes, the other's reads.

    The pair holds both terminal ends open itself, so either process may open, close and reopen its
    device without the other side seeing a hang-up. :meth:`run` copies bytes until :meth:`stop`
    (or a signal) and counts them each way.

    Parameters
    ----------
    links : tuple of str, optional
        Symbolic links to create to the two devices (replaced when they exist; removed by :meth:`close`).
    """

    def __init__(self, links: tuple[str, str] | None = None) -> None:
        self._masters: list[int] = []
        self._slaves: list[int] = []
        for _ in range(2):
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._masters.append(master)
            self._slaves.append(slave)
        self.devices: tuple[str, str] = (os.ttyname(self._slaves[0]), os.ttyname(self._slaves[1]))
        self.links = links
        if links is not None:
            for link, dev in zip(links, self.devices, strict=True):
                if os.path.lexists(link):
                    os.unlink(link)
                os.symlink(dev, link)
        self.bytes = [0, 0]
        """Bytes copied from device 0 to device 1, and from 1 to 0."""
        self._stop_r, self._stop_w = os.pipe()

    @property
    def names(self) -> tuple[str, str]:
        """The paths the processes open (the links when given, else the devices)."""
        return self.links if self.links is not None else self.devices

    def stop(self) -> None:
        """Make :meth:`run` return (safe from a signal handler or another thread)."""
        os.write(self._stop_w, b"x")

    def run(self) -> None:
        """Copy bytes both ways until :meth:`stop`."""
        a, b = self._masters
        other = {a: b, b: a}
        index = {a: 0, b: 1}
        pending: dict[int, bytearray] = {a: bytearray(), b: bytearray()}  # bytes waiting to be written to fd
        while True:
            want_write = [fd for fd, buf in pending.items() if buf]
            readable, writable, _ = select.select([a, b, self._stop_r], want_write, [])
            if self._stop_r in readable:
                return
            for fd in readable:
                try:
                    data = os.read(fd, 65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError as exc:
                    if exc.errno == errno.EIO:
                        continue
                    raise
                self.bytes[index[fd]] += len(data)
                pending[other[fd]] += data
                writable = [*writable, other[fd]]
            for fd in set(writable):
                buf = pending[fd]
                if not buf:
                    continue
                try:
                    n = os.write(fd, buf)
                except BlockingIOError:
                    continue
                del buf[:n]

    def close(self) -> None:
        """Close every descriptor and remove the links."""
        for fd in [*self._masters, *self._slaves, self._stop_r, self._stop_w]:
            try:
                os.close(fd)
            except OSError:
                pass
        if self.links is not None:
            for link in self.links:
                try:
                    os.unlink(link)
                except OSError:
                    pass
