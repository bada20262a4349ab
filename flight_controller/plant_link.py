"""The controller's plant link: one MAVLink 2 stream to the plant (TCP, or a serial line), read without blocking
or raising.

:class:`PlantLink` is what the process loop (:mod:`flight_controller.process`) talks to the plant
through: it connects (:func:`connect_plant`), reads (a bounded spin first when configured,
:func:`flight_controller.link.spin_receive`), answers a step with its command after the
injections that start there (:class:`flight_controller.injector.InjectionRelay`), and reports
what its intake refused. Sending never raises: a reset link is marked closed and the loop's next
look at it ends the flight as "plant disconnected".
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import Any

from flight_controller.fc_config import FlightControllerConfig, FlightControllerSummary
from flight_controller.injector import InjectionRelay
from flight_controller.link import receive, spin_receive
from interfaces.frames import FrameIntake, LinkReport
from interfaces.mavlink import COMPONENT_ID_AUTOPILOT, SYSTEM_ID_VEHICLE, MavlinkStream
from interfaces.serial_link import open_serial
from interfaces.signing import PLANT_LINK_ID, STRICT_POLICY, install_signing


class PlantLink:
    """The plant side of one flight (module docstring).

    Parameters
    ----------
    config : FlightControllerConfig
    summary : FlightControllerSummary
        Receives the injection counters.
    """

    def __init__(self, config: FlightControllerConfig, summary: FlightControllerSummary) -> None:
        self.config = config
        self.summary = summary
        self.stream: MavlinkStream | None = None
        self.intake: FrameIntake | None = None
        self.up = False
        """True from the connection until the link closes."""
        self.injections = InjectionRelay(config.control_period_s)

    def attach(self, stream: MavlinkStream) -> None:
        """Use ``stream`` (connected and signed) as the plant link."""
        self.stream = stream
        self.intake = FrameIntake(stream.mav)
        self.up = True

    @property
    def frames_rejected(self) -> int:
        """Frames the intake refused (SYS_STATUS ``errors_count2``)."""
        return self.intake.counters.rejected if self.intake is not None else 0

    @property
    def closed(self) -> bool:
        """Whether the attached stream reached its end (EOF, reset)."""
        return self.stream is not None and self.stream.closed

    def read(self) -> list[Any]:
        """What the socket holds now (:func:`flight_controller.link.receive`)."""
        if self.stream is None or self.intake is None:
            return []
        return receive(self.stream, self.intake)

    def spin(self, wait_s: float) -> list[Any] | None:
        """Poll for up to ``min(wait_s, config.spin_s)`` (None when nothing came; the loop then blocks)."""
        if self.stream is None or self.intake is None or self.intake.pending_bytes:
            return None
        return spin_receive(self.stream, self.intake, min(wait_s, self.config.spin_s))

    def send(self, msg: Any) -> bool:
        """Send without raising (:meth:`MavlinkStream.send_or_close`); False on a closed or reset link."""
        return self.stream is not None and self.stream.send_or_close(msg)

    def answer(self, msg: Any, phi: float, delta_e_rad: float, compute_us: float, mode: int, flags: int,
               say: Callable[[int, str], None], publish: Callable[..., None]) -> bool:
        """Answer the state ``msg`` of step k: first the injections starting at k (``HSV_INJECTION``, each
        told by ``say(severity, text)`` and ``publish("injection", ...)``), then ``HSV_ACTUATOR_COMMAND``."""
        if self.stream is None:
            return False
        mav = self.stream.mav
        if self.injections.pending:
            period_s = self.config.control_period_s
            for inj in self.injections.due(msg.step):
                self.send(mav.hsv_injection_encode(round(inj.start_step * period_s * 1e6), inj.start_step,
                                                   inj.n_steps, list(inj.values), self.injections.sent % 65536,
                                                   inj.kind))
                self.summary.injections_applied += 1
                text = inj.describe(period_s)
                say(5, text)
                publish("injection", injection=inj.name, step=inj.start_step, n_steps=inj.n_steps,
                        values=list(inj.values), text=text)
        return self.send(mav.hsv_actuator_command_encode(msg.time_usec, msg.step, phi, delta_e_rad, compute_us,
                                                         mode, flags))

    def report(self) -> LinkReport | None:
        """The intake's rejection report (None before a connection)."""
        return self.intake.report() if self.intake is not None else None

    def close(self) -> None:
        """Close the stream (idempotent)."""
        if self.stream is not None:
            self.stream.close()


def connect_plant(cfg: FlightControllerConfig, dialect: Any, hello: Any,
                  wait: Callable[[float], None]) -> MavlinkStream:
    """Connect to the plant, retrying for ``cfg.connect_timeout_s`` (``wait(s)`` between attempts keeps
    the ground stations served), sign the link when configured, and say hello (the plant waits for
    our first message before it talks). With ``cfg.plant_serial`` the link is that serial device
    (:func:`interfaces.serial_link.open_serial`; the loop's heartbeats to the plant repeat the hello).

    Raises
    ------
    ConnectionError
        The plant did not answer in time (the serial device could not be opened in time).
    """
    deadline = time.monotonic() + cfg.connect_timeout_s
    while cfg.plant_serial:
        try:
            sock = open_serial(cfg.plant_serial, cfg.plant_baud, 0.0).as_socket()
            break
        except ConnectionError:
            if time.monotonic() > deadline:
                raise
            wait(0.05)
    while not cfg.plant_serial:
        try:
            sock = socket.create_connection((cfg.plant_host, cfg.plant_port), timeout=1.0)
            break
        except OSError as exc:
            if time.monotonic() > deadline:
                raise ConnectionError(
                    f"plant at {cfg.plant_host}:{cfg.plant_port} not reachable within {cfg.connect_timeout_s} s"
                ) from exc
            wait(0.05)
    sock.settimeout(None)
    stream = MavlinkStream(sock, dialect, source_system=SYSTEM_ID_VEHICLE, source_component=COMPONENT_ID_AUTOPILOT)
    if cfg.plant_signing_key is not None:
        install_signing(stream.mav, cfg.plant_signing_key, policy=STRICT_POLICY, link_id=PLANT_LINK_ID,
                        sign_outgoing=True)
    stream.send(hello)
    return stream
