"""Dryden turbulence (plant_sim.turbulence): spectra against the MIL-F-8785C PSDs, seeds, the intensity chart."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.signal import welch

from plant_sim.turbulence import DrydenGust, DrydenParams, high_altitude_intensity_ftps

V_FTPS = 8000.0
DT_S = 0.01
PARAMS = DrydenParams(sigma_u_ftps=5.0, sigma_w_ftps=3.0)


@pytest.fixture(scope="module")
def samples() -> np.ndarray:
    """2^17 samples (1,311 s) of 8 independent vehicles, shape (n, 2, 8)."""
    g = DrydenGust(PARAMS, V_FTPS, DT_S, seed=20261215, n=8)
    return g.advance(2**17)


def test_spectra_match_the_dryden_psds(samples: np.ndarray) -> None:
    """Welch estimate (8 vehicles x 64 segments) against the analytic one-sided PSD per Hz.

    Tolerance: the mean ratio in each of five log-spaced bands between 0.1 and 5 Hz (around the
    corner frequencies V / (2 pi L) of 0.73 Hz (u) and 1.46 Hz (w), far below the 50 Hz Nyquist
    frequency, where the exact discretisation's aliasing is below 1 %) within 10 %; with about 500
    averaged periodograms per bin the estimate's own scatter is a few percent. Scale lengths 30 %
    off miss it by 20-28 % in the outer bands.
    """
    edges = np.logspace(np.log10(0.1), np.log10(5.0), 6)
    for ch, psd in ((0, PARAMS.psd_u), (1, PARAMS.psd_w)):
        f, pxx = welch(samples[:, ch, :], fs=1.0 / DT_S, nperseg=4096, axis=0)
        est = pxx.mean(axis=1)
        for lo, hi in itertools.pairwise(edges):
            sel = (f >= lo) & (f < hi)
            ratio = float(np.mean(est[sel] / psd(f[sel], V_FTPS)))
            assert ratio == pytest.approx(1.0, abs=0.10), (ch, lo, hi, ratio)


def test_stationary_from_the_first_sample(samples: np.ndarray) -> None:
    """The state starts in its stationary law: the RMS of the first second equals sigma (many vehicles)."""
    g = DrydenGust(PARAMS, V_FTPS, DT_S, seed=3, n=4000)
    first = g.advance(100)
    assert np.std(first[:, 0, :]) == pytest.approx(PARAMS.sigma_u_ftps, rel=0.03)
    assert np.std(first[:, 1, :]) == pytest.approx(PARAMS.sigma_w_ftps, rel=0.03)
    assert np.std(samples[:, 0, :]) == pytest.approx(PARAMS.sigma_u_ftps, rel=0.05)


def test_same_seed_same_gusts_bit_for_bit() -> None:
    a = DrydenGust(PARAMS, V_FTPS, DT_S, seed=7, n=3).advance(500)
    b = DrydenGust(PARAMS, V_FTPS, DT_S, seed=7, n=3).advance(500)
    c = DrydenGust(PARAMS, V_FTPS, DT_S, seed=8, n=3).advance(500)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # in pieces or at once: the same stream
    g = DrydenGust(PARAMS, V_FTPS, DT_S, seed=7, n=3)
    assert np.array_equal(np.concatenate([g.advance(200), g.advance(300)]), a)


def test_zero_intensity_is_calm() -> None:
    g = DrydenGust(DrydenParams(0.0, 0.0), V_FTPS, DT_S, seed=1)
    assert np.all(g.advance(50) == 0.0)


def test_intensity_chart_at_the_vehicle_altitudes() -> None:
    """MIL-F-8785C Figure 7 ends at 80,000 ft: held there; light and moderate are zero that high."""
    assert high_altitude_intensity_ftps(1e-5, 85000.0) == 5.1
    assert high_altitude_intensity_ftps(1e-6, 90000.0) == 7.2
    assert high_altitude_intensity_ftps(1e-2, 85000.0) == 0.0
    assert high_altitude_intensity_ftps(1e-3, 70000.0) == 0.0
    assert high_altitude_intensity_ftps(1e-3, 40000.0) == pytest.approx(0.5 * (5.0 + 4.2))
    with pytest.raises(ValueError, match="probability of exceedance"):
        high_altitude_intensity_ftps(0.5, 85000.0)


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="sigma_u_ftps"):
        DrydenParams(-1.0, 1.0)
    with pytest.raises(ValueError, match="length_w_ft"):
        DrydenParams(1.0, 1.0, length_w_ft=0.0)
    with pytest.raises(ValueError, match="velocity"):
        DrydenGust(PARAMS, 0.0, DT_S, seed=1)
    with pytest.raises(ValueError, match="step"):
        DrydenGust(PARAMS, V_FTPS, float("nan"), seed=1)
