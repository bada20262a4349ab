"""The service's run summary: rejections, failsafes and the flight record rebuilt from the logs."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def rejection_report(plant: dict[str, Any], fc: dict[str, Any]) -> dict[str, Any]:
    """Every rejection of the run, by link and reason (docs/security.md)."""
    return {
        "ground_station_link": fc.get("gs_link", {}),
        "plant_link_at_fc": fc.get("plant_link", {}),
        "command_link_at_plant": plant.get("link", {}),
        "commands_refused": fc.get("commands_refused", 0),
        "commands_unsupported": fc.get("commands_unsupported", 0),
        "commands_unauthenticated": fc.get("commands_unauthenticated", 0),
        "plant_states_rejected": fc.get("states_rejected", 0),
    }


def failsafe_report(plant: dict[str, Any], fc: dict[str, Any]) -> dict[str, Any]:
    """Failsafe activity of the run (controller events, plant holds)."""
    return {
        "controller_events": fc.get("failsafe_events", []),
        "controller_held_steps": fc.get("held_steps", 0),
        "state_losses": fc.get("state_losses", 0), "gcs_losses": fc.get("gcs_losses", 0),
        "plant_held_steps": plant.get("held_steps", 0), "plant_trim_steps": plant.get("trim_steps", 0),
        "controller_losses": plant.get("controller_losses", 0), "rejoins": plant.get("rejoins", 0),
        "gaps": plant.get("gaps", []), "clock_slips": plant.get("clock_slips", 0),
    }


def rms(err: Any) -> float:
    """Root mean square of a series (NaN for an empty one)."""
    import numpy as np

    return float(np.sqrt(np.mean(np.square(err)))) if len(err) else math.nan


def _read_columns(path: Path) -> dict[str, Any]:
    """Every column of a log CSV as a numpy array, parsed by pyarrow's CSV reader (its float parser is
    correctly rounded, so a ``repr``-written float reads back to the bit, as ``float()`` would)."""
    import pyarrow.csv as pacsv

    if path.stat().st_size == 0:  # not even a header: a process that ended before its first line
        return {}
    table = pacsv.read_csv(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def flight_log_result(fc_log: Path, scenario: Any, method: str, final_state: list[float], *,
                      plant_log: Path | None = None, steps: int | None = None) -> Any:
    """Rebuild a :class:`hsv.metrics.SimResult` from the controller's telemetry log (one row per step).

    The gusts (u_g, w_g per step) come from the plant's log when given (the plant owns them), matched
    by step (an injected link drop leaves steps out of the controller's log). With ``steps`` (the plant's
    count), a row of a step the plant did not fly (answered as a stop came) is left out.
    """
    import numpy as np

    from hsv.metrics import SimResult
    from interfaces.state import STATE_NAMES
    from interfaces.topics import FLAG_INTEGRATOR_FROZEN, FLAG_SATURATED_DELTA_E, FLAG_SATURATED_PHI

    log = _read_columns(fc_log)
    keep = log["step"] < steps if steps is not None and "step" in log else slice(None)
    rows = {name: values[keep] for name, values in log.items()}

    def col(name: str) -> Any:  # an empty log (a flight that failed at its start) has every column, empty
        return rows[name].astype(np.float64) if rows else np.zeros(0)

    def icol(name: str) -> Any:
        return col(name).astype(np.int64)

    flags = icol("flags")
    t = col("t_s")
    dist = scenario.disturbance_fn()
    w = np.array([dist(tk) for tk in t]) if dist is not None else np.zeros((t.size, 2))
    gust = np.zeros((t.size, 2))
    if plant_log is not None and plant_log.exists():
        plant = _read_columns(plant_log)
        if "u_gust_ftps" in plant:
            by_step = {int(k): i for i, k in enumerate(plant["step"].astype(np.int64))}
            steps_flown = icol("step")
            if all(int(k) in by_step for k in steps_flown):
                at = np.array([by_step[int(k)] for k in steps_flown], dtype=np.int64)
                gust = np.column_stack([plant["u_gust_ftps"].astype(np.float64)[at],
                                        plant["w_gust_ftps"].astype(np.float64)[at]]).reshape(t.size, 2)
    return SimResult(
        method=method, scenario=scenario, t_s=t, x=np.column_stack([col(n) for n in STATE_NAMES]),
        phi=col("phi"), delta_e_rad=col("delta_e_rad"), mode=icol("mode") - 1, mode_proposed=icol("mode_proposed") - 1,
        switches=icol("switches"), waiting=icol("waiting").astype(bool),
        saturated_phi=(flags & FLAG_SATURATED_PHI) != 0, saturated_delta_e=(flags & FLAG_SATURATED_DELTA_E) != 0,
        integrator_frozen=(flags & FLAG_INTEGRATOR_FROZEN) != 0, dwell_elapsed_s=col("dwell_elapsed_s"),
        lyapunov=col("lyapunov"), reference_altitude_ft=col("reference_altitude_ft"),
        reference_velocity_ftps=col("reference_velocity_ftps"), commanded_altitude_ft=col("commanded_altitude_ft"),
        commanded_velocity_ftps=col("commanded_velocity_ftps"), w=w.reshape(t.size, 2),
        weights=np.column_stack([col(f"w{k}") for k in range(6)]) if t.size else np.zeros((0, 6)),
        final_state=np.array(final_state, dtype=float), wall_time_s=0.0, plant_dt_s=scenario.plant_dt_s,
        control_period_s=scenario.control_period_s, gust=gust,
        injection=icol("injection") if "injection" in rows else np.zeros(t.size, dtype=np.int64),
    )
