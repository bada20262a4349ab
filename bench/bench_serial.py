"""Serial plant link benchmark: bytes per control step on the plant link, and the baud rate each control rate needs.

Prints one JSON object:

* ``frames`` -- the size of each plant-link frame as the project packs it (MAVLink 2 trims a payload's
  trailing zero bytes, so a state whose disturbance fields are zero is shorter; signing adds 13 bytes);
* ``measured`` -- lockstep flights of ``hsv plant --serial`` and ``hsv fc --plant-serial`` over a
  pseudo-terminal pair (``hsv pty-pair``, which counts the bytes each way) at 100 Hz and 1 kHz, calm and in
  moderate turbulence: bytes per step each way (plant -> controller: the state; controller -> plant: the
  command, and the controller's heartbeat once a wall second), and the lockstep rate;
* ``baseline`` -- the same flights over TCP in the same run: the bytes the two intakes accepted (equal to
  the serial ones: the same stream) and the lockstep rate;
* ``baud`` -- per control rate, the lowest standard rate that carries one step's exchange (state and
  command, 8N1: 10 bits a byte, the largest frames measured) within half the control period (the other
  half for the computation, the scheduling and a USB-UART's latency) and keeps each direction under half
  the line's capacity; and what 921600 baud (the default) leaves.

A pseudo-terminal has no line rate: the figures are bytes, turned into line time as ``bytes * 10 / baud``.

Usage: ``python bench/bench_serial.py [--artifact artifacts/gains-pdt.json] [--duration-s 20]``.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _common import argument_parser
from _service_common import free_port, hold_scenario_toml

from hsv.orchestrator import Child

STANDARD_BAUDS = (115200, 230400, 460800, 921600, 1500000, 2000000, 3000000, 4000000)
"""Rates common USB-UART bridges and flight-computer UARTs offer (FTDI FT232H and CP2102N reach 3 M; 4 M on
some on-board UARTs)."""
LINE_FRACTION = 0.5
"""A step's exchange may take at most this fraction of the control period on the wire."""
UTILISATION = 0.5
"""Each direction may use at most this fraction of the line's capacity."""
BITS_PER_BYTE = 10


def frame_sizes() -> dict[str, int]:
    """Sizes of the plant link's frames (bytes on the wire)."""
    from interfaces.mavlink import load_dialect
    from interfaces.signing import PLANT_LINK_ID, STRICT_POLICY, install_signing

    d = load_dialect()
    mav = d.MAVLink(None, srcSystem=1, srcComponent=200)
    state = dict(time_usec=123_450_000, step=12345, plant_step=123450, t_s=123.45, altitude_ft=86012.3,
                 velocity_ftps=8512.7, alpha_rad=0.0301, theta_rad=0.0312, pitch_rate_radps=1e-4, eta1=0.51,
                 eta1_dot_per_s=1e-3, eta2=0.22, eta2_dot_per_s=-2e-3, deadline_misses=0, flags=1)
    calm = mav.hsv_vehicle_state_encode(**state, truth_w1_ftps=0.0, truth_w2_ftps2=0.0, truth_gust_u_ftps=0.0,
                                        truth_gust_alpha_rad=0.0)
    gusty = mav.hsv_vehicle_state_encode(**state, truth_w1_ftps=0.3, truth_w2_ftps2=0.01, truth_gust_u_ftps=1.5,
                                         truth_gust_alpha_rad=2e-4)
    command = mav.hsv_actuator_command_encode(123_450_000, 12345, 0.21, 0.034, 45.0, 2, 0)
    heartbeat = mav.heartbeat_encode(1, 0, 0, 15, 4)
    injection = mav.hsv_injection_encode(1_000_000, 100, 50, [0.5, 0.01, 0.0, 0.0], 1, 1)
    sizes = {"vehicle_state_calm": len(calm.pack(mav)), "vehicle_state_turbulent": len(gusty.pack(mav)),
             "actuator_command": len(command.pack(mav)), "heartbeat": len(heartbeat.pack(mav)),
             "injection": len(injection.pack(mav))}
    signed = d.MAVLink(None, srcSystem=1, srcComponent=200)
    install_signing(signed, bytes(range(32)), policy=STRICT_POLICY, link_id=PLANT_LINK_ID, sign_outgoing=True)
    sizes["vehicle_state_turbulent_signed"] = len(gusty.pack(signed))
    sizes["actuator_command_signed"] = len(command.pack(signed))
    return sizes


def fly(tmp: Path, artifact: Path, *, period_s: float, duration_s: float, serial: bool,
        turbulence: str) -> dict[str, Any]:
    """One lockstep flight of plant and controller (zenoh off), over the pair or TCP; bytes each way and rate."""
    run = Path(tempfile.mkdtemp(dir=tmp))
    scenario = run / "hold.toml"
    scenario.write_text(hold_scenario_toml(name="bench-serial", description="serial link benchmark",
                                           duration_s=duration_s, control_period_s=period_s))
    children: list[Child] = []
    try:
        plant_link: list[str] = []
        fc_link: list[str] = []
        pair = None
        port = free_port()
        if serial:
            pair = Child("pty-pair", ["pty-pair"], run)
            children.append(pair)
            a, b = pair.wait_event("ready", 60)["devices"]
            plant_link, fc_link = ["--serial", a], ["--plant-serial", b]
        plant = Child("plant", ["plant", "--port", str(port), *plant_link, "--scenario", str(scenario),
                                "--lockstep", "--turbulence", turbulence, "--seed", "1"], run)
        children.append(plant)
        plant.wait_event("ready", 120)
        fc = Child("fc", ["fc", "--artifact", str(artifact), "--plant-port", str(port), *fc_link, "--gs-port", "0",
                          "--control-period", repr(period_s), "--zenoh-mode", "off"], run)
        children.append(fc)
        plant_done = plant.wait_event("done", 600)["summary"]
        fc_done = fc.wait_event("done", 60)["summary"]
        carried = None
        if pair is not None:
            import signal

            pair.proc.send_signal(signal.SIGINT)
            carried = pair.wait_event("done", 30)["bytes"]
    finally:
        for child in reversed(children):
            child.stop()
    steps = plant_done["steps"]
    down = fc_done["plant_link"]["frames"]["bytes_accepted"]  # what the controller's intake took
    up = plant_done["link"]["frames"]["bytes_accepted"]
    out = {"steps": steps, "plant_to_fc_bytes_per_step": down / steps, "fc_to_plant_bytes_per_step": up / steps,
           "steps_per_s": steps / plant_done["wall_s"], "realtime_factor": plant_done["realtime_factor"],
           "rejected": fc_done["plant_link"]["frames"]["rejected"] + plant_done["link"]["frames"]["rejected"]}
    if carried is not None:
        out["pair_bytes"] = carried
        out["pair_equals_intakes"] = carried["a_to_b"] == down and carried["b_to_a"] == up
    return out


def baud_needed(state_bytes: float, command_bytes: float, rate_hz: float) -> dict[str, Any]:
    """The lowest standard baud for one control rate (module docstring), and the line at 921600."""
    period_s = 1.0 / rate_hz
    latency_baud = BITS_PER_BYTE * (state_bytes + command_bytes) / (LINE_FRACTION * period_s)
    throughput_baud = BITS_PER_BYTE * max(state_bytes, command_bytes) * rate_hz / UTILISATION
    need = max(latency_baud, throughput_baud)
    standard = next((b for b in STANDARD_BAUDS if b >= need), None)

    def at(baud: int) -> dict[str, float]:
        wire_s = BITS_PER_BYTE * (state_bytes + command_bytes) / baud
        return {"exchange_ms": wire_s * 1e3, "exchange_fraction_of_period": wire_s / period_s,
                "state_direction_utilisation": BITS_PER_BYTE * state_bytes * rate_hz / baud}

    return {"rate_hz": rate_hz, "min_baud_latency": latency_baud, "min_baud_throughput": throughput_baud,
            "standard_baud": standard, "at_standard": at(standard) if standard else None, "at_921600": at(921600)}


def main() -> int:
    parser = argument_parser(__doc__)
    parser.add_argument("--duration-s", type=float, default=20.0, help="simulated seconds per flight")
    args = parser.parse_args()
    artifact = Path(args.artifact).resolve()
    if not artifact.exists():
        print(f"bench_serial: {artifact} missing (hsv design synthesize --method pdt --out {args.artifact})",
              file=sys.stderr)
        return 2
    t0 = time.monotonic()
    result: dict[str, Any] = {"benchmark": "serial", "frames": frame_sizes(), "measured": {}, "baseline": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for rate_hz in (100, 1000):
            for turbulence in ("none", "moderate"):
                name = f"{rate_hz}hz_{'calm' if turbulence == 'none' else 'turbulent'}"
                kw: dict[str, Any] = {"period_s": 1.0 / rate_hz, "duration_s": args.duration_s,
                                      "turbulence": turbulence}
                result["measured"][name] = fly(Path(tmp), artifact, serial=True, **kw)
                result["baseline"][name] = fly(Path(tmp), artifact, serial=False, **kw)
    worst_down = max(m["plant_to_fc_bytes_per_step"] for m in result["measured"].values())
    worst_up = max(m["fc_to_plant_bytes_per_step"] for m in result["measured"].values())
    result["baud"] = {f"{r}hz": baud_needed(worst_down, worst_up, r) for r in (100, 1000)}
    result["checks"] = {
        "serial_bytes_equal_tcp": all(result["measured"][k]["plant_to_fc_bytes_per_step"]
                                      == result["baseline"][k]["plant_to_fc_bytes_per_step"]
                                      for k in result["measured"]),
        "pair_counts_equal_intakes": all(m.get("pair_equals_intakes", False) for m in result["measured"].values()),
        "nothing_rejected": all(m["rejected"] == 0 for m in [*result["measured"].values(),
                                                              *result["baseline"].values()]),
    }
    result["seconds"] = time.monotonic() - t0
    print(json.dumps(result, indent=2, sort_keys=True))
    return 0 if all(result["checks"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
