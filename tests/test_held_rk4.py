"""The compiled held-input RK4 (the plant stepper's integrator) against the interpreted scalar path.

The plant process and the offline simulation both advance the vehicle with
:class:`plant_sim.compiled.HeldRK4` through :class:`plant_sim.stepper.PlantStepper`; it must give
the bits of :meth:`plant_sim.model.ScalarModel.rk4_step` called step by step, interpreted (the
functions of plant_sim.equations run by the interpreter) and compiled, with the paper's
disturbances (evaluated inside the compiled loop), with any other disturbance callable, and with none.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_sim.compiled import HeldRK4
from plant_sim.model import ScalarModel, paper_disturbance
from plant_sim.params import VehicleParams
from plant_sim.stepper import PlantStepper

X0 = [87500.0, 9000.0, 0.0207, 0.0207, 0.0, 0.0, 0.0, 0.0, 0.0]


def test_held_steps_equal_scalar_steps_to_the_bit(vehicle: VehicleParams) -> None:
    rng = np.random.default_rng(11)
    held = HeldRK4(vehicle)
    model, compiled = ScalarModel(vehicle, compiled=False), ScalarModel(vehicle)
    for _ in range(200):
        x0 = [87500 + 2000 * rng.normal(), 9000 + 500 * rng.normal(), 0.02 + 0.05 * rng.normal(),
              0.02 + 0.05 * rng.normal(), 0.01 * rng.normal(), 0.5 * rng.normal(), rng.normal(),
              0.5 * rng.normal(), rng.normal()]
        phi, de = float(rng.uniform(0.05, 1.2)), float(rng.uniform(-0.3, 0.3))
        ws = [(float(a), float(b)) for a, b in rng.normal(scale=0.2, size=(int(rng.integers(1, 15)), 2))]
        x, xc = list(x0), list(x0)
        for w1, w2 in ws:
            x = model.rk4_step(x, phi, de, w1, w2, 1e-3)
            xc = compiled.rk4_step(xc, phi, de, w1, w2, 1e-3)
        xa = np.array(x0)
        held.advance(xa, phi, de, np.array(ws), 1e-3)
        assert xa.tolist() == x == xc
        assert compiled.rhs(x0, phi, de, *ws[0]) == model.rhs(x0, phi, de, *ws[0])


def test_paper_disturbance_in_the_compiled_loop_equals_python(vehicle: VehicleParams) -> None:
    held = HeldRK4(vehicle)
    model = ScalarModel(vehicle, compiled=False)
    first = 123_456  # t = 123.456 s: exp and sin away from their trivial arguments
    x = list(X0)
    for i in range(10):
        w1, w2 = paper_disturbance((first + i) * 1e-3)
        assert w1 != 0.0
        x = model.rk4_step(x, 0.3, 0.2, w1, w2, 1e-3)
    xa = np.array(X0)
    held.advance_paper_disturbance(xa, 0.3, 0.2, first, 10, 1e-3)
    assert xa.tolist() == x


def test_stepper_compiled_equals_pure_python_over_a_flight(vehicle: VehicleParams) -> None:
    def ramp(t_s: float) -> tuple[float, float]:
        return 0.01 * t_s, -0.02 * math.cos(t_s)

    rng = np.random.default_rng(5)
    commands = [(float(p), float(d)) for p, d in zip(rng.uniform(0.0, 1.5, 300), rng.uniform(-0.5, 0.5, 300),
                                                     strict=True)]
    for dist in (paper_disturbance, ramp, None):
        fast = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=dist)
        ref = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=dist, compiled=False)
        for i, (phi, de) in enumerate(commands):
            # near the trim; every 50th command beyond both limits (saturated on both paths)
            p, d = (5.0, -1.0) if i % 50 == 0 else (0.28 + 0.1 * (phi - 0.75), 0.2 + 0.2 * de)
            assert fast.advance(p, d, 10) == ref.advance(p, d, 10)
            assert fast.saturated == ref.saturated == ((True, True) if i % 50 == 0 else (False, False))
        assert fast.x == ref.x and fast.step_index == ref.step_index == 3000
        assert all(math.isfinite(v) for v in fast.x)


def test_gust_enters_as_air_relative_speed_and_angle(vehicle: VehicleParams) -> None:
    """docs/model.md 7a: the pitching moment (pure aerodynamics and thrust) sees V + u_g and alpha + alpha_g."""
    rhs = ScalarModel(vehicle).rhs
    x = list(X0)
    gusty = rhs(x, 0.3, 0.2, 0.0, 0.0, 4.0, 6e-4)
    moved = rhs([x[0], x[1] + 4.0, x[2] + 6e-4, *x[3:]], 0.3, 0.2, 0.0, 0.0)
    assert gusty[4] == moved[4]  # Q'
    assert gusty[0] == rhs(x, 0.3, 0.2, 0.0, 0.0)[0]  # H' = V sin(gamma): inertial
    assert gusty[1] != rhs(x, 0.3, 0.2, 0.0, 0.0)[1]


def test_turbulent_stepper_equal_to_the_scalar_path_and_to_its_grouping(vehicle: VehicleParams) -> None:
    """The gust is held per sample: compiled == pure Python to the bit, and steps in any grouping agree."""
    from plant_sim.turbulence import DrydenGust, DrydenParams

    def gust() -> DrydenGust:
        return DrydenGust(DrydenParams(5.0, 5.0), 8500.0, 0.01, seed=11)

    fast = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=paper_disturbance, gust=gust())
    ref = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=paper_disturbance, compiled=False, gust=gust())
    odd = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=paper_disturbance, gust=gust())
    calm = PlantStepper(vehicle, dt_s=1e-3, x0=X0, disturbance=paper_disturbance)
    for _ in range(100):
        assert fast.advance(0.3, 0.2, 10) == ref.advance(0.3, 0.2, 10)
        odd.advance(0.3, 0.2, 3)
        odd.advance(0.3, 0.2, 7)
        calm.advance(0.3, 0.2, 10)
    assert odd.x == fast.x
    assert fast.gust != (0.0, 0.0, 0.0) and fast.x != calm.x
    with pytest.raises(ValueError, match="whole multiple"):
        PlantStepper(vehicle, dt_s=3e-3, x0=X0, gust=gust())
