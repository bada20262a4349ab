"""The on-line supervisor: hysteresis, dwell-time gate, and admissibility of everything it outputs."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from flight_controller.supervisor import Supervisor, SwitchingRule
from flight_controller.switching import (
    DwellParameters,
    SwitchingSequence,
    check_all,
    check_persistent_dwell_time,
)
from interfaces.partitions import PartitionSet

PAPER_TAU = tuple(4.0 * math.log(1.65) / a for a in (0.005, 0.007, 0.009))
BOUNDARY_LO = 8733.333333333334  # low/mid boundary of the shipped partitions
H = 87500.0


def run(sup: Supervisor, velocities: list[float], dt: float) -> tuple[list[float], list[int], list[bool]]:
    times, modes, waits = [], [], []
    sup.reset(0.0, velocities[0], H)
    for k, v in enumerate(velocities):
        t = k * dt
        d = sup.step(t, v, H)
        times.append(t)
        modes.append(d.mode)
        waits.append(d.waiting)
    return times, modes, waits


def test_hysteresis_inside_overlap(partitions: PartitionSet) -> None:
    rule = SwitchingRule("arbitrary", DwellParameters((0.0,) * 3, 1.0, 0))
    sup = Supervisor(partitions, rule)
    # oscillate +- 40 ft/s around the low/mid boundary: inside the 50 ft/s overlap, never switches
    vs = [BOUNDARY_LO - 60.0] + [BOUNDARY_LO + 40.0 * math.sin(0.3 * k) for k in range(200)]
    _, modes, _ = run(sup, vs, 0.1)
    assert set(modes) == {0}
    # going past the overlap switches once, and coming back inside the overlap does not switch back
    vs = [BOUNDARY_LO - 60.0, BOUNDARY_LO + 60.0, BOUNDARY_LO - 30.0, BOUNDARY_LO + 10.0]
    _, modes, _ = run(sup, vs, 0.1)
    assert modes == [0, 1, 1, 1]


def test_budget_spent_then_waits(partitions: PartitionSet) -> None:
    # PDT with the paper's tau (400.6 s), T = 200 s, Q = 3: the 4th switch of the T-portion is refused
    rule = SwitchingRule("pdt", DwellParameters(PAPER_TAU, 200.0, 3))
    sup = Supervisor(partitions, rule)
    lo, hi = BOUNDARY_LO - 100.0, BOUNDARY_LO + 100.0
    vs = [lo] * 10 + [hi] * 10 + [lo] * 10 + [hi] * 10 + [lo] * 10 + [hi] * 10
    times, modes, waits = run(sup, vs, 1.0)
    # switches at t = 10 (initial dwell satisfied), 20, 30, 40 -> the T-portion [10, 40) holds 3
    assert sup.switches == 4
    assert modes[40:60] == [0] * 20
    assert all(waits[50:60]) and not any(waits[:50])
    v = check_persistent_dwell_time(SwitchingSequence.from_samples(times, modes), PAPER_TAU[:1] * 3, 200.0, 3)
    assert v.admissible and v.max_switches_per_t_portion == 3


def test_waits_for_full_dwell_after_t_expires(partitions: PartitionSet) -> None:
    # tau = 30 s, T = 5 s, Q = 3: after the first switch, a second switch 10 s later would make a
    # T-portion of 10 s > T, so the supervisor waits until the mode has dwelled 30 s
    rule = SwitchingRule("pdt", DwellParameters((30.0,) * 3, 5.0, 3))
    sup = Supervisor(partitions, rule)
    vs = [BOUNDARY_LO - 100.0] * 10 + [BOUNDARY_LO + 100.0] * 10 + [BOUNDARY_LO - 100.0] * 40
    times, modes, waits = run(sup, vs, 1.0)
    assert modes[10] == 1
    first_back = modes.index(0, 11)
    assert times[first_back] - times[10] > 30.0
    assert all(waits[20:first_back])


def test_lpv_never_switches(partitions: PartitionSet) -> None:
    rule = SwitchingRule("none", DwellParameters((0.0,) * 3, 1.0, 0))
    sup = Supervisor(partitions, rule)
    _, modes, waits = run(sup, [8300.0, 9000.0, 9700.0], 1.0)
    assert modes == [0, 0, 0] and waits == [False, True, True]


def test_mpdt_switches_earlier_than_pdt_from_a_short_dwell_mode(partitions: PartitionSet) -> None:
    """From the high mode (tau_2 = 222.5 s) MPDT may leave after 230 s; PDT must wait 400.6 s."""
    hi_v, mid_v = 9500.0, 9000.0
    vs = [hi_v] * 2 + [mid_v] * 2 + [hi_v] * 2 + [mid_v] * 600  # 1 s steps
    waited = {}
    for kind in ("pdt", "mpdt"):
        sup = Supervisor(partitions, SwitchingRule(kind, DwellParameters(PAPER_TAU, 3.0, 1)))
        times, modes, _ = run(sup, vs, 1.0)
        # t = 2: to mid (the initial dwell counts); t = 4: back to high, the one switch Q allows in the
        # T-portion; t = 6: to mid is refused until high has dwelled its tau
        entered_high = None
        for k in range(1, len(modes)):
            if modes[k] != modes[k - 1]:
                if modes[k] == 2:
                    entered_high = times[k]
                elif entered_high is not None:
                    waited[kind] = times[k] - entered_high
                    break
        seqs = SwitchingSequence.from_samples(times, modes)
        assert check_all(seqs, DwellParameters(PAPER_TAU, 3.0, 1)).by_class()[kind]
    assert 222.5 < waited["mpdt"] < 224.0
    assert 400.6 < waited["pdt"] < 402.0


@st.composite
def scheduling_trajectories(draw: st.DrawFn) -> list[float]:
    """Random velocity walks over the envelope, with fast reversals around the boundaries."""
    n = draw(st.integers(20, 400))
    v = draw(st.floats(8200.0, 9800.0))
    out = [v]
    for _ in range(n):
        v = min(max(v + draw(st.floats(-150.0, 150.0)), 8200.0), 9800.0)
        out.append(v)
    return out


@settings(max_examples=120, deadline=None)
@given(vs=scheduling_trajectories(), dt=st.sampled_from([0.01, 0.1, 1.0]),
       taus=st.lists(st.floats(0.05, 20.0), min_size=3, max_size=3), period=st.floats(0.05, 30.0),
       q=st.integers(0, 4), kind=st.sampled_from(["pdt", "mpdt"]), strict=st.booleans())
def test_supervisor_output_always_admissible(vs: list[float], dt: float, taus: list[float], period: float,
                                             q: int, kind: str, strict: bool, partitions: PartitionSet) -> None:
    params = DwellParameters(tuple(taus), period, q, initial_dwell_satisfied=not strict)
    sup = Supervisor(partitions, SwitchingRule(kind, params))  # type: ignore[arg-type]
    times, modes, waits = run(sup, vs, dt)
    record = SwitchingSequence.from_samples(times, modes)
    dwell = (max(taus),) * 3 if kind == "pdt" else tuple(taus)
    verdict = check_persistent_dwell_time(record, dwell, period, q, initial_dwell_satisfied=not strict)
    assert verdict.admissible, verdict.violation
    # waiting only ever happens outside the active mode's polytope domain
    for v, m, w in zip(vs, modes, waits, strict=True):
        if w:
            assert not partitions.partitions[m].domain.contains(v, H)


@settings(max_examples=40, deadline=None)
@given(walks=st.lists(scheduling_trajectories(), min_size=2, max_size=5), q=st.integers(0, 3),
       kind=st.sampled_from(["pdt", "mpdt", "arbitrary", "none"]), period=st.floats(0.5, 20.0))
def test_batch_supervisor_decides_as_the_scalar_one(walks: list[list[float]], q: int, kind: str, period: float,
                                                    partitions: PartitionSet) -> None:
    import numpy as np

    from flight_controller.supervisor import BatchSupervisor

    n_steps = min(len(w) for w in walks)
    vs = np.array([w[:n_steps] for w in walks])  # (N, steps)
    rule = SwitchingRule(kind, DwellParameters((3.0, 2.0, 1.0), period, q))  # type: ignore[arg-type]
    batch = BatchSupervisor(partitions, rule, len(walks))
    hs = np.full(len(walks), H)
    batch.reset(0.0, vs[:, 0], hs)
    scalars = [Supervisor(partitions, rule) for _ in walks]
    for s, w in zip(scalars, walks, strict=True):
        s.reset(0.0, w[0], H)
    for k in range(n_steps):
        t = k * 0.1
        modes, waiting = batch.step(t, vs[:, k], hs)
        for j, s in enumerate(scalars):
            d = s.step(t, float(vs[j, k]), H)
            assert (d.mode, d.waiting) == (int(modes[j]), bool(waiting[j]))
    assert [s.switches for s in scalars] == batch.switches.tolist()
