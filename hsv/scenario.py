"""Simulation scenarios: initial trim, reference schedule, disturbances, duration, steps.

A scenario is a TOML file; the shipped ones live in ``hsv/scenarios`` and are named by their
stem (``paper``, ``rapid``). Layout::

    name = "paper"
    description = "..."
    duration_s = 260.0
    plant_dt_s = 0.001           # optional, default 1 ms
    control_period_s = 0.01      # optional, default 10 ms
    disturbance = "paper"        # "paper" | "none" | true (= "paper") | false (= "none")
    rate_limited = false         # optional: shape the steps with the pure rate limiter

    [initial]
    velocity_ftps = 8400.0
    altitude_ft = 85500.0

    [[reference]]                # operator reference steps, applied at t_s
    t_s = 5.0
    velocity_ftps = 8900.0
    altitude_ft = 85500.0

    [[injection]]                # optional: fault / disturbance injections (hsv up and hsv sim)
    t_s = 20.0
    kind = "gust"                # "gust" | "kick" | "actuator" | "link_drop"
    alpha_deg = 0.5              # fields of interfaces.injection.injection_command
    duration_s = 1.0

The vehicle starts at the level-flight trim of ``[initial]``; the controller's reference
starts there too, and each ``[[reference]]`` step is handed to the controller at its time
(before the control step at that time) and shaped by its prefilter. ``hsv up`` sends each
``[[injection]]`` to the controller as ``hsv gs inject --at-s t_s`` would (in lockstep at a hold,
so the flight is repeatable); ``hsv sim`` applies them as the plant does (:func:`hsv.sim.simulate`),
and a lockstep ``hsv up`` flight of the same scenario equals it to the bit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, NamedTuple

from interfaces.envelope import DEFAULT_ENVELOPE, Envelope
from interfaces.injection import Injection, InjectionError, injection_command, injection_from_command
from interfaces.input_files import finite_number, read_toml, table_array
from plant_sim.stepper import Disturbance, paper_disturbance

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DISTURBANCES: dict[str, Disturbance | None] = {"paper": paper_disturbance, "none": None}
"""Named disturbance signals a scenario may use."""


class ScenarioError(ValueError):
    """A scenario file that cannot be used (names the file and the field)."""


class InjectionStep(NamedTuple):
    """One scheduled injection: its start time and the COMMAND_LONG that asks for it."""

    t_s: float
    kind: str
    command: int
    params: tuple[float, ...]
    fields: tuple[tuple[str, Any], ...]
    """The scenario file's fields (for :func:`scenario_to_dict`)."""


INJECTION_FIELDS: dict[str, tuple[str, ...]] = {
    "gust": ("alpha_deg", "airspeed_ftps", "duration_s"),
    "kick": ("altitude_ft", "velocity_ftps", "alpha_deg", "q_degps"),
    "actuator": ("channel", "mode", "effectiveness", "duration_s"),
    "link_drop": ("periods",),
}
"""Fields each injection kind takes in a scenario file (arguments of ``injection_command``)."""


class ReferenceStep(NamedTuple):
    """One operator reference step."""

    t_s: float
    altitude_ft: float
    velocity_ftps: float


@dataclass(frozen=True)
class Scenario:
    """One simulation scenario (see the module docstring).

    Attributes
    ----------
    name, description : str
    duration_s : float
    initial_velocity_ftps, initial_altitude_ft : float
    references : tuple of ReferenceStep
        Sorted by time.
    disturbance : str
        A key of :data:`DISTURBANCES`.
    plant_dt_s, control_period_s : float
    rate_limited : bool
        Whether the reference steps use the pure rate limiter instead of the configured prefilter.
    prefilter : tuple of (name, value)
        Overrides of the controller's reference prefilter (fields of
        ``flight_controller.prefilter.PrefilterConfig``, from the optional ``[prefilter]`` table)
        for the offline simulation: e.g. a faster shaping that shows the closed-loop bandwidth.
    source : str
        The file it was read from.
    injections : tuple of InjectionStep
        Scheduled fault / disturbance injections (``[[injection]]``), sorted by time.
    """

    name: str
    description: str
    duration_s: float
    initial_velocity_ftps: float
    initial_altitude_ft: float
    references: tuple[ReferenceStep, ...]
    disturbance: str = "paper"
    plant_dt_s: float = 1e-3
    control_period_s: float = 1e-2
    rate_limited: bool = False
    source: str = "<scenario>"
    prefilter: tuple[tuple[str, float], ...] = ()
    injections: tuple[InjectionStep, ...] = ()

    def disturbance_fn(self) -> Disturbance | None:
        """The disturbance callable t_s -> (w1, w2), or None."""
        return DISTURBANCES[self.disturbance]

    def planned_injections(self, control_period_s: float) -> list[Injection]:
        """The ``[[injection]]`` entries as the controller makes them of their commands
        (:func:`interfaces.injection.injection_from_command`), each starting at the step nearest its time."""
        return [injection_from_command(i.command, i.params, next_step=0, control_period_s=control_period_s)
                for i in self.injections]

    def with_duration(self, duration_s: float) -> Scenario:
        """The same scenario cut (or extended) to ``duration_s``."""
        return replace(self, duration_s=float(duration_s))


def _num(raw: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    return finite_number(raw, key, where, ScenarioError, default)


def scenario_from_dict(raw: dict[str, Any], source: str = "<scenario>",
                       envelope: Envelope = DEFAULT_ENVELOPE) -> Scenario:
    """Validate a parsed scenario and build a :class:`Scenario`.

    Raises
    ------
    ScenarioError
        On a missing or bad field, a point outside the envelope, or periods that do not fit.
    """
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ScenarioError(f"{source}: field 'name' must be a string")
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        raise ScenarioError(f"{source}: field 'description' must be a string")
    duration = _num(raw, "duration_s", source)
    if duration <= 0:
        raise ScenarioError(f"{source}: field 'duration_s' must be positive")
    dt = _num(raw, "plant_dt_s", source, 1e-3)
    period = _num(raw, "control_period_s", source, 1e-2)
    if dt <= 0 or period <= 0:
        raise ScenarioError(f"{source}: fields 'plant_dt_s' and 'control_period_s' must be positive")
    ratio = period / dt
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ScenarioError(f"{source}: field 'control_period_s' ({period}) must be a whole multiple of "
                            f"'plant_dt_s' ({dt})")
    dist = raw.get("disturbance", "paper")
    if isinstance(dist, bool):
        dist = "paper" if dist else "none"
    if not isinstance(dist, str) or dist not in DISTURBANCES:
        raise ScenarioError(f"{source}: field 'disturbance' must be one of {sorted(DISTURBANCES)} or a boolean, "
                            f"got {dist!r}")
    rate_limited = raw.get("rate_limited", False)
    if not isinstance(rate_limited, bool):
        raise ScenarioError(f"{source}: field 'rate_limited' must be true or false")
    init = raw.get("initial")
    if not isinstance(init, dict):
        raise ScenarioError(f"{source}: missing table [initial]")
    v0 = _num(init, "velocity_ftps", f"{source} [initial]")
    h0 = _num(init, "altitude_ft", f"{source} [initial]")
    why = envelope.why_outside(v0, h0)
    if why is not None:
        raise ScenarioError(f"{source} [initial]: {why}")
    refs: list[ReferenceStep] = []
    for where, rr in table_array(raw.get("reference", []), "reference", source, ScenarioError):
        t = _num(rr, "t_s", where)
        if not 0.0 <= t <= duration:
            raise ScenarioError(f"{where}: field 't_s' = {t} outside [0, duration_s = {duration}]")
        h = _num(rr, "altitude_ft", where)
        v = _num(rr, "velocity_ftps", where)
        why = envelope.why_outside(v, h)
        if why is not None:
            raise ScenarioError(f"{where}: {why}")
        refs.append(ReferenceStep(t, h, v))
    refs.sort(key=lambda r: r.t_s)
    pre = _prefilter_overrides(raw.get("prefilter", {}), f"{source} [prefilter]")
    injections = _injections(raw.get("injection", []), source, duration, period)
    return Scenario(name, desc, duration, v0, h0, tuple(refs), dist, dt, period, rate_limited, source, pre,
                    injections)


def _injections(raw: Any, source: str, duration_s: float, control_period_s: float) -> tuple[InjectionStep, ...]:
    """The ``[[injection]]`` tables, each checked as the controller will check it."""
    out: list[InjectionStep] = []
    for where, item in table_array(raw, "injection", source, ScenarioError):
        kind = item.get("kind")
        if kind not in INJECTION_FIELDS:
            raise ScenarioError(f"{where}: field 'kind' must be one of {sorted(INJECTION_FIELDS)}, got {kind!r}")
        t = _num(item, "t_s", where)
        if not 0.0 <= t <= duration_s:
            raise ScenarioError(f"{where}: field 't_s' = {t} outside [0, duration_s = {duration_s}]")
        allowed = INJECTION_FIELDS[kind]
        unknown = sorted(set(item) - {"kind", "t_s", *allowed})
        if unknown:
            raise ScenarioError(f"{where}: unknown field(s) {unknown} for kind {kind!r} (expected some of "
                                f"{list(allowed)})")
        fields: dict[str, Any] = {}
        for key in allowed:
            if key not in item:
                continue
            if key in ("channel", "mode"):
                if not isinstance(item[key], str):
                    raise ScenarioError(f"{where}: field {key!r} must be a string")
                fields[key] = item[key]
            elif key == "periods":
                if not isinstance(item[key], int) or isinstance(item[key], bool):
                    raise ScenarioError(f"{where}: field 'periods' must be a whole number")
                fields[key] = item[key]
            else:
                fields[key] = _num(item, key, where)
        try:
            command, params = injection_command(kind, at_s=t, **fields)
            injection_from_command(command, params, next_step=0, control_period_s=control_period_s)
        except InjectionError as exc:
            raise ScenarioError(f"{where}: {exc}") from exc
        out.append(InjectionStep(t, kind, command, params, tuple(fields.items())))
    out.sort(key=lambda i: i.t_s)
    return tuple(out)


def _prefilter_overrides(raw: Any, where: str) -> tuple[tuple[str, float], ...]:
    """The ``[prefilter]`` table: numeric fields of PrefilterConfig, checked by building one."""
    import dataclasses

    from flight_controller.prefilter import PrefilterConfig

    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: must be a table")
    known = {f.name for f in dataclasses.fields(PrefilterConfig) if f.name != "kind"}
    out = []
    for key in raw:
        if key not in known:
            raise ScenarioError(f"{where}: unknown field {key!r} (expected some of {sorted(known)})")
        out.append((key, _num(raw, key, where)))
    fields: dict[str, Any] = dict(out)
    try:
        PrefilterConfig(**fields)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from exc
    return tuple(out)


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The scenario as the parsed form of its TOML file (``scenario_from_dict`` reads it back).

    Reference steps after the end (a scenario cut by :meth:`Scenario.with_duration`) are left
    out: they never apply, so the dict flies the same flight.
    """
    out: dict[str, Any] = {
        "name": scenario.name, "description": scenario.description, "duration_s": scenario.duration_s,
        "plant_dt_s": scenario.plant_dt_s, "control_period_s": scenario.control_period_s,
        "disturbance": scenario.disturbance, "rate_limited": scenario.rate_limited,
        "initial": {"velocity_ftps": scenario.initial_velocity_ftps, "altitude_ft": scenario.initial_altitude_ft},
        "reference": [{"t_s": r.t_s, "altitude_ft": r.altitude_ft, "velocity_ftps": r.velocity_ftps}
                      for r in scenario.references if r.t_s <= scenario.duration_s],
    }
    if scenario.prefilter:
        out["prefilter"] = dict(scenario.prefilter)
    if scenario.injections:
        out["injection"] = [{"t_s": i.t_s, "kind": i.kind, **dict(i.fields)} for i in scenario.injections
                            if i.t_s <= scenario.duration_s]
    return out


def load_scenario(name_or_path: str | Path, envelope: Envelope = DEFAULT_ENVELOPE) -> Scenario:
    """A shipped scenario by name (``paper``, ``rapid``) or a scenario file by path.

    Raises
    ------
    ScenarioError
        Unknown name, unreadable file, or a bad field (the message names file and field).
    """
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = SCENARIO_DIR / f"{name_or_path}.toml"
        if not p.exists():
            raise ScenarioError(f"unknown scenario {str(name_or_path)!r} (shipped: {', '.join(shipped_scenarios())})")
    return scenario_from_dict(read_toml(p, "scenario", ScenarioError), str(p), envelope)


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``hsv/scenarios``."""
    return sorted(q.stem for q in SCENARIO_DIR.glob("*.toml"))


def initial_trim(scenario: Scenario, params: Any) -> tuple[list[float], tuple[float, float]]:
    """The level-flight trim at the scenario's initial (V, H) (exact trim of ``design.trim``): the state
    and the input (phi, delta_e_rad), the command the plant holds before the controller's first."""
    from design.trim import trim

    tp = trim(params, scenario.initial_velocity_ftps, scenario.initial_altitude_ft)
    return [float(v) for v in tp.state], (float(tp.input[0]), float(tp.input[1]))


def initial_state(scenario: Scenario, params: Any) -> list[float]:
    """The level-flight trim state at the scenario's initial (V, H) (:func:`initial_trim`)."""
    return initial_trim(scenario, params)[0]
