"""The fixed-step plant stepper and the paper's disturbances."""

from __future__ import annotations

import math

import pytest

from plant_sim.model import ScalarModel
from plant_sim.params import VehicleParams
from plant_sim.stepper import PlantStepper, paper_disturbance

X0 = [87500.0, 9000.0, 0.0207, 0.0207, 0.0, 0.0, 0.0, 0.0, 0.0]


def test_paper_disturbance_formula() -> None:
    # Section 4 of the paper: w1 = 0.1 e^-0.001t sin(0.1t + pi), w2 = 0.2 e^-0.001t sin(0.1t + pi)
    assert paper_disturbance(0.0) == pytest.approx((0.0, 0.0), abs=1e-16)
    t = 5.0 * math.pi  # 0.1 t + pi = 1.5 pi: sin = -1
    w1, w2 = paper_disturbance(t)
    assert w1 == pytest.approx(-0.1 * math.exp(-0.001 * t))
    assert w2 == pytest.approx(-0.2 * math.exp(-0.001 * t))


def test_advance_equals_model_integration(vehicle: VehicleParams) -> None:
    st = PlantStepper(vehicle, dt_s=1e-3, x0=X0)
    x = st.advance(0.3, 0.2, 10)
    ref = ScalarModel(vehicle).integrate(X0, 0.3, 0.2, 1e-3, 10)
    assert x == ref
    assert st.step_index == 10 and st.t_s == pytest.approx(0.01)
    assert st.saturated == (False, False)


def test_command_is_saturated_at_the_vehicle_limits(vehicle: VehicleParams) -> None:
    st = PlantStepper(vehicle, dt_s=1e-3, x0=X0)
    x = st.advance(5.0, -1.0, 5)
    assert st.saturated == (True, True)
    ref = ScalarModel(vehicle).integrate(X0, vehicle.phi_max, vehicle.delta_e_min_rad, 1e-3, 5)
    assert x == ref
    with pytest.raises(ValueError, match="non-finite"):
        st.advance(math.nan, 0.0, 1)


def test_disturbance_sampled_at_each_plant_step(vehicle: VehicleParams) -> None:
    calls: list[float] = []

    def dist(t: float) -> tuple[float, float]:
        calls.append(t)
        return 1.0, 0.0

    st = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=dist)
    st.advance(0.3, 0.2, 3)
    st.advance(0.3, 0.2, 2)
    assert calls == pytest.approx([0.0, 1e-3, 2e-3, 3e-3, 4e-3])
    model = ScalarModel(vehicle)
    x = list(X0)
    for _ in range(5):
        x = model.rk4_step(x, 0.3, 0.2, 1.0, 0.0, 1e-3)
    assert st.x == x
