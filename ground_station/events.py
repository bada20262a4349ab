"""The controller's events as the operator reads them: a text-log line, a level, a mark kind; the summary.

Events arrive as JSON on ``hsv/<vehicle>/fc/event`` (:mod:`interfaces.topics`), each with the
control step and simulated time it happened at. :func:`describe` gives the line of the event log
(``rr.TextLog``), its level and the kind of mark drawn on the plots
(:data:`ground_station.layout.MARKS`); :func:`summary_markdown` writes the run's summary
(``rr.TextDocument``) from the controller's ``flight_end`` event and the bridge's own numbers.
"""

from __future__ import annotations

import functools
import math
from typing import Any

from ground_station.derive import FlightContext, FlightStats

SEVERITIES: tuple[str, ...] = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")
"""MAV_SEVERITY names, by value."""


@functools.cache
def command_name(command: int) -> str:
    """The MAV_CMD name of a command id in the project's dialect (``command N`` when unknown)."""
    from interfaces.mavlink import load_dialect

    entry = load_dialect().enums.get("MAV_CMD", {}).get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None else f"command {command}"


def describe(event: dict[str, Any]) -> tuple[str, str, str | None] | None:
    """(text, level, mark kind or None) of one event; None for an event the log does not show."""
    kind = event.get("kind")
    if kind == "mode_switch":
        how = ("after a complete tau-portion" if not event.get("t_portion_switches")
               else f"within the T-portion (switch {event['t_portion_switches']} of it)")
        return (f"mode switch {event['from_mode']} -> {event['to_mode']} after {event['dwell_s']:.2f} s in mode "
                f"{event['from_mode']} (tau {event['tau_s']:.1f} s), {how}; switch {event['switches']} of the flight",
                "INFO", "switch")
    if kind == "supervisor_wait":
        if event.get("waiting"):
            return (f"supervisor waits: the partitions propose mode {event['proposed']}, mode {event['mode']} held "
                    f"({event['dwell_s']:.1f} of tau {event['tau_s']:.1f} s dwelled, T-portion switches "
                    f"{event['t_portion_switches']})", "WARN", "wait")
        return f"supervisor wait over: mode {event['mode']} proposed again or switched", "INFO", None
    if kind == "command":
        name = command_name(int(event.get("command", -1)))
        reason = f": {event['reason']}" if event.get("reason") else ""
        if event.get("accepted"):
            return f"{name} accepted{reason}", "INFO", "command"
        return f"{name} refused{reason}", "WARN", "refused"
    if kind == "failsafe":
        if event.get("engaged"):
            return f"failsafe {event['failsafe']} engaged: {event.get('text', '')}", "CRITICAL", "failsafe"
        return f"failsafe {event['failsafe']} cleared: {event.get('text', '')}", "INFO", None
    if kind == "injection":
        return f"injection applied: {event.get('text', event.get('injection', ''))}", "WARN", "injection"
    if kind == "statustext":  # DEBUG: what matters of it comes as its own event (failsafe, command, end)
        severity = int(event.get("severity", 6))
        name = SEVERITIES[severity] if 0 <= severity < len(SEVERITIES) else str(severity)
        return f"STATUSTEXT ({name}): {event.get('text', '')}", "DEBUG", None
    if kind == "flight_end":
        return f"flight ended after {event.get('steps')} steps: {event.get('reason', '')}", "INFO", None
    return None


def _num(value: Any, fmt: str) -> str:
    return format(value, fmt) if isinstance(value, int | float) and math.isfinite(value) else "-"


def summary_markdown(end: dict[str, Any], stats: FlightStats, ctx: FlightContext, counts: dict[str, int]) -> str:
    """The run's summary: the controller's ``flight_end`` event (``end``), the bridge's numbers
    (``stats``), the configuration (``ctx``) and the events counted by mark kind (``counts``)."""
    fc = end.get("summary") or {}
    period = ctx.control_period_s or math.nan
    compute = fc.get("compute_us") or {}
    last = stats.last
    modes = ", ".join(f"{m}: {n * period:.1f} s" for m, n in sorted(stats.time_in_mode_steps.items()))
    lines = [
        "# Flight summary",
        "",
        f"**{end.get('reason', '')}** after {end.get('steps', stats.steps)} control steps, "
        f"t = {_num(stats.t_first_s, '.2f')} to {_num(stats.t_last_s, '.2f')} s ({ctx.method or 'design ?'}, "
        f"rule {ctx.rule or '?'}).",
        "",
        "| tracking | RMS | max abs | final vs commanded |",
        "|---|---|---|---|",
        f"| H - H_ref (ft) | {_num(stats.rms('H_err_ft'), '.3f')} | {_num(stats.max_abs['H_err_ft'], '.3f')} | "
        f"{_num(last.get('H_ft', math.nan) - last.get('H_cmd_ft', math.nan), '.3f')} |",
        f"| V - V_ref (ft/s) | {_num(stats.rms('V_err_ftps'), '.3f')} | {_num(stats.max_abs['V_err_ftps'], '.3f')} | "
        f"{_num(last.get('V_ftps', math.nan) - last.get('V_cmd_ftps', math.nan), '.3f')} |",
        "",
        "| switching and events | |",
        "|---|---|",
        f"| mode switches | {fc.get('switches', counts.get('switch', 0))} |",
        f"| time per mode | {modes or '-'} |",
        f"| supervisor waits | {counts.get('wait', 0)} ({stats.waiting_steps * period:.2f} s waiting) |",
        f"| commands accepted / refused | {counts.get('command', 0)} / {counts.get('refused', 0)} |",
        f"| failsafes engaged | {counts.get('failsafe', 0)} |",
        f"| injections applied | {counts.get('injection', 0)} |",
        f"| Lyapunov value first / last | {_num(stats.lyapunov_first, '.3g')} / {_num(stats.lyapunov_last, '.3g')} |",
        f"| max abs alpha (deg) | {_num(stats.max_abs['alpha_deg'], '.3f')} |",
        f"| steps phi / delta_e saturated, integrator frozen | {stats.steps_flagged['lane_sat_phi']} / "
        f"{stats.steps_flagged['lane_sat_de']}, {stats.steps_flagged['lane_frozen']} |",
        "",
        "| timing | |",
        "|---|---|",
        f"| compute p50 / p99 / max (us) | {_num(compute.get('p50'), '.0f')} / {_num(compute.get('p99'), '.0f')} / "
        f"{_num(compute.get('max'), '.0f')} |",
        f"| cycle max (us) | {_num(stats.cycle_max_us, '.0f')} |",
        f"| deadline misses | {_num(last.get('deadline_misses', math.nan), '.0f')} |",
        f"| telemetry published / dropped | {fc.get('telemetry_published', '-')} / "
        f"{fc.get('telemetry_dropped', '-')} |",
    ]
    return "\n".join(lines) + "\n"
