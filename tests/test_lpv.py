"""Polynomial LPV fit (paper eq. 2, Appendix A form) and its comparison with the paper's Appendix A."""

from __future__ import annotations

import numpy as np
import pytest

from design.appendix_a import (
    PAPER_COEFFICIENTS,
    compare_with_paper,
    entry_index,
    entry_name,
    markdown_table,
    paper_value,
)
from design.cli_model import lpv_report
from design.linearize import linearize
from design.lpv import LPVModel
from design.trim import trim
from plant_sim.params import VehicleParams

FIT_ERROR_BOUND = 0.02
"""Worst relative fit error we guarantee (measured 1.56 %, entry b13, on the 17 x 11 grid)."""


def test_fit_error_bound_on_the_grid(lpv_model: LPVModel) -> None:
    assert lpv_model.worst_relative_fit_error() < FIT_ERROR_BOUND
    e = lpv_model.fit_errors()
    # entries that are exactly of the fitted form are reproduced to round-off: a13 = -V, a14 = V
    assert e["rel_a"][0, 2] < 1e-12 and e["rel_a"][0, 3] < 1e-12


def test_fit_error_bound_off_the_grid(vehicle: VehicleParams, lpv_model: LPVModel) -> None:
    # independent reference: fresh trims and Jacobians between the grid nodes
    scale_a = np.max(np.abs(lpv_model.jac_a), axis=(0, 1))
    scale_b = np.max(np.abs(lpv_model.jac_b), axis=(0, 1))
    rng = np.random.default_rng(7)
    for _ in range(12):
        v, h = rng.uniform(8200.0, 9800.0), rng.uniform(85000.0, 90000.0)
        tp = trim(vehicle, v, h)
        lm = linearize(vehicle, tp.state, tp.input)
        fa, fb = lpv_model.evaluate(v, h)
        ra = np.abs(fa - lm.a) / np.where(scale_a > 0, scale_a, 1.0)
        rb = np.abs(fb - lm.b) / np.where(scale_b > 0, scale_b, 1.0)
        assert max(ra.max(), rb.max()) < FIT_ERROR_BOUND


def test_raw_coefficients_are_the_paper_form(lpv_model: LPVModel) -> None:
    raw_a, raw_b = lpv_model.raw_coefficients()
    for v, h in ((8200.0, 85000.0), (9413.0, 88123.0)):
        basis = np.array([1.0, v, v * v, h, v * h])
        a, b = lpv_model.evaluate(v, h)
        assert np.allclose(raw_a @ basis, a, rtol=1e-9, atol=1e-12 * np.abs(a).max())
        assert np.allclose(raw_b @ basis, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())


def test_entry_names_follow_the_paper() -> None:
    assert entry_index("a21") == ("a", 1, 0)
    assert entry_index("b12") == ("b", 1, 0)  # dV'/dphi: phi column, V row
    assert entry_index("b25") == ("b", 4, 1)  # dQ'/ddelta_e
    for name in PAPER_COEFFICIENTS:
        assert entry_name(*entry_index(name)) == name
    with pytest.raises(ValueError):
        entry_index("c12")


def test_paper_polynomials_reproduce_the_physics(vehicle: VehicleParams) -> None:
    # App. A a24 is -g(H) (inverse-square gravity, MODEL.md) and a13 = -V is implicit in the matrix
    for h in (85000.0, 90000.0):
        g = vehicle.gravity_ftps2(h)
        for v in (8200.0, 9800.0):
            assert paper_value("a24", v, h) == pytest.approx(-g, rel=2e-5)


def test_comparison_with_appendix_a(lpv_model: LPVModel) -> None:
    cmp = compare_with_paper(lpv_model)
    assert len(cmp.points) == 5 and cmp.tolerance == 0.10
    by = {e.name: e for e in cmp.entries}
    # MODEL.md: these agree within about 3 % (checked at the centre, the last point)
    for name in ("a21", "a22", "a24", "a31", "a32", "a33", "a51", "b12", "b15", "b23"):
        assert by[name].relative_difference[-1] < 0.03, name
    # ... these within about 10 % (worst over the corners and centre, 14 % allowed)
    for name in ("a23", "a53", "b22", "b25"):
        assert by[name].worst_relative_difference < 0.14, name
    # ... and b13 does not agree
    assert "b13" in cmp.disagreeing() and by["b13"].worst_relative_difference > 0.15
    assert set(cmp.agreeing()) | set(cmp.disagreeing()) == set(PAPER_COEFFICIENTS)
    js = cmp.to_json()
    assert "a52" in js["not_compared"] and "a52" not in js["entries"]
    assert js["entries"]["a24"]["agree"] is True and js["entries"]["b13"]["agree"] is False
    table = markdown_table(cmp)
    assert table.count("\n") == 2 + len(PAPER_COEFFICIENTS)


def test_lpv_report(lpv_model: LPVModel) -> None:
    rep = lpv_report(lpv_model)
    assert rep["terms"] == ["1", "V", "V^2", "H", "VH"]
    coeffs = rep["coefficients"]
    assert coeffs["a13"] == pytest.approx([0.0, -1.0, 0.0, 0.0, 0.0], abs=1e-9)
    assert "a12" not in coeffs  # identically zero entries are left out
    assert set(PAPER_COEFFICIENTS) <= set(coeffs)
    fe = rep["fit_error"]
    assert fe["worst_relative"] == pytest.approx(lpv_model.worst_relative_fit_error())
    assert fe["per_entry"][fe["worst_entry"]]["relative"] == pytest.approx(fe["worst_relative"])
