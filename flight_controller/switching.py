"""Switching signals: admissibility under DT, ADT, PDT and MPDT, and a random generator.

Definitions (Zhang et al. 2019, Definition 2 and Remark 2; MODEL.md section 5):

* **DT** (dwell time tau_d): every mode interval lasts at least tau_d.
* **ADT** (average dwell time tau_a, chatter bound N0): the number of switches in any
  window (t0, t] satisfies N(t0, t) <= N0 + (t - t0) / tau_a.
* **MPDT** (mode-dependent persistent dwell time tau_i, period of persistence T, at most
  Q switches per T-portion): the signal is a succession of *stages*; a stage is a
  tau-portion (mode i constant for at least tau_i) followed by a T-portion of total length
  at most T in which the signal may switch, but at most Q times. The switch from a
  T-portion into the next tau-portion is the "+1" of Qbar = Q + 1 in the dwell bound.
* **PDT**: MPDT with one tau for every mode.

A *recorded* sequence is finite, while the definitions speak of infinite signals. The
checker decides *prefix admissibility*: whether the record can be continued into an
admissible signal. Continuing by staying in the last mode forever is always the best
continuation, so the last (open) interval counts as a tau-portion in progress, and every
closed interval shorter than its mode's tau belongs to a T-portion.

Decomposition: a closed interval of mode i lasting at least tau_i is taken as a
tau-portion (taking it as one never hurts: it splits a T-portion into shorter ones with
fewer switches); the maximal runs of shorter intervals between tau-portions are the
T-portions. A T-portion of r intervals holds r switches (the switch into each of its
intervals; the switch out of it is the +1). It is admissible when its length is at most
T and r <= Q.

Start of the record (our choice, documented in docs/control.md): by default the vehicle
is taken to have flown in its initial mode long enough before t0 (a trimmed vehicle in
steady flight), so the first interval counts as a tau-portion whatever its length.
``initial_dwell_satisfied=False`` makes the first interval obey the same rule as the
others (the strict reading, with the first stage starting at t0). A DT check uses the
same convention for the first interval.

Durations are compared with a tolerance of :data:`TIME_TOL_S` in favour of admissibility
(recorded times carry round-off); the supervisor decides with the same tolerance against
it, so that its output always passes.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass, field

TIME_TOL_S = 1e-9
"""Round-off tolerance on recorded durations, s."""


class SwitchingSequenceError(ValueError):
    """A malformed switching record (times not increasing, repeated mode, bad mode index)."""


@dataclass(frozen=True)
class SwitchingSequence:
    """A recorded switching signal sigma(t) on [start, end].

    Attributes
    ----------
    times_s : tuple of float
        ``times_s[0]`` is the start of the record; ``times_s[k]`` for k >= 1 are the switching
        instants, strictly increasing.
    modes : tuple of int
        ``modes[k]`` is the mode active from ``times_s[k]``; consecutive modes differ.
    end_s : float
        End of the record (>= the last switching instant).
    """

    times_s: tuple[float, ...]
    modes: tuple[int, ...]
    end_s: float

    def __post_init__(self) -> None:
        if len(self.times_s) != len(self.modes) or not self.times_s:
            raise SwitchingSequenceError("times and modes must be non-empty and of equal length")
        for t in (*self.times_s, self.end_s):
            if not math.isfinite(t):
                raise SwitchingSequenceError(f"non-finite time {t}")
        for k in range(1, len(self.times_s)):
            if not self.times_s[k] > self.times_s[k - 1]:
                raise SwitchingSequenceError(
                    f"switching times must increase strictly (Zeno excluded): t[{k}] = {self.times_s[k]} "
                    f"after t[{k - 1}] = {self.times_s[k - 1]}")
            if self.modes[k] == self.modes[k - 1]:
                raise SwitchingSequenceError(f"switch {k} at {self.times_s[k]} s does not change the mode")
        if any(m < 0 for m in self.modes):
            raise SwitchingSequenceError("mode indices must be >= 0")
        if self.end_s < self.times_s[-1]:
            raise SwitchingSequenceError(f"end {self.end_s} s before the last switch {self.times_s[-1]} s")

    @property
    def n_switches(self) -> int:
        """Number of switches (mode changes) in the record."""
        return len(self.times_s) - 1

    @property
    def switch_times_s(self) -> tuple[float, ...]:
        """The switching instants (without the start of the record)."""
        return self.times_s[1:]

    def durations_s(self) -> list[float]:
        """Length of every mode interval; the last one is open (runs to ``end_s``)."""
        ends = [*self.times_s[1:], self.end_s]
        return [e - s for s, e in zip(self.times_s, ends, strict=True)]

    @classmethod
    def from_samples(cls, times_s: Sequence[float], modes: Sequence[int]) -> SwitchingSequence:
        """Compress per-step samples (time, active mode) into a switching record.

        The mode sampled at ``times_s[k]`` is taken as active from that instant; the record
        ends at the last sample.
        """
        if len(times_s) != len(modes) or len(times_s) == 0:
            raise SwitchingSequenceError("need as many modes as times, at least one")
        ts: list[float] = [float(times_s[0])]
        ms: list[int] = [int(modes[0])]
        for t, m in zip(times_s[1:], modes[1:], strict=True):
            if int(m) != ms[-1]:
                ts.append(float(t))
                ms.append(int(m))
        return cls(tuple(ts), tuple(ms), float(times_s[-1]))


@dataclass(frozen=True)
class Verdict:
    """What a check of one switching class found: why the record breaks the rule, or nothing.

    Admissibility is the absence of a violation (Definition 2: the record can be continued into an
    admissible signal), so the two cannot disagree.

    Attributes
    ----------
    violation : str or None
        The rule broken, its name first (``"dwell_too_short"``, ``"adt_bound_exceeded"``,
        ``"t_portion_too_long"``, ``"too_many_switches"``), with the numbers; None when admissible.
    """

    violation: str | None

    @property
    def admissible(self) -> bool:
        """The record obeys the class's rule."""
        return self.violation is None


@dataclass(frozen=True)
class DwellVerdict(Verdict):
    """DT verdict: every closed interval at least ``dwell_time_s`` long.

    Attributes
    ----------
    shortest_dwell_s : float
        Shortest closed interval that is subject to the rule (inf when none).
    dwell_time_s : float
        The dwell time checked against.
    """

    shortest_dwell_s: float
    dwell_time_s: float


@dataclass(frozen=True)
class AverageDwellVerdict(Verdict):
    """ADT verdict: N(t0, t) <= N0 + (t - t0)/tau_a on every window.

    Attributes
    ----------
    n0 : float
        The chatter bound checked against.
    tau_a_s : float
        The average dwell time checked against.
    required_n0 : float
        Smallest N0 that admits the record at ``tau_a_s`` (0 without switches).
    max_tau_a_s : float
        Largest tau_a that admits the record with ``n0`` (inf when the record has at most n0 switches).
    """

    n0: float
    tau_a_s: float
    required_n0: float
    max_tau_a_s: float


@dataclass(frozen=True)
class TauPortion:
    """One tau-portion: mode ``mode`` constant on [start_s, end_s] (open when ``in_progress``)."""

    start_s: float
    end_s: float
    mode: int
    in_progress: bool = False


@dataclass(frozen=True)
class TPortion:
    """One T-portion (period of persistence): [start_s, end_s], ``switches`` switches inside."""

    start_s: float
    end_s: float
    switches: int

    @property
    def length_s(self) -> float:
        """Length of the portion, s."""
        return self.end_s - self.start_s


@dataclass(frozen=True)
class PersistentDwellVerdict(Verdict):
    """PDT / MPDT verdict with the stage decomposition that decides it.

    Attributes
    ----------
    dwell_time_s : tuple of float
        tau_i per mode checked against (equal entries for PDT).
    period_s : float
        Period of persistence T.
    q_max : int
        Largest number of switches allowed per T-portion.
    tau_portions, t_portions : tuple
        The decomposition found.
    longest_t_portion_s : float
        Longest T-portion (0 when none).
    max_switches_per_t_portion : int
    """

    dwell_time_s: tuple[float, ...]
    period_s: float
    q_max: int
    tau_portions: tuple[TauPortion, ...]
    t_portions: tuple[TPortion, ...]
    longest_t_portion_s: float
    max_switches_per_t_portion: int


@dataclass(frozen=True)
class DwellParameters:
    """What a switching class needs: per-mode dwell tau_i, T, Q, and ADT's N0.

    Attributes
    ----------
    dwell_time_s : tuple of float
        tau_i per mode (MPDT; PDT and DT use the largest; ADT uses it as tau_a).
    period_s : float
        Period of persistence T.
    q_max : int
        Switches allowed per T-portion.
    adt_n0 : float
        Chatter bound N0 of the ADT comparison (the paper's remark uses N0 <= 1).
    initial_dwell_satisfied : bool
        Whether the first interval counts as a completed dwell (see module docstring).
    """

    dwell_time_s: tuple[float, ...]
    period_s: float
    q_max: int
    adt_n0: float = 1.0
    initial_dwell_satisfied: bool = True

    @property
    def pdt_dwell_s(self) -> float:
        """The single tau of PDT (and DT, ADT): the largest per-mode tau."""
        return max(self.dwell_time_s)


@dataclass(frozen=True)
class SwitchingVerdicts:
    """The four verdicts of one record."""

    dt: DwellVerdict
    adt: AverageDwellVerdict
    pdt: PersistentDwellVerdict
    mpdt: PersistentDwellVerdict
    n_switches: int = field(default=0)

    def by_class(self) -> dict[str, bool]:
        """``{"dt": ..., "adt": ..., "pdt": ..., "mpdt": ...}``."""
        return {"dt": self.dt.admissible, "adt": self.adt.admissible,
                "pdt": self.pdt.admissible, "mpdt": self.mpdt.admissible}


def check_dwell_time(seq: SwitchingSequence, dwell_time_s: float, *,
                     initial_dwell_satisfied: bool = True) -> DwellVerdict:
    """DT: every closed mode interval lasts at least ``dwell_time_s`` (the last, open one is exempt)."""
    durations = seq.durations_s()[:-1]
    first = 1 if initial_dwell_satisfied else 0
    checked = durations[first:]
    shortest = min(checked) if checked else math.inf
    ok = shortest >= dwell_time_s - TIME_TOL_S
    why = None
    if not ok:
        k = first + checked.index(shortest)
        why = (f"dwell_too_short: mode {seq.modes[k]} held {shortest:.6g} s from {seq.times_s[k]:.6g} s, "
               f"below tau_d = {dwell_time_s:.6g} s")
    return DwellVerdict(violation=why, shortest_dwell_s=shortest, dwell_time_s=dwell_time_s)


def check_average_dwell_time(seq: SwitchingSequence, tau_a_s: float, n0: float) -> AverageDwellVerdict:
    """ADT: N(t0, t) <= N0 + (t - t0)/tau_a for all windows.

    The tightest windows start just before one switch and end at another, so with switching
    instants s_1..s_n the required chatter bound is max_{i<=j} (j - i + 1) - (s_j - s_i)/tau_a.
    """
    s = seq.switch_times_s
    n = len(s)
    required = 0.0
    max_tau = math.inf
    for i in range(n):
        for j in range(i, n):
            count = j - i + 1
            span = s[j] - s[i]
            required = max(required, count - span / tau_a_s)
            if count > n0:
                max_tau = min(max_tau, span / (count - n0)) if span > 0 else 0.0
    ok = required <= n0 + 1e-12
    why = None
    if not ok:
        why = (f"adt_bound_exceeded: the record needs N0 >= {required:.6g} at tau_a = {tau_a_s:.6g} s "
               f"(allowed N0 = {n0:g}; largest admissible tau_a with that N0: {max_tau:.6g} s)")
    return AverageDwellVerdict(violation=why, n0=n0, tau_a_s=tau_a_s, required_n0=required, max_tau_a_s=max_tau)


def check_persistent_dwell_time(seq: SwitchingSequence, dwell_time_s: Sequence[float], period_s: float,
                                q_max: int, *, initial_dwell_satisfied: bool = True) -> PersistentDwellVerdict:
    """MPDT (Definition 2) with per-mode ``dwell_time_s``; PDT when all entries are equal.

    See the module docstring for the decomposition into tau- and T-portions.
    """
    taus = tuple(float(t) for t in dwell_time_s)
    if any(m >= len(taus) for m in seq.modes):
        raise SwitchingSequenceError(f"mode index {max(seq.modes)} has no dwell time (only {len(taus)} modes)")
    durations = seq.durations_s()
    last = len(durations) - 1
    tau_portions: list[TauPortion] = []
    t_portions: list[TPortion] = []
    violation: str | None = None
    run_start: float | None = None
    run_len = 0.0
    run_count = 0

    def close_run(end_s: float) -> None:
        nonlocal run_start, run_len, run_count, violation
        if run_start is None:
            return
        t_portions.append(TPortion(run_start, end_s, run_count))
        if violation is None and run_len > period_s + TIME_TOL_S:
            violation = (f"t_portion_too_long: the T-portion [{run_start:.6g}, {end_s:.6g}] s lasts "
                         f"{run_len:.6g} s > T = {period_s:.6g} s")
        if violation is None and run_count > q_max:
            violation = (f"too_many_switches: {run_count} switches in the T-portion [{run_start:.6g}, "
                         f"{end_s:.6g}] s > Q = {q_max}")
        run_start, run_len, run_count = None, 0.0, 0

    for k, (t0, d, m) in enumerate(zip(seq.times_s, durations, seq.modes, strict=True)):
        is_tau = k == last or d >= taus[m] - TIME_TOL_S or (k == 0 and initial_dwell_satisfied)
        if is_tau:
            close_run(t0)
            tau_portions.append(TauPortion(t0, t0 + d, m, in_progress=(k == last and d < taus[m] - TIME_TOL_S)))
        else:
            if run_start is None:
                run_start = t0
            run_len += d
            run_count += 1
    close_run(seq.end_s)
    longest = max((p.length_s for p in t_portions), default=0.0)
    most = max((p.switches for p in t_portions), default=0)
    return PersistentDwellVerdict(violation, taus, period_s, q_max, tuple(tau_portions), tuple(t_portions),
                                  longest, most)


def check_all(seq: SwitchingSequence, params: DwellParameters) -> SwitchingVerdicts:
    """DT, ADT, PDT and MPDT verdicts of ``seq`` for one set of dwell parameters.

    DT and PDT use tau = max_i tau_i, ADT uses tau_a = max_i tau_i with N0 = ``adt_n0``
    (the paper's comparison at the end of Section 4), MPDT the per-mode tau_i.
    """
    tau = params.pdt_dwell_s
    n = max(max(seq.modes) + 1, len(params.dwell_time_s))
    return SwitchingVerdicts(
        dt=check_dwell_time(seq, tau, initial_dwell_satisfied=params.initial_dwell_satisfied),
        adt=check_average_dwell_time(seq, tau, params.adt_n0),
        pdt=check_persistent_dwell_time(seq, (tau,) * n, params.period_s, params.q_max,
                                        initial_dwell_satisfied=params.initial_dwell_satisfied),
        mpdt=check_persistent_dwell_time(seq, params.dwell_time_s, params.period_s, params.q_max,
                                         initial_dwell_satisfied=params.initial_dwell_satisfied),
        n_switches=seq.n_switches,
    )


def random_admissible_sequence(rng: random.Random, *, dwell_time_s: Sequence[float], period_s: float, q_max: int,
                               n_stages: int, initial_dwell_satisfied: bool = True,
                               min_interval_s: float = 1e-3) -> SwitchingSequence:
    """Draw a random MPDT-admissible switching sequence (PDT when all tau_i are equal).

    Each stage is a tau-portion of a random mode, lasting tau_i times a factor in [1, 1.5],
    followed by a T-portion of 0..Q intervals of random modes, each shorter than its mode's
    tau, together no longer than T. Consecutive modes differ.

    Parameters
    ----------
    rng : random.Random
        Source of randomness.
    dwell_time_s : sequence of float
        tau_i per mode (at least two modes).
    period_s : float
        Period of persistence T (> 0).
    q_max : int
        Switches per T-portion (>= 0).
    n_stages : int
        Number of stages (>= 1).
    initial_dwell_satisfied : bool
        With False, the first tau-portion also lasts at least its tau.
    min_interval_s : float
        Shortest interval drawn in a T-portion (Zeno excluded).
    """
    taus = [float(t) for t in dwell_time_s]
    n_modes = len(taus)
    if n_modes < 2:
        raise ValueError("need at least two modes to switch")
    if not period_s > 0 or q_max < 0 or n_stages < 1:
        raise ValueError("need T > 0, Q >= 0 and at least one stage")

    def other(m: int) -> int:
        return rng.choice([j for j in range(n_modes) if j != m])

    times: list[float] = []
    modes: list[int] = []
    t = 0.0
    mode = rng.randrange(n_modes)
    for stage in range(n_stages):
        if stage > 0:
            mode = other(mode)
        times.append(t)
        modes.append(mode)
        if stage == 0 and initial_dwell_satisfied:
            t += rng.uniform(0.0, 1.5) * taus[mode] + min_interval_s
        else:
            t += taus[mode] * rng.uniform(1.0, 1.5) + min_interval_s
        n_short = rng.randint(0, q_max)
        budget = period_s
        for _ in range(n_short):
            m = other(mode)
            longest = min(taus[m], budget) - min_interval_s
            if longest < min_interval_s:
                break
            d = rng.uniform(min_interval_s, longest)
            times.append(t)
            modes.append(m)
            mode = m
            t += d
            budget -= d
    end = t
    if times[-1] == end:
        end += min_interval_s
    return SwitchingSequence(tuple(times), tuple(modes), end)
