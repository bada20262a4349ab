"""``summary.json`` of ``hsv up``: the children's summaries, the flight log's metrics, the links' counts."""

from __future__ import annotations

import json
from typing import Any

from hsv.run_summary import failsafe_report, flight_log_result, rejection_report, rms


def up_summary(self: Any, plant: dict[str, Any], fc: dict[str, Any], bridge: dict[str, Any],
               wall_s: float, relay: dict[str, Any] | None = None,
               serial_bytes: dict[str, Any] | None = None, *, signal_name: str = "", error: str = "") -> dict[str, Any]:
    """``summary.json`` of a flight of ``hsv up`` (``self``: the orchestrator's flight, with its options, scenario,
    run directory and the schedule's counts) from the children's ``done`` summaries; writes ``flight_log.csv``
    (the plant's steps: every step flown) and ``summary.json`` into the run directory.

    A flight stopped by a signal (``signal_name``) is ``"interrupted": true``, one ended by a failing child has
    its ``error``; neither is ``ok``."""
    from hsv.metrics import method_metrics
    from hsv.sim import write_timeseries_csv
    from interfaces.artifact import load_artifact

    artifact = load_artifact(self.o.artifact)
    # a flight ended early: the controller saw the plant's link close, the plant has the last state
    result = flight_log_result(self.run_dir / "fc_log.csv", self.scenario, artifact.method,
                               fc["final_state"] or plant.get("final_state", []),
                               plant_log=self.run_dir / "plant_log.csv", steps=plant["steps"])
    write_timeseries_csv(result, self.run_dir / "flight_log.csv")
    metrics = method_metrics(result, artifact, with_l2=False)
    h_err = result.x[:, 0] - result.reference_altitude_ft
    v_err = result.x[:, 1] - result.reference_velocity_ftps
    summary: dict[str, Any] = {
        # an injected link drop keeps its steps' states from the controller: it answers fewer
        "ok": bool(fc["end_reason"] == "flight complete" and not signal_name and not error
                   and plant["steps"] - plant.get("injections", {}).get("silent_steps", 0) == fc["steps"]),
        "scenario": self.scenario.name,
        "mode": "lockstep" if self.o.lockstep else "realtime",
        "speed_factor": self.o.speed_factor,
        "turbulence": {"level": self.o.turbulence, "seed": self.o.seed},
        "steps": plant["steps"],
        "plant_steps": plant["plant_steps"],
        "duration_s": plant["duration_s"],
        "wall_s": plant["wall_s"],
        "hold_wall_s": plant["hold_wall_s"],
        "realtime_factor": plant["realtime_factor"],
        "deadline_misses": plant["deadline_misses"],
        "late_commands": plant["late_commands"],
        "latency_ms": plant["latency_ms"],
        "controller_compute_us": fc["compute_us"],
        "switches": fc["switches"],
        "admissible": metrics["admissible"],
        "tracks": metrics["tracks"],
        "commands_accepted": fc["commands_accepted"],
        "commands_refused": fc["commands_refused"],
        "signing": "required for commands" if self.key is not None else "off",
        "rejected": rejection_report(plant, fc),
        "failsafe": failsafe_report(plant, fc),
        "interrupted": bool(signal_name),
        **({"signal": signal_name} if signal_name else {}),
        **({"error": error} if error else {}),
        "schedule_refusals": self.refusals,
        "injections": {"scheduled": len(self.scenario.injections), "accepted": self.injections_accepted,
                       "applied_by_plant": plant.get("injections", {}).get("applied", 0)},
        "tracking": {
            "altitude_ft": {"final_error": metrics["final_error_altitude_ft"],
                            "rms_error": rms(h_err),
                            "max_abs_error": metrics["max_abs_tracking_error"]["altitude_ft"]},
            "velocity_ftps": {"final_error": metrics["final_error_velocity_ftps"],
                              "rms_error": rms(v_err),
                              "max_abs_error": metrics["max_abs_tracking_error"]["velocity_ftps"]},
            "note": "final error against the operator's reference, RMS and max against the prefiltered one",
        },
        "messages": {
            "plant_states_sent": plant["states_sent"], "plant_commands_received": plant["commands_received"],
            "fc_states_received": fc["states_received"], "fc_commands_sent": fc["commands_sent"],
            "fc_telemetry_published": fc["telemetry_published"], "rrd_rows": bridge.get("rows"),
            **({"relay_telemetry_published": relay["telemetry_published"],
                "relay_missing_steps": relay["missing_steps"],
                "fc_gs_telemetry_dropped": fc.get("gs_telemetry_dropped", 0)} if relay is not None else {}),
        },
        "fc_impl": self.o.fc_impl,
        "plant_link": self.o.plant_link,
        **({"plant_link_bytes": serial_bytes} if serial_bytes is not None else {}),
        "artifact": str(self.o.artifact),
        "method": artifact.method,
        "total_wall_s": wall_s,
        "run_dir": str(self.run_dir),
    }
    (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    self._say(f"wrote flight_log.csv and summary.json in {self.run_dir}")
    return summary


def partial_summary(self: Any, wall_s: float, *, signal_name: str = "", error: str = "") -> dict[str, Any]:
    """``summary.json`` (and ``flight_log.csv``) of a flight ended by a signal or a failing child (``self``: the
    orchestrator's flight, its children's ``done`` summaries in ``self.done``): :func:`up_summary` when the plant
    flew steps and the controller reported, else what the children that did report said."""
    done = self.done
    plant, fc = done.get("plant") or {}, done.get("fc") or {}
    if plant.get("steps") and fc and (self.run_dir / "fc_log.csv").is_file():
        return up_summary(self, plant, fc, done.get("bridge") or {}, wall_s, done.get("relay"), self.serial_bytes,
                          signal_name=signal_name, error=error)
    summary = {
        "ok": False, "interrupted": bool(signal_name), **({"signal": signal_name} if signal_name else {}),
        **({"error": error} if error else {}), "scenario": self.scenario.name,
        "mode": "lockstep" if self.o.lockstep else "realtime",
        "steps": plant.get("steps"), "duration_s": plant.get("duration_s"),
        "deadline_misses": plant.get("deadline_misses"), "latency_ms": plant.get("latency_ms"),
        "commands_accepted": fc.get("commands_accepted"), "commands_refused": fc.get("commands_refused"),
        "rejected": rejection_report(plant, fc), "failsafe": failsafe_report(plant, fc),
        "reported": sorted(done), "logs": sorted(p.name for p in self.run_dir.iterdir()),
        "total_wall_s": wall_s, "run_dir": str(self.run_dir),
    }
    (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    return summary
