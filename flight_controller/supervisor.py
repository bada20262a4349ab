"""The on-line switching supervisor: partition mode with hysteresis, switches only when admissible.

At each control step the supervisor

1. *proposes* a mode: the current one while (V, H) stays inside the current mode's
   polytope domain (its partition widened by the hysteresis overlap), otherwise the
   partition whose core holds (V, H) (``PartitionSet.mode_of``);
2. *decides* whether switching to the proposal keeps the realised switching sequence
   admissible for the design's dwell-time class (:class:`SwitchingRule`);
3. when it may not, it keeps the current mode and says it is *waiting*; the law then keeps
   the current mode's polytope with weights clipped to its domain.

For PDT/MPDT (Definition 2 of Zhang et al. 2019) the decision is the incremental form of
:func:`flight_controller.switching.check_persistent_dwell_time`: a switch at time t out of
mode i, entered at s, is admissible when either the current interval has become a
tau-portion (t - s >= tau_i, or it is the first interval and the vehicle is taken to have
dwelled before t0), or it can join the open T-portion: that portion's switches plus one
stay within Q and its length plus (t - s) stays within T. With the paper's parameters
(tau* of 222 to 400 s, longer than a flight) a flight sees one T-portion of at most Q
switches; once the budget (Q switches, or T seconds after the first switch) is spent, the
current mode must dwell its full tau before the next switch, and the vehicle flies on the
current mode's gains with clipped weights (``waiting``) whenever it leaves that mode's
domain in the meantime.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from flight_controller.switching import TIME_TOL_S, DwellParameters
from interfaces.arrays import BoolArray, FloatArray, IntArray
from interfaces.partitions import PartitionSet

SwitchingClass = Literal["pdt", "mpdt", "arbitrary", "none"]


@dataclass(frozen=True)
class SwitchingRule:
    """Which switches the design's certificate allows.

    Attributes
    ----------
    kind : {"pdt", "mpdt", "arbitrary", "none"}
        ``pdt``: tau = max_i tau_i for every mode; ``mpdt``: tau_i per mode; ``arbitrary``:
        any switch (common Lyapunov function); ``none``: one mode only (single LPV design).
    params : DwellParameters
        tau_i, T and Q (ignored by ``arbitrary`` and ``none``).
    """

    kind: SwitchingClass
    params: DwellParameters

    def dwell_for(self, mode: int) -> float:
        """The tau that the rule applies to ``mode``."""
        if self.kind == "pdt":
            return self.params.pdt_dwell_s
        return self.params.dwell_time_s[mode]


RULE_DWELL, RULE_ARBITRARY, RULE_NONE = 0, 1, 2
"""Switching classes as codes (:func:`supervise`): the PDT/MPDT gate (per-mode tau), any switch, no switch."""
RULE_CODES: dict[str, int] = {"pdt": RULE_DWELL, "mpdt": RULE_DWELL, "arbitrary": RULE_ARBITRARY, "none": RULE_NONE}
"""The code of each :data:`SwitchingClass`."""

Boxes = Any
"""Boxes [V_lo, V_hi, H_lo, H_hi] per mode: a tuple of tuples (interpreted) or an (M, 4) array (compiled)."""


def nearest_core(core: Boxes, velocity_ftps: float, altitude_ft: float) -> int:
    """The first partition whose core holds (V, H), else the one whose core is nearest (in core widths)."""
    best, best_d = 0, math.inf
    for i in range(len(core)):
        box = core[i]
        dv = max(box[0] - velocity_ftps, 0.0, velocity_ftps - box[1])
        dh = max(box[2] - altitude_ft, 0.0, altitude_ft - box[3])
        d = dv / (box[1] - box[0]) + dh / (box[3] - box[2])
        if d < best_d:
            best, best_d = i, d
    return best


def may_leave(rule: int, held_s: float, tau_s: float, first_exempt: bool, run_count: int, run_len_s: float,
              q_max: int, period_s: float) -> tuple[bool, bool]:
    """(allowed, tau_done): whether leaving a mode held ``held_s`` keeps the record admissible (Definition 2).

    ``tau_done``: the interval is a tau-portion (held >= tau, or the first interval exempt by
    convention); otherwise the switch may join the open T-portion while its switches plus one stay
    within Q and its length plus ``held_s`` within T.
    """
    tau_done = first_exempt or held_s >= tau_s + TIME_TOL_S
    if rule == RULE_ARBITRARY:
        return True, tau_done
    if rule == RULE_NONE:
        return False, tau_done
    return tau_done or (run_count + 1 <= q_max and run_len_s + held_s <= period_s - TIME_TOL_S), tau_done


def supervise(v_lo: float, v_hi: float, h_lo: float, h_hi: float, core: Boxes, tau: Any, rule: int, q_max: int,
              period_s: float, initial_dwell: bool, t_s: float, velocity_ftps: float, altitude_ft: float, mode: int,
              entered_s: float, first: bool, run_count: int, run_len_s: float,
              ) -> tuple[int, int, bool, float, bool, int, float]:
    """One supervisor step (module docstring): propose, gate and maybe switch.

    The supervisor's state is (mode, entered_s, first, run_count, run_len_s); (v_lo, v_hi, h_lo,
    h_hi) is the active mode's hysteresis domain, ``core`` the partition cores, ``tau`` the dwell
    per mode.

    Returns
    -------
    (mode, proposed, switched, entered_s, first, run_count, run_len_s)
        The state after the step, the proposal and whether it switched.
    """
    if v_lo <= velocity_ftps <= v_hi and h_lo <= altitude_ft <= h_hi:
        return mode, mode, False, entered_s, first, run_count, run_len_s
    proposed = nearest_core(core, velocity_ftps, altitude_ft)
    if proposed == mode:
        return mode, mode, False, entered_s, first, run_count, run_len_s
    held = t_s - entered_s
    allowed, tau_done = may_leave(rule, held, tau[mode], first and initial_dwell, run_count, run_len_s, q_max,
                                  period_s)
    if not allowed:
        return mode, proposed, False, entered_s, first, run_count, run_len_s
    if rule == RULE_DWELL:
        if tau_done:
            run_count, run_len_s = 0, 0.0
        else:
            run_count, run_len_s = run_count + 1, run_len_s + held
    return proposed, proposed, True, t_s, False, run_count, run_len_s


def supervise_columns(domain: Any, core: Any, tau: Any, rule: int, q_max: int, period_s: float,
                      initial_dwell: bool, t_s: float, velocity_ftps: Any, altitude_ft: Any, mode: Any,
                      entered_s: Any, first: Any, run_count: Any, run_len_s: Any, switches: Any, waiting: Any,
                      ) -> None:
    """:func:`supervise` for N supervisors at once (one per column), their state arrays updated in place.

    ``domain`` (M, 4) holds the hysteresis domains of the modes (the active one is passed to
    :func:`supervise`); ``velocity_ftps``, ``altitude_ft`` (N,) the measured (V, H); ``mode``,
    ``entered_s``, ``first``, ``run_count``, ``run_len_s`` (N,) the supervisors' state; ``switches``
    (N,) counts each column's switches and ``waiting`` (N,) is set where the rule held the mode.
    """
    for j in range(mode.shape[0]):
        m = mode[j]
        (mode[j], proposed, switched, entered_s[j], first[j], run_count[j], run_len_s[j]) = supervise(
            domain[m, 0], domain[m, 1], domain[m, 2], domain[m, 3], core, tau, rule, q_max, period_s, initial_dwell,
            t_s, velocity_ftps[j], altitude_ft[j], m, entered_s[j], first[j], run_count[j], run_len_s[j])
        if switched:
            switches[j] += 1
        waiting[j] = proposed != mode[j]


COMPILED = ("nearest_core", "may_leave", "supervise", "supervise_columns")
"""The functions the compiled runners compile, callees first (:func:`plant_sim.jit.compile_functions`)."""


Box = tuple[float, float, float, float]
"""[V_lo, V_hi, H_lo, H_hi] of a partition's domain or core."""


def rule_tables(partitions: PartitionSet, rule: SwitchingRule,
                ) -> tuple[tuple[Box, ...], tuple[Box, ...], tuple[float, ...], int]:
    """The arguments of :func:`supervise` a design fixes: per mode the hysteresis domain, the core and tau,
    and the rule's code (tau is 0 for the rules without a dwell gate)."""
    def box(d: Any) -> Box:
        return (d.velocity_lo_ftps, d.velocity_hi_ftps, d.altitude_lo_ft, d.altitude_hi_ft)

    parts = partitions.partitions
    tau = tuple(rule.dwell_for(i) if rule.kind in ("pdt", "mpdt") else 0.0 for i in range(len(parts)))
    return tuple(box(p.domain) for p in parts), tuple(box(p.core) for p in parts), tau, RULE_CODES[rule.kind]


@dataclass(frozen=True)
class SupervisorDecision:
    """One supervisor step.

    Attributes
    ----------
    mode : int
        The active mode after this step.
    proposed : int
        The mode the partitions propose (equal to ``mode`` unless waiting).
    waiting : bool
        True when the vehicle is outside the active mode's domain but the rule forbids the switch.
    switched : bool
        True when this step switched.
    dwell_elapsed_s : float
        Time since the active mode was entered.
    t_portion_switches : int
        Switches counted in the open T-portion.
    t_portion_elapsed_s : float
        Length of the open T-portion's closed intervals (0 when none is open).
    """

    mode: int
    proposed: int
    waiting: bool
    switched: bool
    dwell_elapsed_s: float
    t_portion_switches: int
    t_portion_elapsed_s: float


class Supervisor:
    """Hysteresis mode proposal plus the dwell-time admissibility gate.

    Parameters
    ----------
    partitions : PartitionSet
        The modes (from the gains artifact).
    rule : SwitchingRule
        The switching class of the design.
    """

    def __init__(self, partitions: PartitionSet, rule: SwitchingRule) -> None:
        self.partitions = partitions
        self.rule = rule
        self._domain, self._core, self._tau, self._rule = rule_tables(partitions, rule)
        self._mode = 0
        self._entered_s = 0.0
        self._first_interval = True
        self._run_count = 0
        self._run_len_s = 0.0
        self._switches = 0

    @property
    def mode(self) -> int:
        """The active mode."""
        return self._mode

    @property
    def switches(self) -> int:
        """Switches since the last reset."""
        return self._switches

    def reset(self, t_s: float, velocity_ftps: float, altitude_ft: float) -> int:
        """Start a new record at ``t_s`` in the mode of the partition holding (V, H) (else the nearest core)."""
        self._mode = nearest_core(self._core, velocity_ftps, altitude_ft)
        self._entered_s = t_s
        self._first_interval = True
        self._run_count = 0
        self._run_len_s = 0.0
        self._switches = 0
        return self._mode

    def propose(self, velocity_ftps: float, altitude_ft: float) -> int:
        """Mode proposed at (V, H): stay while inside the active domain (hysteresis), else the partition's."""
        if self.partitions.partitions[self._mode].domain.contains(velocity_ftps, altitude_ft):
            return self._mode
        return nearest_core(self._core, velocity_ftps, altitude_ft)

    def may_switch(self, t_s: float) -> bool:
        """Whether leaving the active mode at ``t_s`` keeps the record admissible under the rule (:func:`may_leave`)."""
        p = self.rule.params
        return may_leave(self._rule, t_s - self._entered_s, self._tau[self._mode],
                         self._first_interval and p.initial_dwell_satisfied, self._run_count, self._run_len_s,
                         p.q_max, p.period_s)[0]

    def step(self, t_s: float, velocity_ftps: float, altitude_ft: float) -> SupervisorDecision:
        """Propose, gate and (maybe) switch at time ``t_s`` (:func:`supervise`)."""
        p = self.rule.params
        v_lo, v_hi, h_lo, h_hi = self._domain[self._mode]
        (self._mode, proposed, switched, self._entered_s, self._first_interval, self._run_count,
         self._run_len_s) = supervise(v_lo, v_hi, h_lo, h_hi, self._core, self._tau, self._rule, p.q_max, p.period_s,
                                      p.initial_dwell_satisfied, t_s, velocity_ftps, altitude_ft, self._mode,
                                      self._entered_s, self._first_interval, self._run_count, self._run_len_s)
        if switched:
            self._switches += 1
        return SupervisorDecision(self._mode, proposed, proposed != self._mode, switched, t_s - self._entered_s,
                                  self._run_count, self._run_len_s)


class BatchSupervisor:
    """The state of N :class:`Supervisor` (one per trajectory of a batch) as arrays, stepped by
    :func:`supervise_columns`: the same rule, the same code.

    The compiled batch controller (:class:`hsv.batch_controller.BatchSwitchedLPVController`) passes
    these arrays to the compiled :func:`supervise_columns`; :meth:`step` runs it interpreted.

    Parameters
    ----------
    partitions : PartitionSet
        The modes.
    rule : SwitchingRule
        The switching class.
    n : int
        Number of trajectories.
    """

    def __init__(self, partitions: PartitionSet, rule: SwitchingRule, n: int) -> None:
        self.partitions = partitions
        self.rule = rule
        self.n = n
        domain, core, tau, self.code = rule_tables(partitions, rule)
        self.domain: FloatArray = np.array(domain)
        """Hysteresis domain per mode, (M, 4)."""
        self.core: FloatArray = np.array(core)
        """Partition core per mode, (M, 4)."""
        self.tau: FloatArray = np.array(tau)
        """tau per mode, (M,)."""
        self.mode: IntArray = np.zeros(n, dtype=np.int64)
        self.entered_s: FloatArray = np.zeros(n)
        self.first: BoolArray = np.ones(n, dtype=bool)
        self.run_count: IntArray = np.zeros(n, dtype=np.int64)
        self.run_len_s: FloatArray = np.zeros(n)
        self.switches: IntArray = np.zeros(n, dtype=np.int64)
        self.waiting: BoolArray = np.zeros(n, dtype=bool)

    def reset(self, t_s: float, velocity_ftps: FloatArray, altitude_ft: FloatArray) -> None:
        """Start every trajectory at ``t_s`` in the mode of its partition (:meth:`Supervisor.reset`)."""
        for j in range(self.n):
            self.mode[j] = nearest_core(self.core, velocity_ftps[j], altitude_ft[j])
        self.entered_s[:] = t_s
        self.first[:] = True
        self.run_count[:] = 0
        self.run_len_s[:] = 0.0
        self.switches[:] = 0
        self.waiting[:] = False

    def arguments(self) -> tuple[FloatArray, FloatArray, FloatArray, int, int, float, bool]:
        """The design's part of the arguments of :func:`supervise_columns` (before ``t_s``)."""
        p = self.rule.params
        return (self.domain, self.core, self.tau, self.code, int(p.q_max), float(p.period_s),
                bool(p.initial_dwell_satisfied))

    def state(self) -> tuple[IntArray, FloatArray, BoolArray, IntArray,
                             FloatArray, IntArray, BoolArray]:
        """The state arrays, in the order of :func:`supervise_columns` (after the measured V, H)."""
        return self.mode, self.entered_s, self.first, self.run_count, self.run_len_s, self.switches, self.waiting

    def step(self, t_s: float, velocity_ftps: FloatArray, altitude_ft: FloatArray,
             ) -> tuple[IntArray, BoolArray]:
        """Propose, gate and switch every trajectory; return (mode (N,), waiting (N,))."""
        supervise_columns(*self.arguments(), t_s, velocity_ftps, altitude_ft, *self.state())
        return self.mode, self.waiting
