"""MAVLink 2 message signing: the acceptance policy and a lock-out-free signature check.

MAVLink 2 signs a frame with a 13-byte block: link id (1 byte), a 48-bit timestamp in 10 µs units
since 2015-01-01 00:00 UTC, and the first 6 bytes of ``sha256(secret_key + frame[:-6])``.
A receiver keeps the last accepted timestamp of each stream ``(link_id, system_id, component_id)``
and rejects timestamps that do not increase (replay), and a new stream whose timestamp is more
than one minute behind its own clock (stale).

pymavlink 2.4.50's generated ``MAVLink.check_signature`` stores the stream's timestamp *before*
it verifies the signature: a single forged frame with a far-future timestamp makes every later
genuine frame of that stream look like a replay, locking the legitimate sender out. Here the
signature is verified first and the stream state is touched only by a frame that verified
(:class:`SecureSigningMixin`). The fix works with any generated dialect's ``MAVLink`` class,
including one generated at run time: :func:`secure_mavlink_class` builds the subclass and
:func:`install_signing` converts an existing instance, such as a ``mavutil`` connection's ``.mav``.

Which frames must be signed is a :class:`SigningPolicy`: on the ground-station-to-controller link
every message must be signed except a small read-only allow-list (``HEARTBEAT`` and parameter
*reads*), so a stock ground station can still watch the telemetry. Every rejection is counted by
reason in :class:`SigningCounters`.

The keys (their files and where a process finds them) are :mod:`interfaces.signing_keys`.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from interfaces.frames import RejectionCounts
from interfaces.signing_keys import KEY_SIZE_BYTES

MAVLINK_EPOCH_UNIX_S = 1_420_070_400
"""2015-01-01 00:00:00 UTC, the origin of MAVLink 2 signing timestamps."""

TIMESTAMP_TICKS_PER_S = 100_000
"""Signing timestamps count 10 µs ticks."""

NEW_STREAM_WINDOW_TICKS = 60 * TIMESTAMP_TICKS_PER_S
"""A new stream is accepted if its timestamp is at most one minute behind the local clock (MAVLink spec)."""

SIGNATURE_BLOCK_LEN = 13
"""link id (1) + timestamp (6) + signature (6)."""

GROUND_STATION_LINK_ID = 1
"""Link id a ground station signs with (each concurrent station should use its own link id)."""

PLANT_LINK_ID = 2
"""Link id the plant and the controller sign with on the plant link."""

# Standard common.xml message ids used by the policies below.
MSG_ID_HEARTBEAT = 0
MSG_ID_SET_MODE = 11
MSG_ID_PARAM_REQUEST_READ = 20
MSG_ID_PARAM_REQUEST_LIST = 21
MSG_ID_PARAM_SET = 23
MSG_ID_COMMAND_INT = 75
MSG_ID_COMMAND_LONG = 76

COMMAND_MESSAGE_IDS = frozenset({MSG_ID_SET_MODE, MSG_ID_PARAM_SET, MSG_ID_COMMAND_INT, MSG_ID_COMMAND_LONG})
"""State-changing messages a controller acts on; :data:`COMMAND_LINK_POLICY` requires each to be signed."""

_TIMESTAMP = struct.Struct("<IH")


def mavlink_timestamp_now(unix_time_s: float | None = None) -> int:
    """The MAVLink 2 signing timestamp of ``unix_time_s`` (default: now).

    Parameters
    ----------
    unix_time_s : float, optional
        Seconds since the Unix epoch; the wall clock when omitted.

    Returns
    -------
    int
        10 µs ticks since 2015-01-01 00:00 UTC (never negative).
    """
    now_s = time.time() if unix_time_s is None else unix_time_s
    return max(0, int((now_s - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_TICKS_PER_S))


@dataclass(frozen=True)
class SigningPolicy:
    """Which received messages may arrive unsigned once a key is configured.

    Deny by default: every message id not listed in ``unsigned_allowed_ids`` must carry a valid
    signature, so a new command type is protected without editing the list.

    Attributes
    ----------
    name : str
        For status displays.
    unsigned_allowed_ids : frozenset of int
        Message ids accepted without a signature (they must not change the vehicle's state).
    allow_all_unsigned : bool
        Accept every unsigned message (a ground station watching unsigned telemetry); signed
        messages are still verified.
    """

    name: str
    unsigned_allowed_ids: frozenset[int] = frozenset()
    allow_all_unsigned: bool = False

    def accepts_unsigned(self, msg_id: int) -> bool:
        """Whether an unsigned message with this id is accepted."""
        return self.allow_all_unsigned or msg_id in self.unsigned_allowed_ids


COMMAND_LINK_POLICY = SigningPolicy(
    name="commands-signed",
    unsigned_allowed_ids=frozenset({MSG_ID_HEARTBEAT, MSG_ID_PARAM_REQUEST_READ, MSG_ID_PARAM_REQUEST_LIST}),
)
"""Controller side of the ground-station link: everything signed except heartbeats and parameter reads."""

STRICT_POLICY = SigningPolicy(name="all-signed")
"""Every message signed (the plant link, when it leaves loopback or a private network)."""

TELEMETRY_POLICY = SigningPolicy(name="telemetry-unsigned-ok", allow_all_unsigned=True)
"""Ground-station side: unsigned telemetry accepted, signed frames verified."""


@dataclass
class SigningCounters(RejectionCounts):
    """Received frames by signing outcome (one increment per frame that reached the check).

    Attributes
    ----------
    accepted_signed : int
        Valid signature, fresh timestamp.
    accepted_unsigned : int
        Unsigned, allowed by the policy (such frames never count as authenticated).
    unsigned : int
        Unsigned, refused by the policy.
    bad_signature : int
        Signature does not match the key (forged, corrupted, or signed with another key).
    replay : int
        Valid signature but timestamp not newer than the stream's last accepted one.
    stale : int
        Valid signature, new stream, timestamp more than one minute behind the local clock.
    """

    accepted_signed: int = 0
    accepted_unsigned: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replay: int = 0
    stale: int = 0

    REJECTIONS: ClassVar[tuple[str, ...]] = ("unsigned", "bad_signature", "replay", "stale")


@dataclass
class SignatureGuard:
    """The signing state attached to one ``MAVLink`` instance: policy, counters, clock.

    Created by :func:`install_signing`; the instance's ``check_signature`` and
    ``allow_unsigned_callback`` delegate here.

    Attributes
    ----------
    policy : SigningPolicy
    counters : SigningCounters
    clock_ticks : callable
        The local clock in 10 µs ticks since 2015 (:func:`mavlink_timestamp_now`); injectable for tests.
    """

    policy: SigningPolicy
    counters: SigningCounters = field(default_factory=SigningCounters)
    clock_ticks: Callable[[], int] = mavlink_timestamp_now
    # set by verify() when a signed frame failed, so the unsigned fallback pymavlink then asks for
    # is refused (a frame with a bad signature is never downgraded to "unsigned but allowed")
    _signed_frame_failed: bool = field(default=False, repr=False)

    def verify(self, mav: Any, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Check a signed frame; update the stream's timestamp only if it verifies.

        Order: signature first (a forged frame never touches the stream table, so it cannot
        lock out the genuine sender nor grow the table), then replay, then new-stream staleness
        against ``max(local send timestamp, local clock)``.

        Returns
        -------
        bool
            Whether the frame is accepted; the reason of a rejection is counted.
        """
        signing = mav.signing
        key: bytes = signing.secret_key
        link_id = msgbuf[-SIGNATURE_BLOCK_LEN]
        low, high = _TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
        timestamp = low + (high << 32)
        expected = hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6]
        self._signed_frame_failed = True
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            self.counters.bad_signature += 1
            return False
        stream_key = (link_id, src_system, src_component)
        last = signing.stream_timestamps.get(stream_key)
        if last is not None:
            if timestamp <= last:
                self.counters.replay += 1
                return False
        elif timestamp + NEW_STREAM_WINDOW_TICKS < max(signing.timestamp, self.clock_ticks()):
            self.counters.stale += 1
            return False
        signing.stream_timestamps[stream_key] = timestamp
        # like pymavlink: our next outgoing timestamp is never behind one we accepted
        signing.timestamp = max(signing.timestamp, timestamp)
        self._signed_frame_failed = False
        self.counters.accepted_signed += 1
        return True

    def allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        """pymavlink's ``allow_unsigned_callback``: the policy decision for an unsigned frame."""
        if self._signed_frame_failed:
            self._signed_frame_failed = False
            return False
        if self.policy.accepts_unsigned(msg_id):
            self.counters.accepted_unsigned += 1
            return True
        self.counters.unsigned += 1
        return False


class ClockedSigning:
    """pymavlink's per-connection signing state, with a send timestamp that follows the clock.

    Same attributes as the generated ``MAVLinkSigning`` (pymavlink reads and writes only these),
    except that reading :attr:`timestamp` never returns less than the local clock. pymavlink
    only adds 1 per signed frame to the timestamp set at setup, so after a long run its frames
    fall behind the wall clock and a receiver that restarts rejects the stream as stale; the
    MAVLink spec asks for the current time. The property covers every send path, including
    ``msg.pack(mav)`` without ``mav.send``.
    """

    def __init__(self, clock_ticks: Callable[[], int]) -> None:
        self.clock_ticks = clock_ticks
        self._timestamp = 0
        self.secret_key: bytes | None = None
        self.link_id = 0
        self.sign_outgoing = False
        self.allow_unsigned_callback: Callable[[Any, int], bool] | None = None
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self.sig_count = 0
        self.badsig_count = 0
        self.goodsig_count = 0
        self.unsigned_count = 0
        self.reject_count = 0

    @property
    def timestamp(self) -> int:
        """Next outgoing timestamp (10 µs ticks since 2015): ``max(stored, clock)``."""
        return max(self._timestamp, self.clock_ticks())

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._timestamp = value


class SecureSigningMixin:
    """Replaces a generated ``MAVLink`` class's ``check_signature`` (see :meth:`SignatureGuard.verify`).

    Use through :func:`secure_mavlink_class` / :func:`install_signing`; the dialect's own
    ``decode`` (CRC check, unpacking) is unchanged.
    """

    hsv_guard: SignatureGuard

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        """Signature check that cannot be used to lock out a sender."""
        return self.hsv_guard.verify(self, msgbuf, srcSystem, srcComponent)


_SECURE_CLASSES: dict[type[Any], type[Any]] = {}


def secure_mavlink_class(base_cls: type[Any]) -> type[Any]:
    """The subclass of a generated dialect's ``MAVLink`` class with the lock-out fix (cached).

    Parameters
    ----------
    base_cls : type
        ``<dialect module>.MAVLink`` of any mavgen-generated Python dialect.

    Returns
    -------
    type
        ``class Secure<base>(SecureSigningMixin, base_cls)``; ``base_cls`` itself if it already is one.
    """
    if issubclass(base_cls, SecureSigningMixin):
        return base_cls
    cls = _SECURE_CLASSES.get(base_cls)
    if cls is None:
        cls = type(f"Secure{base_cls.__name__}", (SecureSigningMixin, base_cls), {"__module__": __name__})
        _SECURE_CLASSES[base_cls] = cls
    return cls


def install_signing(
    mav: Any,
    key: bytes,
    *,
    policy: SigningPolicy,
    link_id: int,
    sign_outgoing: bool,
    clock_ticks: Callable[[], int] = mavlink_timestamp_now,
) -> SignatureGuard:
    """Turn on signing for a generated ``MAVLink`` instance, with the lock-out fix and counters.

    Converts ``mav`` in place to :func:`secure_mavlink_class` of its class (so a ``mavutil``
    connection or any other owner keeps using the same object) and gives it a
    :class:`ClockedSigning` state set the way ``mavutil.mavfile.setup_signing`` sets pymavlink's.

    Parameters
    ----------
    mav : MAVLink
        E.g. ``mavutil.mavlink_connection(...).mav`` or ``dialect.MAVLink(None)``.
    key : bytes
        32-byte secret (:func:`interfaces.signing_keys.load_key`).
    policy : SigningPolicy
        Which unsigned messages are accepted.
    link_id : int
        0..255, carried in every frame this side signs.
    sign_outgoing : bool
        Sign what this side sends.
    clock_ticks : callable, optional
        Local clock in signing ticks (for tests).

    Returns
    -------
    SignatureGuard
        Holds the :class:`SigningCounters` to report.

    Raises
    ------
    ValueError
        Key not 32 bytes, link id outside 0..255, or a MAVLink 1 dialect (which cannot sign).

    Notes
    -----
    A ``mavutil`` connection created with a MAVLink 1 dialect replaces its ``.mav`` when the first
    MAVLink 2 frame arrives, dropping whatever was installed on it: create connections with a
    MAVLink 2 dialect (``MAVLINK20=1`` before ``set_dialect``) — this function refuses a v1 one.
    """
    if len(key) != KEY_SIZE_BYTES:
        raise ValueError(f"signing key must be {KEY_SIZE_BYTES} bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise ValueError(f"link_id must be in 0..255, got {link_id}")
    wire_version = _wire_protocol_version(type(mav))
    if wire_version != "2.0":
        raise ValueError(f"signing needs a MAVLink 2 dialect; {type(mav).__module__} speaks {wire_version}")
    mav.__class__ = secure_mavlink_class(type(mav))
    guard = SignatureGuard(policy=policy, clock_ticks=clock_ticks)
    mav.hsv_guard = guard
    signing = ClockedSigning(clock_ticks)
    signing.timestamp = int(getattr(mav.signing, "timestamp", 0))
    signing.stream_timestamps = dict(getattr(mav.signing, "stream_timestamps", {}))
    signing.secret_key = bytes(key)
    signing.sign_outgoing = sign_outgoing
    signing.link_id = link_id
    signing.allow_unsigned_callback = guard.allow_unsigned
    mav.signing = signing
    return guard


def _wire_protocol_version(cls: type[Any]) -> str | None:
    """``WIRE_PROTOCOL_VERSION`` of the generated module that defines ``cls`` or a base of it.

    Read from the globals of the generated ``decode`` (a dialect loaded from a file by
    ``importlib`` need not be in ``sys.modules``).
    """
    for klass in cls.__mro__:
        decode = klass.__dict__.get("decode")
        if isinstance(decode, types.FunctionType):
            version = decode.__globals__.get("WIRE_PROTOCOL_VERSION")
            return None if version is None else str(version)
    return None


def setup_ground_station_signing(
    mav: Any,
    key: bytes,
    *,
    link_id: int = GROUND_STATION_LINK_ID,
    clock_ticks: Callable[[], int] = mavlink_timestamp_now,
) -> SignatureGuard:
    """Ground-station side: sign every command sent; accept unsigned telemetry (:data:`TELEMETRY_POLICY`)."""
    return install_signing(
        mav, key, policy=TELEMETRY_POLICY, link_id=link_id, sign_outgoing=True, clock_ticks=clock_ticks
    )


def setup_controller_command_signing(
    mav: Any,
    key: bytes,
    *,
    clock_ticks: Callable[[], int] = mavlink_timestamp_now,
) -> SignatureGuard:
    """Controller side of the ground-station link: commands must be signed (:data:`COMMAND_LINK_POLICY`).

    The controller's own telemetry stays unsigned so that stock ground stations can watch it.
    """
    return install_signing(
        mav, key, policy=COMMAND_LINK_POLICY, link_id=0, sign_outgoing=False, clock_ticks=clock_ticks
    )


def is_authenticated(msg: Any) -> bool:
    """Whether a received message carried a valid signature (``False`` for policy-allowed unsigned ones).

    With a key configured, act on a state-changing message or refresh the ground-station-link
    timer only when this is ``True``.
    """
    return bool(getattr(msg, "_signed", False))
