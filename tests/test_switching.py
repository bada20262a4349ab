"""Switching-signal checker (DT, ADT, PDT, MPDT) and the random admissible generator."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight_controller.switching import (
    DwellParameters,
    SwitchingSequence,
    SwitchingSequenceError,
    check_all,
    check_average_dwell_time,
    check_dwell_time,
    check_persistent_dwell_time,
    random_admissible_sequence,
)

# the paper's MPDT bounds: tau_i = 4 ln(1.65) / alpha_i, alpha = [0.005, 0.007, 0.009]
PAPER_TAU = tuple(4.0 * math.log(1.65) / a for a in (0.005, 0.007, 0.009))


def seq(times: list[float], modes: list[int], end: float) -> SwitchingSequence:
    return SwitchingSequence(tuple(times), tuple(modes), end)


def test_paper_dwell_bounds_match_model_md() -> None:
    # MODEL.md section 5: 400.6, 286.1, 222.5 s (recorded truncated to 0.1 s)
    assert list(PAPER_TAU) == pytest.approx([400.6, 286.1, 222.5], abs=0.1)


class TestDwellTime:
    def test_boundary_interval_exactly_tau_passes(self) -> None:
        s = seq([0.0, 10.0, 20.0], [0, 1, 0], 25.0)
        v = check_dwell_time(s, 10.0)
        assert v.admissible and v.shortest_dwell_s == pytest.approx(10.0)

    def test_just_below_tau_fails_with_reason(self) -> None:
        s = seq([0.0, 10.0, 19.99], [0, 1, 0], 25.0)
        v = check_dwell_time(s, 10.0)
        assert not v.admissible
        assert v.violation is not None and v.violation.startswith("dwell_too_short")
        assert v.shortest_dwell_s == pytest.approx(9.99)

    def test_first_interval_exempt_only_by_convention(self) -> None:
        s = seq([0.0, 2.0], [0, 1], 50.0)
        assert check_dwell_time(s, 10.0).admissible
        strict = check_dwell_time(s, 10.0, initial_dwell_satisfied=False)
        assert not strict.admissible and strict.shortest_dwell_s == pytest.approx(2.0)

    def test_open_last_interval_is_exempt(self) -> None:
        s = seq([0.0, 20.0], [0, 1], 21.0)
        assert check_dwell_time(s, 10.0, initial_dwell_satisfied=False).admissible


class TestAverageDwellTime:
    def test_two_close_switches_need_n0_above_one(self) -> None:
        # N0 >= 2 - (20 - 10)/100 = 1.9; largest tau_a with N0 = 1: 10 / (2 - 1) = 10 s
        s = seq([0.0, 10.0, 20.0], [0, 1, 2], 30.0)
        v = check_average_dwell_time(s, 100.0, 1.0)
        assert not v.admissible
        assert v.required_n0 == pytest.approx(1.9)
        assert v.max_tau_a_s == pytest.approx(10.0)
        assert v.violation is not None and v.violation.startswith("adt_bound_exceeded")

    def test_one_switch_is_admissible_with_n0_one(self) -> None:
        v = check_average_dwell_time(seq([0.0, 5.0], [0, 1], 10.0), 400.0, 1.0)
        assert v.admissible and v.required_n0 == pytest.approx(1.0) and math.isinf(v.max_tau_a_s)

    def test_widely_spaced_switches_pass(self) -> None:
        s = seq([0.0, 100.0, 300.0, 500.0], [0, 1, 0, 1], 600.0)
        v = check_average_dwell_time(s, 200.0, 1.0)
        assert v.admissible and v.required_n0 == pytest.approx(1.0)

    def test_no_switch(self) -> None:
        v = check_average_dwell_time(seq([0.0], [0], 10.0), 1.0, 0.0)
        assert v.admissible and v.required_n0 == 0.0


class TestPersistentDwellTime:
    def test_one_t_portion_within_budget(self) -> None:
        # initial mode dwelled before t0; T-portion [10, 50]: mid 10..30, high 30..50 back to mid
        s = seq([0.0, 10.0, 30.0, 50.0], [0, 1, 2, 1], 100.0)
        v = check_persistent_dwell_time(s, (400.0,) * 3, 60.0, 3)
        assert v.admissible, v.violation
        assert len(v.t_portions) == 1
        tp = v.t_portions[0]
        assert (tp.start_s, tp.end_s, tp.switches) == (10.0, 50.0, 2)
        assert v.longest_t_portion_s == pytest.approx(40.0)
        assert v.tau_portions[-1].in_progress

    def test_t_portion_too_long(self) -> None:
        s = seq([0.0, 10.0, 30.0, 50.0], [0, 1, 2, 1], 100.0)
        v = check_persistent_dwell_time(s, (400.0,) * 3, 39.0, 3)
        assert not v.admissible
        assert v.violation is not None and v.violation.startswith("t_portion_too_long")

    def test_too_many_switches(self) -> None:
        s = seq([0.0, 10.0, 20.0, 30.0, 40.0, 50.0], [0, 1, 2, 1, 2, 1], 60.0)
        v = check_persistent_dwell_time(s, (400.0,) * 3, 100.0, 3)
        assert not v.admissible and v.max_switches_per_t_portion == 4
        assert v.violation is not None and v.violation.startswith("too_many_switches")
        # with Q = 4 the same record passes
        assert check_persistent_dwell_time(s, (400.0,) * 3, 100.0, 4).admissible

    def test_boundary_t_equal_length_passes(self) -> None:
        s = seq([0.0, 10.0, 30.0, 50.0], [0, 1, 2, 1], 100.0)
        assert check_persistent_dwell_time(s, (400.0,) * 3, 40.0, 2).admissible
        assert not check_persistent_dwell_time(s, (400.0,) * 3, 40.0, 1).admissible

    def test_a_dwell_resets_the_budget(self) -> None:
        # T-portion [10, 30) with 2 switches; mode 0 dwells 25 s >= tau = 20 s; T-portion [55, 65) with 2
        s = seq([0.0, 10.0, 20.0, 30.0, 55.0, 60.0, 65.0], [0, 1, 2, 0, 1, 2, 1], 70.0)
        v = check_persistent_dwell_time(s, (20.0,) * 3, 30.0, 3)
        assert v.admissible, v.violation
        assert [p.switches for p in v.t_portions] == [2, 2]
        # shorten the dwell below tau: the two T-portions merge into one with 5 switches
        s2 = seq([0.0, 10.0, 20.0, 30.0, 45.0, 50.0, 55.0], [0, 1, 2, 0, 1, 2, 1], 60.0)
        v2 = check_persistent_dwell_time(s2, (20.0,) * 3, 60.0, 3)
        assert not v2.admissible and v2.max_switches_per_t_portion == 5

    def test_mode_dependent_dwell_admits_what_pdt_refuses(self) -> None:
        # mode 2 dwells 250 s: a tau-portion for MPDT (222.5 s) but not for PDT (400.6 s)
        s = seq([0.0, 10.0, 20.0, 270.0, 280.0, 290.0], [0, 1, 2, 1, 2, 1], 300.0)
        params = DwellParameters(PAPER_TAU, period_s=100.0, q_max=3)
        v = check_all(s, params)
        assert v.mpdt.admissible, v.mpdt.violation
        assert not v.pdt.admissible and v.pdt.violation is not None
        assert v.pdt.violation.startswith("t_portion_too_long")
        assert not v.dt.admissible
        assert v.by_class() == {"dt": False, "adt": False, "pdt": False, "mpdt": True}

    def test_strict_start_requires_first_dwell(self) -> None:
        s = seq([0.0, 10.0, 20.0], [0, 1, 0], 30.0)
        assert check_persistent_dwell_time(s, (50.0, 50.0), 15.0, 1).admissible
        v = check_persistent_dwell_time(s, (50.0, 50.0), 15.0, 1, initial_dwell_satisfied=False)
        assert not v.admissible  # [0, 20) is one T-portion of 20 s > 15 s with 2 switches

    def test_paper_flight_sees_one_t_portion(self) -> None:
        # crossing low -> mid -> high in a few minutes: admissible under the paper's PDT and MPDT
        s = seq([0.0, 60.0, 150.0], [0, 1, 2], 300.0)
        v = check_all(s, DwellParameters(PAPER_TAU, period_s=200.0, q_max=3))
        assert v.pdt.admissible and v.mpdt.admissible
        # ADT with tau_a = tau (400.6 s) and N0 = 1 cannot switch twice in 90 s (the paper's remark)
        assert not v.adt.admissible


class TestMalformed:
    def test_times_must_increase(self) -> None:
        with pytest.raises(SwitchingSequenceError, match="increase strictly"):
            seq([0.0, 5.0, 5.0], [0, 1, 0], 10.0)

    def test_switch_must_change_mode(self) -> None:
        with pytest.raises(SwitchingSequenceError, match="does not change"):
            seq([0.0, 5.0], [1, 1], 10.0)

    def test_end_before_last_switch(self) -> None:
        with pytest.raises(SwitchingSequenceError, match="before the last switch"):
            seq([0.0, 5.0], [0, 1], 4.0)

    def test_mode_without_dwell(self) -> None:
        with pytest.raises(SwitchingSequenceError, match="no dwell time"):
            check_persistent_dwell_time(seq([0.0, 5.0], [0, 3], 6.0), (1.0, 1.0), 5.0, 1)

    def test_from_samples_compresses(self) -> None:
        s = SwitchingSequence.from_samples([0.0, 0.1, 0.2, 0.3, 0.4], [0, 0, 1, 1, 2])
        assert s.times_s == (0.0, 0.2, 0.4) and s.modes == (0, 1, 2) and s.end_s == 0.4


taus_strategy = st.lists(st.floats(1.0, 50.0), min_size=2, max_size=4)


@settings(max_examples=150, deadline=None)
@given(taus=taus_strategy, period=st.floats(0.5, 80.0), q=st.integers(0, 5), stages=st.integers(1, 8),
       seed=st.integers(0, 2**31), strict=st.booleans())
def test_generated_sequences_pass(taus: list[float], period: float, q: int, stages: int, seed: int,
                                  strict: bool) -> None:
    rng = random.Random(seed)
    s = random_admissible_sequence(rng, dwell_time_s=taus, period_s=period, q_max=q, n_stages=stages,
                                   initial_dwell_satisfied=not strict)
    v = check_persistent_dwell_time(s, taus, period, q, initial_dwell_satisfied=not strict)
    assert v.admissible, v.violation
    assert v.max_switches_per_t_portion <= q and v.longest_t_portion_s <= period + 1e-9
    # equal taus: the same record is PDT-admissible
    eq = [max(taus)] * len(taus)
    s2 = random_admissible_sequence(rng, dwell_time_s=eq, period_s=period, q_max=q, n_stages=stages)
    assert check_persistent_dwell_time(s2, eq, period, q).admissible


@settings(max_examples=100, deadline=None)
@given(taus=taus_strategy, period=st.floats(5.0, 80.0), q=st.integers(0, 4), seed=st.integers(0, 2**31))
def test_chattering_inserted_in_a_t_portion_fails(taus: list[float], period: float, q: int, seed: int) -> None:
    """Q + 1 short intervals right after the first dwell break the switch budget (or T)."""
    rng = random.Random(seed)
    n = len(taus)
    small = min(min(taus), period) / (q + 2) / 2.0
    times, modes = [0.0], [0]
    t = 1.0
    for k in range(q + 2):  # the last interval is open: q + 1 closed short ones
        times.append(t)
        modes.append((k % (n - 1)) + 1 if modes[-1] == 0 else 0)
        t += small * rng.uniform(0.5, 1.0)
    s = SwitchingSequence(tuple(times), tuple(modes), t + 1.0)
    v = check_persistent_dwell_time(s, taus, period, q)
    assert not v.admissible
    assert v.violation is not None and v.violation.startswith("too_many_switches")
    assert v.max_switches_per_t_portion == q + 1
