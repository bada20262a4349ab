"""Level-flight trim (MODEL.md section 2, step 1): check values and residuals over the envelope."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from design.lpv import LPVModel
from design.trim import TRIM_RESIDUAL_TOL, TrimError, trim, trim_grid
from interfaces.state import IDX_ALPHA, IDX_Q, IDX_THETA
from plant_sim.model import ScalarModel
from plant_sim.params import VehicleParams


def test_check_values_at_envelope_centre(vehicle: VehicleParams) -> None:
    # MODEL.md "Check values": alpha = 1.188 deg, phi = 0.2818, delta_e = 11.49 deg (to the digits given)
    tp = trim(vehicle, 9000.0, 87500.0)
    assert round(math.degrees(tp.alpha_rad), 3) == pytest.approx(1.188, abs=1e-9)
    assert round(tp.phi, 4) == pytest.approx(0.2818, abs=1e-9)
    assert round(math.degrees(tp.delta_e_rad), 2) == pytest.approx(11.49, abs=1e-9)
    assert tp.residual < 1e-12
    js = tp.to_json()
    assert js["alpha_deg"] == pytest.approx(math.degrees(js["alpha_rad"]))
    assert js["delta_e_deg"] == pytest.approx(math.degrees(js["delta_e_rad"]))


def test_every_grid_trim_converges_below_1e8(vehicle: VehicleParams, lpv_model: LPVModel) -> None:
    # the residual is recomputed with the scalar path, independent of the batched one the trim uses
    rhs = ScalarModel(vehicle).rhs
    points = list(lpv_model.grid.flat())
    assert len(points) == 17 * 11
    for tp in points:
        x = tp.state
        assert x[IDX_THETA] == x[IDX_ALPHA] and x[IDX_Q] == 0.0  # level flight, gamma = 0
        f = rhs([float(c) for c in x], tp.phi, tp.delta_e_rad, 0.0, 0.0)
        assert max(abs(c) for c in f) < TRIM_RESIDUAL_TOL, (tp.velocity_ftps, tp.altitude_ft)
        assert tp.residual < TRIM_RESIDUAL_TOL
        assert vehicle.phi_min <= tp.phi <= vehicle.phi_max
        assert vehicle.delta_e_min_rad <= tp.delta_e_rad <= vehicle.delta_e_max_rad


def test_dense_grid_including_edges(vehicle: VehicleParams) -> None:
    calls: list[tuple[int, int]] = []
    vs = np.linspace(8200.0, 9800.0, 9)
    hs = np.linspace(85000.0, 90000.0, 4)
    grid = trim_grid(vehicle, vs, hs, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (36, 36) and len(calls) == 36
    assert max(tp.residual for tp in grid.flat()) < TRIM_RESIDUAL_TOL
    # thrust must rise with speed: phi grows with V at fixed H
    phis = [row[0].phi for row in grid.points]
    assert all(b > a for a, b in itertools.pairwise(phis))


@pytest.mark.parametrize(("v", "h"), [(8199.0, 87500.0), (9800.5, 87500.0), (9000.0, 84000.0),
                                      (9000.0, 90001.0), (math.nan, 87500.0), (9000.0, math.inf)])
def test_outside_envelope_is_an_error(vehicle: VehicleParams, v: float, h: float) -> None:
    with pytest.raises(TrimError, match="cannot trim"):
        trim(vehicle, v, h)


def test_no_thrust_vehicle_does_not_converge(vehicle: VehicleParams) -> None:
    # without thrust no level flight exists: the trim must fail, not return a wrong answer
    weak = dataclasses.replace(vehicle, b1=0.0, b2=0.0, b3=0.0, b4=0.0, b5=0.0, b6=0.0, b7=0.0, b8=0.0)
    with pytest.raises(TrimError):
        trim(weak, 9000.0, 87500.0)
