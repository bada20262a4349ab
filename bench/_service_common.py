"""Pieces shared by the service benchmarks (``bench_service.py``, ``bench_soak.py``)."""

from __future__ import annotations

from hsv.orchestrator import free_port

__all__ = ["free_port", "hold_scenario_toml"]

_HOLD_SCENARIO = """
name = "{name}"
description = "{description}"
duration_s = {duration}
plant_dt_s = 0.001
control_period_s = {period}
disturbance = "paper"
[initial]
velocity_ftps = 8400.0
altitude_ft = 85500.0
[[reference]]
t_s = 0.0
velocity_ftps = 8400.0
altitude_ft = 85500.0
"""


def hold_scenario_toml(*, name: str, description: str, duration_s: float, control_period_s: float) -> str:
    """A scenario file that holds the trim at (8400 ft/s, 85500 ft) under the paper's disturbances."""
    return _HOLD_SCENARIO.format(name=name, description=description, duration=duration_s,
                                 period=control_period_s)

