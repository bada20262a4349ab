"""Robust MAVLink frame intake: arbitrary bytes in, valid messages out, every rejection counted.

:class:`FrameIntake` finds frames itself and hands each complete candidate to the dialect's
``MAVLink.decode`` (CRC, signature via :mod:`interfaces.signing`, unpacking). It never raises on
any input: pymavlink's ``MAVError``, ``struct.error`` and anything else a decoder raises are caught
and counted.

Why not pymavlink's own ``parse_buffer`` with ``robust_parsing``: after a bad candidate it skips
the candidate's whole declared length, so a truncated frame swallows the valid frame behind it
(measured with 2.4.50: a 5-byte fragment followed by two heartbeats yields one heartbeat). Here a
candidate that fails its CRC (or has an unknown id, whose CRC cannot be checked) costs one byte:
scanning resumes right after its start marker, so a valid frame behind a fragment is recovered.
A candidate whose CRC passed but whose signature or payload is refused is dropped whole.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, TypeAlias

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
HEADER_LEN_V1 = 6
HEADER_LEN_V2 = 10
CRC_LEN = 2
SIGNATURE_BLOCK_LEN = 13
IFLAG_SIGNED = 0x01
MAX_FRAME_LEN = HEADER_LEN_V2 + 255 + CRC_LEN + SIGNATURE_BLOCK_LEN
"""Longest possible MAVLink 2 frame (280 bytes): the most a partial frame ever holds back."""


LinkReport: TypeAlias = dict[str, dict[str, int]]
"""A link's counts in ``summary.json`` and status: ``frames`` and, with signing installed, ``signing``."""


def link_report(frames: RejectionCounts, guard: Any | None) -> LinkReport:
    """The :data:`LinkReport` of a link's frame counters and its signature guard (None: no signing)."""
    out = {"frames": frames.as_dict()}
    if guard is not None:
        out["signing"] = guard.counters.as_dict()
    return out


class RejectionCounts:
    """Counters of received frames whose ``rejected`` is the sum of the fields named in ``REJECTIONS``."""

    REJECTIONS: ClassVar[tuple[str, ...]] = ()

    @property
    def rejected(self) -> int:
        """All rejections."""
        return sum(int(getattr(self, name)) for name in self.REJECTIONS)

    def as_dict(self) -> dict[str, int]:
        """Plain counts for ``summary.json`` and status displays (includes ``rejected``)."""
        counts = {name: int(value) for name, value in vars(self).items()}
        counts["rejected"] = self.rejected
        return counts


@dataclass
class IntakeCounters(RejectionCounts):
    """Bytes and frames seen by one :class:`FrameIntake`.

    Byte accounting (always true): ``bytes_in == bytes_accepted + bytes_discarded + pending``,
    where ``pending`` is :attr:`FrameIntake.pending_bytes`. Rejections count candidate frames
    (a start marker followed by enough bytes), except ``garbage`` which counts runs of bytes
    skipped while looking for a start marker.

    Attributes
    ----------
    bytes_in, bytes_accepted, bytes_discarded : int
    accepted : int
        Messages returned.
    garbage : int
        Runs of bytes that are not a frame start.
    bad_header : int
        MAVLink 2 header with unknown incompatibility flags (its length cannot be trusted).
    bad_crc : int
        Checksum mismatch (corruption, or a start marker inside other data).
    unknown_id : int
        Message id not in the dialect (the CRC of such a frame cannot be checked).
    bad_signature : int
        Refused by the signing policy; the reason is in the :class:`~interfaces.signing.SigningCounters`.
    bad_payload : int
        Any other decode failure.
    truncated : int
        Incomplete candidate dropped at the end of a datagram or by :meth:`FrameIntake.flush`.
    """

    bytes_in: int = 0
    bytes_accepted: int = 0
    bytes_discarded: int = 0
    accepted: int = 0
    garbage: int = 0
    bad_header: int = 0
    bad_crc: int = 0
    unknown_id: int = 0
    bad_signature: int = 0
    bad_payload: int = 0
    truncated: int = 0

    REJECTIONS: ClassVar[tuple[str, ...]] = (
        "garbage", "bad_header", "bad_crc", "unknown_id", "bad_signature", "bad_payload", "truncated")


class FrameIntake:
    """Feed raw bytes from one link; get the valid messages; never raises.

    Parameters
    ----------
    mav : MAVLink
        An instance of any generated dialect's ``MAVLink`` class (e.g. ``conn.mav`` of a
        ``mavutil`` connection), with signing installed by :func:`interfaces.signing.install_signing`
        when a key is configured. Only its ``decode`` is used; its parse buffer is left alone.

    Notes
    -----
    One intake per byte stream (per TCP connection, or per UDP peer): a partial frame is kept
    until its remaining bytes arrive. Use :meth:`feed_datagram` for UDP, where a frame never
    spans datagrams, and :meth:`flush` on a stream that has gone idle with bytes held back.
    """

    def __init__(self, mav: Any) -> None:
        self.mav = mav
        self.counters = IntakeCounters()
        self._buf = bytearray()
        self._in_garbage = False

    def report(self) -> LinkReport:
        """This link's counts (:func:`link_report`, with the guard that signing installed on ``mav``)."""
        return link_report(self.counters, getattr(self.mav, "hsv_guard", None))

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the start of a frame not yet complete."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Any]:
        """Append stream bytes; return the messages completed by them, in order."""
        chunk = bytes(data)
        self.counters.bytes_in += len(chunk)
        self._buf += chunk
        return self._drain(final=False)

    def feed_datagram(self, data: bytes | bytearray | memoryview) -> list[Any]:
        """Process one UDP datagram completely: incomplete candidates in it are dropped as truncated."""
        chunk = bytes(data)
        self.counters.bytes_in += len(chunk)
        self._buf += chunk
        return self._drain(final=True)

    def flush(self) -> list[Any]:
        """Treat the held-back bytes as complete (the stream went idle): recover any frame behind a false start."""
        return self._drain(final=True)

    def _discard(self, count: int) -> None:
        del self._buf[:count]
        self.counters.bytes_discarded += count

    def _drain(self, *, final: bool) -> list[Any]:
        out: list[Any] = []
        buf = self._buf
        while buf:
            start = _next_marker(buf)
            if start != 0:
                if not self._in_garbage:
                    self.counters.garbage += 1
                    self._in_garbage = True
                self._discard(len(buf) if start < 0 else start)
                continue
            self._in_garbage = False
            if len(buf) < 3:  # not even the length and flags yet
                if not final:
                    break
                self.counters.truncated += 1
                self._discard(1)
                continue
            frame_len = _frame_length(buf)
            if frame_len is None:
                self.counters.bad_header += 1
                self._discard(1)
                continue
            if len(buf) < frame_len:
                if not final:
                    break
                self.counters.truncated += 1
                self._discard(1)
                continue
            msg, well_formed = self._decode(bytearray(buf[:frame_len]))
            if msg is None:
                # a candidate whose CRC passed is a real frame: drop it whole; otherwise its start
                # marker may be a stray byte, so drop only that and look for a frame inside
                self._discard(frame_len if well_formed else 1)
                continue
            del buf[:frame_len]
            self.counters.bytes_accepted += frame_len
            self.counters.accepted += 1
            out.append(msg)
        return out

    def _decode(self, frame: bytearray) -> tuple[Any | None, bool]:
        """Decode one candidate: ``(message, True)``, or ``(None, CRC passed)`` with the reason counted.

        pymavlink's ``decode`` checks the CRC before the signature and the payload, so a
        signature or payload rejection means the frame's boundaries were right.
        """
        try:
            msg = self.mav.decode(frame)
        except Exception as exc:  # the decoder may raise MAVError, struct.error, or worse: count, never raise
            reason = str(exc)
            if "CRC" in reason:
                self.counters.bad_crc += 1
                return None, False
            if "signature" in reason:
                self.counters.bad_signature += 1
            else:
                self.counters.bad_payload += 1
            return None, True
        if msg is None or msg.get_msgId() < 0:  # MAVLink_unknown: no CRC extra, so the CRC was not checked
            self.counters.unknown_id += 1
            return None, False
        return msg, True


def _next_marker(buf: bytearray) -> int:
    """Index of the first MAVLink start marker, or -1."""
    v1 = buf.find(MAGIC_V1)
    v2 = buf.find(MAGIC_V2)
    if v1 < 0:
        return v2
    if v2 < 0:
        return v1
    return min(v1, v2)


def _frame_length(buf: bytearray) -> int | None:
    """Total length of the frame starting at ``buf[0]`` (a start marker, ``len(buf) >= 3``).

    ``None`` for a MAVLink 2 header with unknown incompatibility flags.
    """
    payload_len = buf[1]
    if buf[0] == MAGIC_V1:
        return HEADER_LEN_V1 + payload_len + CRC_LEN
    incompat_flags = buf[2]
    if incompat_flags & ~IFLAG_SIGNED:
        return None
    signature_len = SIGNATURE_BLOCK_LEN if incompat_flags & IFLAG_SIGNED else 0
    return HEADER_LEN_V2 + payload_len + CRC_LEN + signature_len
