"""Which stock messages a ground station is streamed, and how often: MAV_CMD_SET_MESSAGE_INTERVAL per station.

Every station has its own :class:`StreamSchedule` of the streamed messages (:data:`STATUS_STREAM` at the
heartbeat period, 1 s; :data:`STEP_STREAM` at ``HSV_GS_RATE``, 10 Hz), so that what one station asks for
changes nothing for another. MAV_CMD_SET_MESSAGE_INTERVAL (511) sets a message's interval for the station
that asked: param2 in us, 0 the default rate, -1 stop, another negative (or beyond the int32 us of
MESSAGE_INTERVAL) DENIED; an interval shorter than the control period streams once per control period
(a shorter one would repeat the same step). HEARTBEAT stays at the heartbeat period (the link's
liveness: a change is DENIED). MAV_CMD_GET_MESSAGE_INTERVAL (510) answers MESSAGE_INTERVAL with the
interval in force for that station (-1 stopped, 0 a message not streamed). The intervals run on the
controller's monotonic clock, as the streams always did: in real time that is the vehicle's clock, in
lockstep at speed factor k a station gets k simulated seconds per interval.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from interfaces.mavlink import MSG_ID_CONTROLLER_STATUS

MSG_HEARTBEAT: Final[int] = 0
MSG_SYS_STATUS: Final[int] = 1
MSG_ATTITUDE: Final[int] = 30
MSG_LOCAL_POSITION_NED: Final[int] = 32
MSG_GLOBAL_POSITION_INT: Final[int] = 33
MSG_VFR_HUD: Final[int] = 74
MSG_ALTITUDE: Final[int] = 141
MSG_EXTENDED_SYS_STATE: Final[int] = 245

STATUS_STREAM: Final[tuple[int, ...]] = (MSG_SYS_STATUS, MSG_EXTENDED_SYS_STATE)
"""Streamed at the heartbeat period by default (HEARTBEAT itself goes out with the plant's, fixed)."""
STEP_STREAM: Final[tuple[int, ...]] = (MSG_ATTITUDE, MSG_VFR_HUD, MSG_GLOBAL_POSITION_INT, MSG_ALTITUDE,
                                       MSG_LOCAL_POSITION_NED, MSG_ID_CONTROLLER_STATUS)
"""Streamed at ``HSV_GS_RATE`` by default: built from the last control step, in this order."""
SCHEDULED: Final[tuple[int, ...]] = STATUS_STREAM + STEP_STREAM
DUE_SLACK_S: Final[float] = 5e-4
"""A message is due this much before its time: a loop turn a hair early (the clock's rounding, a state that
came 10 ms after the last one in 9.99 ms) still sends it, so a 10 ms interval is every 10 ms step, not every
other one."""
INT32_MAX: Final[int] = 2**31 - 1
INTERVAL_STOPPED: Final[int] = -1
INTERVAL_DEFAULT: Final[int] = 0


def interval_request(interval_us: float) -> int | None:
    """A SET_MESSAGE_INTERVAL param2 as kept by :class:`StreamSchedule`: :data:`INTERVAL_DEFAULT` for 0,
    :data:`INTERVAL_STOPPED` for -1, the interval in whole us (at least 1) for a positive one up to
    :data:`INT32_MAX`; None (DENIED) for anything else."""
    if interval_us == -1.0:
        return INTERVAL_STOPPED
    if not (math.isfinite(interval_us) and 0.0 <= interval_us <= INT32_MAX):
        return None
    return max(1, round(interval_us)) if interval_us > 0.0 else INTERVAL_DEFAULT


@dataclass(frozen=True)
class StreamTiming:
    """The intervals of the streams now (s): their defaults and the shortest one streamed."""

    status_s: float
    """The default of :data:`STATUS_STREAM` (the heartbeat period)."""
    step_s: float
    """The default of :data:`STEP_STREAM` (1 / ``HSV_GS_RATE``)."""
    floor_s: float
    """The shortest interval streamed (the control period)."""

    def default_s(self, msg_id: int) -> float:
        return self.status_s if msg_id in STATUS_STREAM else self.step_s


class StreamSchedule:
    """The streamed messages of one station: each one's interval (the default unless asked) and next time."""

    def __init__(self) -> None:
        self.asked_us: dict[int, int] = dict.fromkeys(SCHEDULED, INTERVAL_DEFAULT)
        """What the station asked for, per message (:func:`interval_request`)."""
        self.next_s: dict[int, float] = dict.fromkeys(SCHEDULED, 0.0)
        self.wake_s = 0.0
        """The earliest :attr:`next_s` (monotonic s): :meth:`due` has nothing to do before."""

    def interval_s(self, msg_id: int, timing: StreamTiming) -> float | None:
        """The interval in force for ``msg_id`` (s; None when stopped)."""
        asked = self.asked_us[msg_id]
        if asked == INTERVAL_STOPPED:
            return None
        return max(timing.floor_s, timing.default_s(msg_id) if asked == INTERVAL_DEFAULT else asked * 1e-6)

    def ask(self, msg_id: int, asked_us: int) -> None:
        """Take a station's interval for ``msg_id`` (from :func:`interval_request`); the message is due at once."""
        self.asked_us[msg_id] = asked_us
        self.next_s[msg_id] = 0.0
        self.wake_s = 0.0

    def due(self, now_s: float, timing: StreamTiming) -> list[int]:
        """The messages due at ``now_s`` (in :data:`SCHEDULED` order, :data:`DUE_SLACK_S` early), each then
        scheduled one interval after its last time, or after now when that has passed already (so the mean
        interval is the one asked for, and a stream that waited does not burst)."""
        if now_s + DUE_SLACK_S < self.wake_s:
            return []
        out = []
        for msg_id in SCHEDULED:
            due_s = self.next_s[msg_id]
            if now_s + DUE_SLACK_S < due_s:
                continue
            interval = self.interval_s(msg_id, timing)
            if interval is None:
                self.next_s[msg_id] = math.inf
                continue
            out.append(msg_id)
            self.next_s[msg_id] = due_s + interval if due_s + interval > now_s else now_s + interval
        self.wake_s = min(self.next_s.values())
        return out
