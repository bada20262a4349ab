"""MAVLink sequence numbers on the plant link: every frame of each side numbered one more than the one before.

A lockstep flight of ``hsv plant`` and ``hsv fc`` (both controllers, the ``fc_impl`` fixture) through a byte
relay on loopback that forwards each direction unchanged and parses a copy: the plant's states and the
controller's heartbeats and commands each come with consecutive sequence numbers (modulo 256), and the
frames counted are the ones the two summaries count. (The ground-station port: tests/test_stock_gcs.py.)
"""

from __future__ import annotations

import itertools
import socket
import threading
from pathlib import Path
from typing import Any

from test_service import HSV, Proc, service_artifact

from interfaces.mavlink import COMPONENT_ID_AUTOPILOT, COMPONENT_ID_SIMULATOR, SYSTEM_ID_VEHICLE, load_dialect

__all__ = ["service_artifact"]

FLIGHT_S = 5.0


class CountingRelay:
    """Accepts one connection, connects it to ``127.0.0.1:target_port`` and copies the bytes both ways, each
    direction's frames parsed on the side: (source, sequence number, message type) in order of arrival."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.srv = socket.create_server(("127.0.0.1", 0))
        self.port = int(self.srv.getsockname()[1])
        self.frames: dict[str, list[tuple[tuple[int, int], int, str]]] = {"to_plant": [], "to_fc": []}
        self.threads: list[threading.Thread] = []
        self.srv.settimeout(60)
        self.acceptor = threading.Thread(target=self._accept, daemon=True)
        self.acceptor.start()

    def _accept(self) -> None:
        fc_side, _ = self.srv.accept()
        plant_side = socket.create_connection(("127.0.0.1", self.target_port), timeout=10)
        for src, dst, name in ((fc_side, plant_side, "to_plant"), (plant_side, fc_side, "to_fc")):
            src.settimeout(None)
            t = threading.Thread(target=self._copy, args=(src, dst, name), daemon=True)
            t.start()
            self.threads.append(t)

    def _copy(self, src: socket.socket, dst: socket.socket, name: str) -> None:
        parser = load_dialect().MAVLink(None)
        parser.robust_parsing = True
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            if not data:
                for s in (src, dst):
                    try:
                        s.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                return
            dst.sendall(data)
            for m in parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.frames[name].append(((m.get_srcSystem(), m.get_srcComponent()), m.get_seq(), m.get_type()))

    def join(self, timeout_s: float) -> None:
        self.acceptor.join(timeout_s)
        for t in self.threads:
            t.join(timeout_s)
        self.srv.close()


def test_plant_link_frames_are_numbered_one_by_one(tmp_path: Path, service_artifact: Path, fc_impl: str) -> None:
    plant = Proc([*HSV, "plant", "--lockstep", "--port", "0", "--scenario", "paper", "--duration", repr(FLIGHT_S),
                  "--start-gate"], tmp_path / "plant.log", stdin=True)
    fc: Proc | None = None
    try:
        relay = CountingRelay(plant.wait_event("ready")["port"])
        fc = Proc([*HSV, "fc", "--impl", fc_impl, "--artifact", str(service_artifact), "--plant-port",
                   str(relay.port), "--gs-port", "0", "--zenoh-mode", "off"], tmp_path / "fc.log")
        fc.wait_event("linked")
        plant.wait_event("hold")  # the start gate
        plant.send_line()
        plant_done: dict[str, Any] = plant.wait_event("done", timeout_s=120)["summary"]
        fc.wait_event("done", timeout_s=60)
        relay.join(30)
    finally:
        plant.stop()
        if fc is not None:
            fc.stop()
    steps = round(FLIGHT_S / 0.01)
    for name, source in (("to_fc", (SYSTEM_ID_VEHICLE, COMPONENT_ID_SIMULATOR)),
                         ("to_plant", (SYSTEM_ID_VEHICLE, COMPONENT_ID_AUTOPILOT))):
        frames = relay.frames[name]
        assert {src for src, _, _ in frames} == {source}, name
        seqs = [seq for _, seq, _ in frames]
        gaps = [(a, b) for a, b in itertools.pairwise(seqs) if (b - a) % 256 != 1]
        assert not gaps, (name, gaps[:5])
    kinds = [kind for _, _, kind in relay.frames["to_plant"]]
    assert kinds.count("HSV_ACTUATOR_COMMAND") == plant_done["commands_received"] == steps
    assert kinds.count("HEARTBEAT") >= 1  # the hello, and one a second
    assert len(relay.frames["to_fc"]) == plant_done["states_sent"] == steps + 2  # initial, every step, final
