"""One percentile rule for every summary: the plant's latency, the controller's and the relay's compute time.

The reference is the rank written out by hand, k = round(q (n - 1)) with ties to even (Python's ``round``),
independent of numpy's quantile code that :func:`interfaces.percentiles.percentiles` calls.
"""

from __future__ import annotations

import random
from array import array

import pytest

from flight_controller.fc_config import FlightControllerSummary
from interfaces.percentiles import percentiles
from plant_sim.plant_io import PlantSummary


def _by_rank(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[round(q * (len(s) - 1))]


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 7, 10, 51, 100, 101, 199, 200, 1000])
def test_percentiles_take_the_nearest_rank(n: int) -> None:
    rng = random.Random(n)
    values = [rng.uniform(0.0, 500.0) for _ in range(n)]
    got = percentiles(values, mean=True)
    assert got == {"p50": _by_rank(values, 0.5), "p99": _by_rank(values, 0.99), "max": max(values),
                   "mean": pytest.approx(sum(values) / n, rel=1e-12)}
    assert got["p50"] in values and got["p99"] in values


def test_ties_go_to_even_ranks() -> None:
    # n = 6: q (n - 1) = 2.5 for the median, rank 2 (ties to even), not the upper median n // 2 = 3
    assert percentiles([5.0, 1.0, 3.0, 2.0, 6.0, 4.0])["p50"] == 3.0
    # n = 4: 1.5 rounds to 2
    assert percentiles([1.0, 2.0, 3.0, 4.0])["p50"] == 3.0


def test_no_values_give_none_and_units_divide() -> None:
    assert percentiles([]) == {"p50": None, "p99": None, "max": None}
    assert percentiles(array("d"), mean=True) == {"p50": None, "p99": None, "max": None, "mean": None}
    assert percentiles(array("d", [1500.0, 500.0, 2500.0]), divide_by=1000.0) == {"p50": 1.5, "p99": 2.5,
                                                                                    "max": 2.5}


def test_plant_and_controller_summaries_report_the_same_rule() -> None:
    samples_us = [float(v) for v in (40, 41, 39, 120, 38, 44, 43, 42)]
    plant = PlantSummary(latency_us=array("d", samples_us), duration_s=2.0, wall_s=4.0).to_json()
    fc = FlightControllerSummary(compute_us=array("d", samples_us)).to_json()
    assert plant["latency_ms"] == {"p50": _by_rank(samples_us, 0.5) / 1000.0, "p99": 0.12, "max": 0.12,
                                   "mean": pytest.approx(sum(samples_us) / 8 / 1000.0)}
    assert fc["compute_us"] == {"p50": _by_rank(samples_us, 0.5), "p99": 120.0, "max": 120.0}
    assert plant["realtime_factor"] == 0.5 and "latency_us" not in plant
