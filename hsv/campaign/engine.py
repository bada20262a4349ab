"""Flying a campaign's runs: the shared data of a (scenario, design), chunks of runs, their outcomes.

:func:`fly_runs` flies any set of run indices of a :class:`CampaignSpec` through the compiled
kernel (:mod:`hsv.campaign.kernel`) in blocks of control steps and returns a
:class:`ChunkResult`. It is what a local worker process, a Dask worker and ``hsv sim --case``
all call; a run's result depends only on (spec, run index).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flight_controller.controller import (
    ControllerConfig,
    SwitchedLPVController,
    feedforward_matrices,
    switching_rule,
)
from flight_controller.law import SwitchedLPVLaw, discretise_filter
from flight_controller.supervisor import Supervisor, rule_tables
from flight_controller.switching import SwitchingSequence, check_all
from hsv.campaign import kernel
from hsv.campaign.dispersions import Dispersions, RunDraws, draw_run, run_seeds
from hsv.metrics import TOLERANCE_ALTITUDE_FT, TOLERANCE_VELOCITY_FTPS, within_tolerance
from hsv.roa.flight import RecoveryRule
from hsv.scenario import Scenario, initial_state
from interfaces.arrays import BoolArray, FloatArray, IntArray
from interfaces.artifact import GainsArtifact
from plant_sim.equations import N_CONSTANTS, vehicle_constants
from plant_sim.params import VehicleParams, default_vehicle
from plant_sim.turbulence import DrydenGust, DrydenParams, discretised_filters, turbulence_params

__all__ = ["DEPART_ALPHA_DEG", "TOLERANCE_ALTITUDE_FT", "TOLERANCE_VELOCITY_FTPS", "CampaignSpec", "ChunkResult",
           "controller_config", "fly_runs", "reference_table", "shared_data"]

DEPART_ALPHA_DEG = RecoveryRule().departure_alpha_deg
"""A run departs when alpha leaves the reference's trim by more than this (the rule of ``hsv design roa``)."""
ENVELOPE_PERIOD_S = 1.0
"""Sampling period of the error envelopes."""
BLOCK_STEPS = 1000
"""Control steps per kernel call (noise is drawn per block)."""
MAX_SWITCHES = 64
"""Switches recorded per run; a run with more is reported inadmissible under a dwell rule."""


@dataclass(frozen=True)
class CampaignSpec:
    """Everything that defines a campaign's runs for one design (picklable: sent to workers).

    Attributes
    ----------
    scenario : Scenario
    artifact : GainsArtifact
    dispersions : Dispersions
    turbulence : str
        A level of :func:`plant_sim.turbulence.turbulence_params`.
    seed : int
    vehicle : VehicleParams
        The nominal vehicle (the draws scale it).
    """

    scenario: Scenario
    artifact: GainsArtifact
    dispersions: Dispersions
    turbulence: str
    seed: int
    vehicle: VehicleParams = field(default_factory=default_vehicle)

    @property
    def method(self) -> str:
        """The design's method."""
        return self.artifact.method


@dataclass
class ChunkResult:
    """Outcomes of a set of runs (one row per run).

    Attributes
    ----------
    runs : ndarray of int (n,)
    draws : ndarray (n, n_draws)
        By :attr:`Dispersions.draw_names`.
    departed : ndarray of bool (n,); depart_time_s : ndarray (n,) (NaN when not)
    clipped_steps, switches : ndarray of int (n,)
    admissible : ndarray of bool (n,)
    max_error_altitude_ft, max_error_velocity_ftps : ndarray (n,)
        Largest |H - H_r|, |V - V_r| against the prefiltered reference.
    final_error_altitude_ft, final_error_velocity_ftps : ndarray (n,)
        H - H_c, V - V_c at the end against the operator's final reference.
    final_state : ndarray (n, 9)
    envelope : ndarray of float32 (n, E, 2)
        (V - V_r, H - H_r) every :data:`ENVELOPE_PERIOD_S` (NaN after a departure).
    record : ndarray (K, N_REC) or None
        The per-step record of the first run (``hsv sim --case``).
    """

    runs: IntArray
    draws: FloatArray
    departed: BoolArray
    depart_time_s: FloatArray
    clipped_steps: IntArray
    switches: IntArray
    admissible: BoolArray
    max_error_altitude_ft: FloatArray
    max_error_velocity_ftps: FloatArray
    final_error_altitude_ft: FloatArray
    final_error_velocity_ftps: FloatArray
    final_state: FloatArray
    envelope: NDArray[np.float32]
    record: FloatArray | None = None

    @property
    def tracks(self) -> BoolArray:
        """Not departed and both final errors within :data:`TOLERANCE_VELOCITY_FTPS`, :data:`TOLERANCE_ALTITUDE_FT`."""
        out: BoolArray = ~self.departed & within_tolerance(self.final_error_velocity_ftps,
                                                                   self.final_error_altitude_ft)
        return out

    @property
    def success(self) -> BoolArray:
        """Tracks and the realised switching is admissible for the design's class."""
        out: BoolArray = self.tracks & self.admissible
        return out

    @staticmethod
    def concatenate(parts: list[ChunkResult]) -> ChunkResult:
        """Rows of several chunks, sorted by run index."""
        if not parts:
            raise ValueError("no chunks")
        cat = {name: np.concatenate([getattr(p, name) for p in parts])
               for name in ChunkResult.__dataclass_fields__ if name != "record"}
        order = np.argsort(cat["runs"], kind="stable")
        return ChunkResult(**{k: v[order] for k, v in cat.items()})


@dataclass(frozen=True)
class _Shared:
    """Arrays of a spec that no run changes (built once per process)."""

    steps: int
    ratio: int
    ref: FloatArray
    x_trim: FloatArray
    args: tuple[Any, ...]
    gust: DrydenParams | None
    filters: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None
    rule_kind: str
    dwell: Any
    env_every: int


_cache: list[tuple[CampaignSpec, _Shared]] = []


def controller_config(scenario: Scenario) -> ControllerConfig:
    """The controller settings of a scenario (its period and ``[prefilter]`` overrides), as ``hsv sim``."""
    base = ControllerConfig()
    overrides: dict[str, Any] = dict(scenario.prefilter)
    return replace(base, control_period_s=scenario.control_period_s, prefilter=replace(base.prefilter, **overrides))


def reference_table(scenario: Scenario, artifact: GainsArtifact, x0: list[float]) -> FloatArray:
    """Per control step the prefiltered reference, its rates, the equilibrium and the command (K + 1, N_REF).

    Replays :func:`hsv.sim.simulate`'s reference handling on the scalar controller's prefilter;
    the last row repeats the last step (the departure test reads step k + 1).
    """
    ctrl = SwitchedLPVController(artifact, controller_config(scenario))
    ctrl.reset(0.0, x0, reference=(scenario.initial_altitude_ft, scenario.initial_velocity_ftps))
    n = round(scenario.duration_s / scenario.control_period_s)
    out = np.empty((n + 1, kernel.N_REF))
    refs = list(scenario.references)
    ri = 0
    pf = ctrl.prefilter
    for k in range(n):
        t = k * scenario.control_period_s
        while ri < len(refs) and refs[ri].t_s <= t + 1e-9:
            ctrl.set_reference(refs[ri].altitude_ft, refs[ri].velocity_ftps, rate_limited=scenario.rate_limited)
            ri += 1
        h_r, v_r = pf.value
        x_eq, (phi_eq, de_eq) = ctrl.equilibrium(v_r, h_r)
        h_c, v_c = pf.target
        out[k] = (h_r, v_r, pf.altitude.rate, pf.velocity.rate, x_eq[2], phi_eq, de_eq, x_eq[5], x_eq[7], h_c, v_c)
        pf.advance()
    out[n] = out[n - 1]
    return out


def shared_data(spec: CampaignSpec) -> _Shared:
    """The arrays of ``spec`` no run changes, built once per process and spec (kept for up to eight specs)."""
    for cached, shared in _cache:
        if cached is spec:
            return shared
    sc, art = spec.scenario, spec.artifact
    cfg = controller_config(sc)
    x_trim = np.array(initial_state(sc, spec.vehicle))
    ref = reference_table(sc, art, x_trim.tolist())
    ratio = round(sc.control_period_s / sc.plant_dt_s)
    rule = switching_rule(art, cfg)
    lam_dom = np.array(SwitchedLPVLaw(art.gains_physical, art.domains).boxes)
    domains, cores, taus, rule_code = rule_tables(art.partitions, rule)
    sup_dom, core, tau = np.array(domains), np.array(cores), np.array(taus)
    ff = feedforward_matrices(art) if cfg.reference_feedforward else None
    filt = art.actuator_filter
    a_d, b_d, c_avg, d_avg = discretise_filter(filt.a_u, filt.b_u, filt.c_u, sc.control_period_s)
    lim = art.input_limits
    gust = turbulence_params(spec.turbulence, sc.initial_altitude_ft)
    filters = discretised_filters(gust, sc.initial_velocity_ftps, sc.control_period_s) if gust is not None else None
    g_phi, g_lf, g_c = (filters[0], filters[1], filters[2]) if filters is not None else (
        np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((2, 3)))
    env_every = max(1, round(ENVELOPE_PERIOD_S / sc.control_period_s))
    sched = art.schedule
    gains = art.gains_physical[None] if sched is None else np.array([lv.gains for lv in sched.levels])
    # the kernel evaluates x' P_l x as |R_l x|^2 with P_l = R_l' R_l
    lyap = np.zeros((1, 11, 11)) if sched is None else np.swapaxes(np.linalg.cholesky(sched.lyapunov_stack()), 1, 2)
    entry = 1.0 if sched is None else sched.entry_value
    args = (
        np.ascontiguousarray(ref), np.ascontiguousarray(gains), np.ascontiguousarray(lyap), float(entry),
        lam_dom, sup_dom, core, tau,
        rule_code, int(art.q_max), float(cfg.persistence_period_s), bool(cfg.initial_dwell_satisfied),
        np.ascontiguousarray(ff) if ff is not None else np.zeros((len(domains), 6, 6, 6)), ff is not None,
        np.ascontiguousarray(a_d), np.ascontiguousarray(b_d), np.ascontiguousarray(c_avg),
        np.ascontiguousarray(d_avg),
        np.array([lim.phi_min, lim.phi_max, lim.delta_e_min_rad, lim.delta_e_max_rad]), bool(cfg.anti_windup),
        float(sc.control_period_s), float(sc.plant_dt_s), int(ratio),
        _disturbance_table(sc, (ref.shape[0] - 1) * ratio),
        g_phi, g_lf, g_c, gust is not None, math.radians(DEPART_ALPHA_DEG), int(env_every),
    )
    out = _Shared(ref.shape[0] - 1, ratio, ref, x_trim, args, gust, filters, rule.kind, rule, env_every)
    _cache[:] = [*_cache[-7:], (spec, out)]  # a worker serves up to the four methods of a campaign
    return out


def _disturbance_table(scenario: Scenario, n_steps: int) -> FloatArray:
    """(w1, w2) at every plant step t = i dt (as the plant evaluates them), or (0, 2) for none."""
    fn = scenario.disturbance_fn()
    if fn is None:
        return np.zeros((0, 2))
    dt = scenario.plant_dt_s
    return np.array([fn(i * dt) for i in range(n_steps)], dtype=np.float64).reshape(n_steps, 2)


def _admissible(rule_kind: str, rule: Any, t0_mode: int, times: FloatArray, modes: IntArray,
                n_switches: int, end_s: float) -> bool:
    """The realised switching checked against the design's class (independently of the supervisor)."""
    if rule_kind == "arbitrary":
        return True
    if rule_kind == "none":
        return n_switches == 0
    if n_switches > MAX_SWITCHES:
        return False
    seq = SwitchingSequence((0.0, *times[:n_switches].tolist()), (t0_mode, *modes[:n_switches].tolist()), end_s)
    verdicts = check_all(seq, rule.params)
    return bool(verdicts.pdt.admissible if rule_kind == "pdt" else verdicts.mpdt.admissible)


def fly_runs(spec: CampaignSpec, runs: list[int] | IntArray, *, record: bool = False,
             draws: list[RunDraws] | None = None) -> ChunkResult:
    """Fly the runs ``runs`` of ``spec`` (module docstring).

    Parameters
    ----------
    spec : CampaignSpec
    runs : sequence of int
        Run indices (each defines its draws, gusts and noise with ``spec.seed``).
    record : bool
        Keep the per-step record of the first run (``hsv sim --case``).
    draws : list of RunDraws, optional
        The runs' draws when already known (a case file); default: drawn from (seed, run).

    Raises
    ------
    DispersionError
        A draw is not a physical vehicle.
    """
    sh = shared_data(spec)
    fly = kernel.compiled_fly_block()
    runs_a = np.asarray(runs, dtype=np.int64)
    n = runs_a.size
    disp: Dispersions = spec.dispersions
    run_draws = draws if draws is not None else [draw_run(disp, spec.seed, int(r)) for r in runs_a]
    consts = np.empty((n, N_CONSTANTS))
    x = np.empty((n, 9))
    xf = np.zeros((n, kernel.N_F))
    xi = np.zeros((n, kernel.N_I), dtype=np.int64)
    gx = np.zeros((n, 3))
    names = disp.draw_names
    draw_mat = np.array([[d.values[k] for k in names] for d in run_draws]).reshape(n, len(names))
    gusts: list[DrydenGust] = []
    sensors: list[np.random.Generator] = []
    art = spec.artifact
    sup = Supervisor(art.partitions, sh.dwell)
    for j, (r, d) in enumerate(zip(runs_a.tolist(), run_draws, strict=True)):
        consts[j] = vehicle_constants(d.vehicle(spec.vehicle, disp, r))
        x[j] = sh.x_trim + d.initial_offset(disp)
        xi[j, kernel.I_MODE] = sup.reset(0.0, float(x[j, 1]), float(x[j, 0]))
        xi[j, kernel.I_FIRST] = 1
        _, gust_seed, sensor_seed = run_seeds(spec.seed, r)
        if sh.gust is not None:
            g = DrydenGust(sh.gust, spec.scenario.initial_velocity_ftps, spec.scenario.control_period_s, gust_seed,
                           filters=sh.filters)
            gx[j] = g.state[:, 0]
            gusts.append(g)
        sensors.append(np.random.Generator(np.random.PCG64(sensor_seed)))
    t0_modes = xi[:, kernel.I_MODE].copy()
    delay_buf = np.zeros((n, disp.delay_periods + 1, 9))
    outf = np.zeros((n, kernel.N_O))
    outf[:, kernel.O_DEPART_T] = np.nan
    sw_t = np.zeros((n, MAX_SWITCHES))
    sw_m = np.zeros((n, MAX_SWITCHES), dtype=np.int64)
    n_env = (sh.steps + sh.env_every - 1) // sh.env_every
    env = np.zeros((n, n_env, 2))
    rec = np.zeros((sh.steps if record else 0, kernel.N_REC))
    std = disp.noise_std_state()
    noisy = bool(np.any(std > 0.0))
    for k0 in range(0, sh.steps, BLOCK_STEPS):
        k1 = min(sh.steps, k0 + BLOCK_STEPS)
        b = k1 - k0
        normals = np.zeros((n, b if gusts else 0, 3))
        for j, g in enumerate(gusts):
            normals[j] = g.rng.standard_normal((b, 3))
        noise = np.zeros((n, b if noisy else 0, 9))
        if noisy:
            for j, rng in enumerate(sensors):
                noise[j] = rng.standard_normal((b, 9)) * std
        fly(k0, k1, *sh.args, consts, x, xf, xi, gx, delay_buf, outf, sw_t, sw_m, env, normals, noise, rec)
    end_s = sh.steps * spec.scenario.control_period_s
    departed = xi[:, kernel.I_DEPARTED] != 0
    switches = xi[:, kernel.I_SWITCHES].copy()
    admissible = np.array([_admissible(sh.rule_kind, sh.dwell, int(t0_modes[j]), sw_t[j], sw_m[j],
                                       int(switches[j]), end_s) for j in range(n)], dtype=bool)
    last = sh.ref[sh.steps - 1]
    with np.errstate(invalid="ignore"):
        fe_h = np.where(departed, np.nan, x[:, 0] - last[9])
        fe_v = np.where(departed, np.nan, x[:, 1] - last[10])
    return ChunkResult(
        runs=runs_a, draws=draw_mat, departed=departed, depart_time_s=outf[:, kernel.O_DEPART_T].copy(),
        clipped_steps=xi[:, kernel.I_CLIPPED].copy(), switches=switches, admissible=admissible,
        max_error_altitude_ft=outf[:, kernel.O_MAX_EH].copy(), max_error_velocity_ftps=outf[:, kernel.O_MAX_EV].copy(),
        final_error_altitude_ft=fe_h, final_error_velocity_ftps=fe_v, final_state=x.copy(),
        envelope=env.astype(np.float32), record=rec if record else None,
    )
