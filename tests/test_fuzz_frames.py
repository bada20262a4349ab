"""Fuzzing the frame intake: random and mutated bytes never raise, and the counters always add up.

Valid frames are packed by pymavlink's generated ``common`` dialect (the reference encoder);
seeded loops give 10,000 random inputs and 10,000 mutated frame streams per run, hypothesis adds
shrinking search on top. Every input is fed to a fresh :class:`FrameIntake`, half of them behind
the command-link signing policy.
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common

from interfaces.frames import MAX_FRAME_LEN, FrameIntake
from interfaces.signing import SignatureGuard, setup_controller_command_signing

KEY = hashlib.sha256(b"fuzz key").digest()
T0 = 37_000_000_000_000  # fixed signing clock (10 us ticks since 2015)
N_RANDOM = 10_000
N_MUTATED = 10_000


class Wire:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


def _corpus(signed: bool) -> list[bytes]:
    """One frame of each kind: commands, parameters, telemetry with arrays and strings, MAVLink 1."""
    mav = common.MAVLink(Wire(), srcSystem=255, srcComponent=190)
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = T0
    mav.heartbeat_send(common.MAV_TYPE_GCS, common.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    mav.command_long_send(1, 1, 178, 0, 0, 9000.0, -1, 0, 0, 0, 0)
    mav.command_int_send(1, 1, 0, 186, 0, 0, 87_500.0, 0, 0, 0, 0, 0, 0.0)
    mav.param_set_send(1, 1, b"HSV_KP", 1.25, 9)
    mav.attitude_send(123_456, 0.01, 0.0207, -0.3, 1e-3, -2e-3, 0.0)
    mav.statustext_send(4, b"mode 2 -> 3 after dwell 1.25 s")
    mav.vfr_hud_send(2743.2, 2743.2, 90, 48, 26670.0, 0.5)
    mav.global_position_int_send(1000, 0, 0, 26_670_000, 26_670_000, 0, 0, 0, 0)
    frames = list(mav.file.frames)
    if not signed:
        v1 = common.MAVLink(None, srcSystem=255, srcComponent=190)
        frames.append(common.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True))
    return frames


PLAIN = _corpus(signed=False)
SIGNED = _corpus(signed=True)


def _intake(with_signing: bool) -> tuple[FrameIntake, SignatureGuard | None]:
    mav = common.MAVLink(None, srcSystem=1, srcComponent=1)
    guard = setup_controller_command_signing(mav, KEY, clock_ticks=lambda: T0) if with_signing else None
    return FrameIntake(mav), guard


def _feed(intake: FrameIntake, data: bytes, rng: random.Random | None, datagram: bool) -> list[object]:
    """Feed ``data`` whole (datagram) or in random chunks (stream, then flush)."""
    if datagram or rng is None:
        return intake.feed_datagram(data) if datagram else intake.feed(data) + intake.flush()
    out: list[object] = []
    pos = 0
    while pos < len(data):
        step = rng.randint(1, 64)
        out += intake.feed(data[pos : pos + step])
        assert intake.pending_bytes < MAX_FRAME_LEN  # bounded hold-back after every chunk
        pos += step
    return out + intake.flush()


def _check(intake: FrameIntake, guard: SignatureGuard | None, data: bytes, out: list[object]) -> None:
    """The accounting every input must satisfy."""
    c = intake.counters
    assert intake.pending_bytes == 0  # everything was flushed
    assert c.bytes_in == len(data) == c.bytes_accepted + c.bytes_discarded
    assert c.accepted == len(out)
    assert sum(len(m.get_msgbuf()) for m in out) == c.bytes_accepted  # type: ignore[attr-defined]
    for m in out:
        assert bytes(m.get_msgbuf()) in data  # type: ignore[attr-defined]  # nothing invented
    assert c.rejected <= c.bytes_discarded  # each rejection drops at least one byte ...
    assert (c.rejected == 0) == (c.bytes_discarded == 0)  # ... and no byte is dropped silently
    if guard is not None:
        accepted_by_guard = guard.counters.accepted_signed + guard.counters.accepted_unsigned
        assert c.bad_signature == guard.counters.rejected
        assert c.accepted <= accepted_by_guard <= c.accepted + c.bad_payload


def _random_bytes(rng: random.Random) -> bytes:
    """Random bytes with start markers and plausible lengths over-represented."""
    n = rng.randint(0, 400)
    pool = (0xFD, 0xFE, 0x00, 0x01, 0x09, 0x21, 0xFF)
    return bytes(rng.choice(pool) if rng.random() < 0.25 else rng.randrange(256) for _ in range(n))


def _mutate(rng: random.Random, frames: list[bytes]) -> bytes:
    """A few valid frames, then 1-4 random mutations."""
    data = bytearray(b"".join(rng.choice(frames) for _ in range(rng.randint(1, 4))))
    for _ in range(rng.randint(1, 4)):
        kind = rng.randrange(7)
        i = rng.randrange(len(data)) if data else 0
        if kind == 0 and data:  # bit flip
            data[i] ^= 1 << rng.randrange(8)
        elif kind == 1 and data:  # byte replaced
            data[i] = rng.randrange(256)
        elif kind == 2:  # random bytes inserted
            data[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 12)))
        elif kind == 3 and data:  # range deleted
            del data[i : i + rng.randint(1, 20)]
        elif kind == 4:  # truncated
            del data[i:]
        elif kind == 5:  # a prefix of a frame spliced in (a fragment)
            frag = rng.choice(frames)
            data[i:i] = frag[: rng.randint(1, len(frag) - 1)]
        else:  # a frame duplicated (replay on the same link)
            data[i:i] = rng.choice(frames)
    return bytes(data)


@pytest.mark.parametrize("seed", [0])
def test_random_bytes_never_raise_and_counters_add_up(seed: int) -> None:
    rng = random.Random(seed)
    totals = {"rejected": 0, "accepted": 0}
    for k in range(N_RANDOM):
        data = _random_bytes(rng)
        intake, guard = _intake(with_signing=k % 2 == 1)
        out = _feed(intake, data, rng, datagram=k % 3 == 0)
        _check(intake, guard, data, out)
        totals["rejected"] += intake.counters.rejected
        totals["accepted"] += len(out)
    assert totals["rejected"] > N_RANDOM  # the garbage was seen and counted


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned-frames", "signed-frames"])
def test_mutated_frames_never_raise_and_counters_add_up(signed: bool) -> None:
    rng = random.Random(1 + signed)
    frames = SIGNED if signed else PLAIN
    accepted = 0
    for k in range(N_MUTATED // 2):
        data = _mutate(rng, frames)
        intake, guard = _intake(with_signing=signed or k % 2 == 1)
        out = _feed(intake, data, rng, datagram=k % 3 == 0)
        _check(intake, guard, data, out)
        accepted += len(out)
    assert accepted > 0  # the unmutated frames in the streams got through


def _exhaustive_flips(frame: bytes, lo: int, hi: int) -> list[bytes]:
    out = []
    for i in range(lo, hi):
        for bit in range(8):
            flipped = bytearray(frame)
            flipped[i] ^= 1 << bit
            out.append(bytes(flipped))
    return out


@pytest.mark.parametrize("with_signing", [False, True], ids=["no-key", "key"])
def test_every_single_bit_flip_in_payload_or_crc_is_rejected(with_signing: bool) -> None:
    """CRC-16/MCRF4XX detects every single-bit error: no flipped frame may come out (exhaustive)."""
    frames = SIGNED if with_signing else PLAIN
    n = 0
    for frame in frames:
        header_len = 6 if frame[0] == 0xFE else 10
        payload_len = frame[1]
        for flipped in _exhaustive_flips(frame, header_len, header_len + payload_len + 2):
            intake, guard = _intake(with_signing)
            out = intake.feed_datagram(flipped)
            _check(intake, guard, flipped, out)
            assert all(bytes(m.get_msgbuf()) != flipped for m in out)
            assert intake.counters.bad_crc >= 1
            n += 1
    assert n == sum(8 * (f[1] + 2) for f in frames)


def test_every_single_bit_flip_in_the_signature_block_is_rejected_with_a_key() -> None:
    for frame in SIGNED:
        for flipped in _exhaustive_flips(frame, len(frame) - 13, len(frame)):
            intake, guard = _intake(with_signing=True)
            assert guard is not None
            out = intake.feed_datagram(flipped)
            _check(intake, guard, flipped, out)
            assert out == []
            assert guard.counters.bad_signature == 1 and intake.counters.bad_signature == 1
            assert intake.counters.bytes_discarded == len(frame)  # dropped whole: its CRC was right


def test_frames_behind_fragments_and_garbage_are_all_recovered() -> None:
    """Stock robust_parsing loses the frame behind a fragment; the intake resynchronises."""
    rng = random.Random(7)
    clean = [f for f in PLAIN if 0xFD not in f[1:] and 0xFE not in f[1:]]  # no marker inside: exact ground truth
    assert len(clean) >= 3
    lost_by_stock = 0
    for _ in range(500):
        expected: list[bytes] = []
        stream = bytearray()
        for _ in range(rng.randint(1, 6)):
            if rng.random() < 0.5:
                stream += bytes(rng.choice([b for b in range(256) if b not in (0xFD, 0xFE)]) for _ in range(5))
            frag = rng.choice(clean)
            stream += frag[: rng.randint(1, len(frag) - 1)]
            frame = rng.choice(clean)
            stream += frame
            expected.append(frame)
        intake, _ = _intake(with_signing=False)
        out = _feed(intake, bytes(stream), rng, datagram=False)
        assert [bytes(m.get_msgbuf()) for m in out] == expected  # type: ignore[attr-defined]
        stock = common.MAVLink(None)
        stock.robust_parsing = True
        good = [m for m in stock.parse_buffer(bytes(stream)) or [] if m.get_type() != "BAD_DATA"]
        lost_by_stock += len(expected) - len(good)
    assert lost_by_stock > 0


def test_clean_streams_decode_exactly_like_the_stock_parser() -> None:
    rng = random.Random(11)
    for _ in range(300):
        stream = b"".join(rng.choice(PLAIN) for _ in range(rng.randint(1, 8)))
        intake, _ = _intake(with_signing=False)
        out = _feed(intake, stream, rng, datagram=False)
        stock = common.MAVLink(None)
        reference = stock.parse_buffer(stream) or []
        assert [(m.get_type(), m.to_dict()) for m in out] == [  # type: ignore[attr-defined]
            (m.get_type(), m.to_dict()) for m in reference
        ]
        assert intake.counters.rejected == 0


def _fuzz_settings(examples: int) -> Callable[[Callable[..., None]], Callable[..., None]]:
    # derandomized: CI explores the same inputs every run (failures reproduce); deadline off on 2 cores
    return settings(
        max_examples=examples, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
    )


@_fuzz_settings(10_000)
@given(data=st.binary(max_size=600), datagram=st.booleans(), with_signing=st.booleans())
def test_hypothesis_raw_bytes(data: bytes, datagram: bool, with_signing: bool) -> None:
    intake, guard = _intake(with_signing)
    out = _feed(intake, data, random.Random(len(data)), datagram)
    _check(intake, guard, data, out)


@_fuzz_settings(3_000)
@given(
    parts=st.lists(
        st.one_of(
            st.sampled_from(PLAIN + SIGNED), st.binary(max_size=40), st.sampled_from(PLAIN).map(lambda f: f[:-3])
        ),
        max_size=8,
    ),
    with_signing=st.booleans(),
)
def test_hypothesis_frames_garbage_and_fragments(parts: list[bytes], with_signing: bool) -> None:
    data = b"".join(parts)
    intake, guard = _intake(with_signing)
    out = _feed(intake, data, random.Random(len(data)), datagram=False)
    _check(intake, guard, data, out)
