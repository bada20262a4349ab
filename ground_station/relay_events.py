"""The controller's zenoh events, derived from what a ground station receives (the relay's pure part).

A controller without zenoh (the C flight software) tells a station what it tells the Python
controller's zenoh events through STATUSTEXT (to every station, reason first), SYS_STATUS
(``errors_count3``: the failsafe bits, 1 Hz) and the telemetry. :class:`EventDeriver` turns them
back into the events of :mod:`interfaces.topics` (``statustext``, ``command``, ``injection``,
``failsafe``; ``mode_switch`` and ``supervisor_wait`` come from the telemetry itself,
:class:`interfaces.fc_zenoh.FlightControllerZenoh`), each as ``(kind, fields)``.

What cannot be derived, and what is done instead:

* a COMMAND_ACK goes to the station that sent the command only: a reference command is known from
  its STATUSTEXT (``reference H=... ft V=... ft/s``, ``reference refused: ...``), and its id from
  the reference component it changed (DO_CHANGE_SPEED 178 for V, DO_CHANGE_ALTITUDE 186 for H;
  an unchanged reference, or the first one before any telemetry, counts as 178; the rate-limited
  43000/43001 look the same); ``confirmation`` is 0. A DO_CHANGE_SPEED of -1 ("no change") says
  nothing and is not seen;
* a failsafe's event comes with its STATUSTEXT when the text is the Python controller's (which
  the C controller copies); a bit that changes in SYS_STATUS without such a text gives an event
  with an empty text, up to one SYS_STATUS period late.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

from interfaces.injection import (
    MAV_CMD_HSV_INJECT_ACTUATOR,
    MAV_CMD_HSV_INJECT_GUST,
    MAV_CMD_HSV_INJECT_KICK,
    MAV_CMD_HSV_INJECT_LINK_DROP,
)

MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_CHANGE_ALTITUDE = 186

FAILSAFE_BITS: dict[int, str] = {1: "state_lost", 2: "gcs_lost", 4: "state_rejected"}
"""SYS_STATUS ``errors_count3`` bits and the failsafe each is (``flight_controller.fc_config.FAILSAFE_*``)."""

_REFERENCE = re.compile(r"^reference H=(?P<h>[-+0-9.eEinfa]+) ft V=(?P<v>[-+0-9.eEinfa]+) ft/s$")
_UNSUPPORTED = re.compile(r"^command (?P<cmd>\d+) unsupported$")
_INJECT_KIND = (("inject gust", MAV_CMD_HSV_INJECT_GUST), ("inject kick", MAV_CMD_HSV_INJECT_KICK),
                ("inject plant link dropped", MAV_CMD_HSV_INJECT_LINK_DROP), ("inject ", MAV_CMD_HSV_INJECT_ACTUATOR))
_INJECT_NAME = {MAV_CMD_HSV_INJECT_GUST: "gust", MAV_CMD_HSV_INJECT_KICK: "kick",
                MAV_CMD_HSV_INJECT_ACTUATOR: "actuator", MAV_CMD_HSV_INJECT_LINK_DROP: "link_drop"}
_AT_STEP = re.compile(r"at step (?P<step>\d+)")
_FAILSAFE_TEXTS: tuple[tuple[str, str, bool], ...] = (
    # (start of the Python controller's text, failsafe kind, engaged)
    ("state stream lost", "state_lost", True),
    ("state stream back", "state_lost", False),
    ("non-finite plant state", "state_rejected", True),
    ("non-finite command", "command_nonfinite", True),
    ("plant state finite again", "state_rejected", False),
    ("ground station lost", "gcs_lost", True),
    ("ground station back", "gcs_lost", False),
)
_KIND_BIT = {"state_lost": 1, "gcs_lost": 2, "state_rejected": 4, "command_nonfinite": 4}


def injection_command_of(text: str) -> int:
    """The injection command an ``inject ...`` description (:meth:`interfaces.injection.Injection.describe`) is of."""
    for prefix, command in _INJECT_KIND:
        if text.startswith(prefix):
            return command
    return MAV_CMD_HSV_INJECT_ACTUATOR


class StatusTextAssembler:
    """MAVLink 2 STATUSTEXT chunks (``id``, ``chunk_seq``) back into texts."""

    def __init__(self) -> None:
        self._chunks: dict[int, list[str]] = {}

    def add(self, severity: int, raw: Any, ident: int) -> tuple[int, str] | None:
        """One STATUSTEXT; (severity, whole text) when it completes one, else None."""
        text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
        text = text.rstrip("\x00")
        if not ident:
            return severity, text
        parts = self._chunks.setdefault(ident, [])
        parts.append(text)
        if len(text) < 50:  # the last chunk is shorter than the field
            return severity, "".join(self._chunks.pop(ident))
        return None


class EventDeriver:
    """The events of one flight from a station's view (module docstring)."""

    def __init__(self) -> None:
        self.target: tuple[float, float] | None = None
        """The operator's (H, V) as last known (a reference text, or the telemetry's ``commanded_*``)."""
        self.failsafe_bits = 0
        """The failsafe bits as the events told so far."""

    def sample(self, commanded_altitude_ft: float, commanded_velocity_ftps: float) -> None:
        """The telemetry's operator target (the reference texts are compared with it)."""
        self.target = (commanded_altitude_ft, commanded_velocity_ftps)

    def statustext(self, severity: int, text: str) -> Iterator[tuple[str, dict[str, Any]]]:
        """The events of one whole STATUSTEXT: ``statustext`` itself, then what it says."""
        yield "statustext", {"severity": severity, "text": text}
        m = _REFERENCE.match(text)
        if m is not None:
            h, v = float(m["h"]), float(m["v"])
            command = MAV_CMD_DO_CHANGE_SPEED
            if self.target is not None and h != self.target[0] and v == self.target[1]:
                command = MAV_CMD_DO_CHANGE_ALTITUDE
            self.target = (h, v)
            yield "command", {"command": command, "confirmation": 0, "accepted": True, "reason": text}
            return
        if text.startswith("reference refused:") or text == "not linked to the plant yet":
            command = MAV_CMD_DO_CHANGE_ALTITUDE if "altitude" in text else MAV_CMD_DO_CHANGE_SPEED
            yield "command", {"command": command, "confirmation": 0, "accepted": False, "reason": text}
            return
        m = _UNSUPPORTED.match(text)
        if m is not None:
            yield "command", {"command": int(m["cmd"]), "confirmation": 0, "accepted": False, "reason": text}
            return
        if text.startswith("queued: inject"):
            command = injection_command_of(text.removeprefix("queued: "))
            yield "command", {"command": command, "confirmation": 0, "accepted": True, "reason": text}
            return
        if text.startswith("injection refused:"):
            yield "command", {"command": MAV_CMD_HSV_INJECT_GUST, "confirmation": 0, "accepted": False,
                              "reason": text}
            return
        if text.startswith("inject ") and severity == 5:
            command = injection_command_of(text)
            fields: dict[str, Any] = {"injection": _INJECT_NAME[command], "text": text}
            at = _AT_STEP.search(text)
            if at is not None:
                fields["step"] = int(at["step"])
            yield "injection", fields
            return
        for start, kind, engaged in _FAILSAFE_TEXTS:
            if text.startswith(start):
                bit = _KIND_BIT[kind]
                if engaged:
                    self.failsafe_bits |= bit
                    yield "failsafe", {"failsafe": kind, "engaged": True, "text": text}
                else:
                    self.failsafe_bits &= ~bit
                    yield "failsafe", {"failsafe": kind, "engaged": False, "text": text}
                return

    def sys_status(self, errors_count3: int) -> Iterator[tuple[str, dict[str, Any]]]:
        """Failsafe events for bits that changed without a text saying so."""
        for bit, kind in FAILSAFE_BITS.items():
            now = bool(errors_count3 & bit)
            if now != bool(self.failsafe_bits & bit):
                self.failsafe_bits ^= bit
                yield "failsafe", {"failsafe": kind, "engaged": now, "text": ""}
