"""Dryden turbulence of MIL-F-8785C: longitudinal and vertical gust velocities, discretised exactly.

The Dryden spectra of MIL-F-8785C (section 3.7.2.1; MIL-HDBK-1797 appendix A), with the
scale lengths L and intensities sigma of a gust field flown through at the airspeed V
(Taylor's frozen-field hypothesis: temporal frequency omega = Omega V), one-sided in
omega >= 0 so that their integral is sigma^2:

    Phi_u(omega) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u omega / V)^2)
    Phi_w(omega) = sigma_w^2 (L_w / (pi V)) (1 + 3 (L_w omega / V)^2) / (1 + (L_w omega / V)^2)^2

are the outputs of the shaping filters, driven by unit white noise,

    H_u(s) = sigma_u sqrt(2 tau_u) / (1 + tau_u s),
    H_w(s) = sigma_w sqrt(tau_w) (1 + sqrt(3) tau_w s) / (1 + tau_w s)^2,    tau = L / V.

Both are discretised *exactly* over the step h (zero-order hold is not an approximation here:
the process is a continuous Gauss-Markov process and its samples obey x_{k+1} = Phi x_k + e_k
with Phi = e^{A h} and e_k ~ N(0, Q_d), Q_d = integral_0^h e^{A s} B B^T e^{A^T s} ds, computed
with Van Loan's matrix exponential), so the samples have the continuous process's statistics
at any step size. The state starts from its stationary distribution (no start-up transient).
The noise comes from numpy's PCG64 generator seeded with ``seed``: the same seed gives the same
gusts, bit for bit.

Above 2,000 ft MIL-F-8785C takes L_u = 2 L_w = 1750 ft and the intensities from its Figure 7
(probability of exceedance against altitude): :func:`high_altitude_intensity_ftps`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import scipy.linalg

from interfaces.arrays import FloatArray
from interfaces.config_checks import check_choice, check_nonnegative, check_positive

HIGH_ALTITUDE_LENGTH_U_FT: Final[float] = 1750.0
"""L_u above 2,000 ft (MIL-F-8785C 3.7.2.1); L_w = L_u / 2."""

POE_ALTITUDES_FT: Final[tuple[float, ...]] = (
    500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0, 55000.0, 65000.0, 75000.0, 80000.0)
"""Altitudes of the MIL-F-8785C Figure 7 intensity chart (its last row is 80,000 ft)."""

POE_PROBABILITIES: Final[tuple[float, ...]] = (2e-1, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
"""Probabilities of exceedance of the chart's curves (1e-2 'light', 1e-3 'moderate', 1e-5 'severe')."""

POE_INTENSITY_FTPS: Final[tuple[tuple[float, ...], ...]] = (
    (3.2, 2.2, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
    (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
    (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
    (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
    (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
)
"""sigma (ft/s) of MIL-F-8785C Figure 7, one row per probability of :data:`POE_PROBABILITIES`,
one column per altitude of :data:`POE_ALTITUDES_FT` (the digitisation JSBSim uses)."""


def high_altitude_intensity_ftps(probability: float, altitude_ft: float) -> float:
    """sigma_u = sigma_v = sigma_w (ft/s) above 2,000 ft for a probability of exceedance.

    Linear in altitude between the chart's points and held at its ends (above 80,000 ft the
    chart has no data: its 80,000 ft values are used). ``probability`` must be one of
    :data:`POE_PROBABILITIES`.

    Raises
    ------
    ValueError
        Another probability, or a non-finite altitude.
    """
    check_choice("probability of exceedance", probability, POE_PROBABILITIES)
    if not math.isfinite(altitude_ft):
        raise ValueError(f"altitude must be finite, got {altitude_ft!r}")
    row = POE_INTENSITY_FTPS[POE_PROBABILITIES.index(probability)]
    return float(np.interp(altitude_ft, POE_ALTITUDES_FT, row))


@dataclass(frozen=True)
class DrydenParams:
    """Intensities and scale lengths of the longitudinal (u) and vertical (w) gusts.

    Attributes
    ----------
    sigma_u_ftps, sigma_w_ftps : float
        RMS gust velocities (>= 0).
    length_u_ft, length_w_ft : float
        Scale lengths (> 0).
    """

    sigma_u_ftps: float
    sigma_w_ftps: float
    length_u_ft: float = HIGH_ALTITUDE_LENGTH_U_FT
    length_w_ft: float = HIGH_ALTITUDE_LENGTH_U_FT / 2.0

    def __post_init__(self) -> None:
        check_nonnegative("sigma_u_ftps", self.sigma_u_ftps)
        check_nonnegative("sigma_w_ftps", self.sigma_w_ftps)
        check_positive("length_u_ft", self.length_u_ft)
        check_positive("length_w_ft", self.length_w_ft)

    def psd_u(self, frequency_hz: FloatArray, velocity_ftps: float) -> FloatArray:
        """One-sided PSD of u_g per Hz (integral over f >= 0 is sigma_u^2)."""
        tau = self.length_u_ft / velocity_ftps
        x = 2.0 * math.pi * np.asarray(frequency_hz) * tau
        out: FloatArray = 4.0 * self.sigma_u_ftps**2 * tau / (1.0 + x * x)
        return out

    def psd_w(self, frequency_hz: FloatArray, velocity_ftps: float) -> FloatArray:
        """One-sided PSD of w_g per Hz (integral over f >= 0 is sigma_w^2)."""
        tau = self.length_w_ft / velocity_ftps
        x = 2.0 * math.pi * np.asarray(frequency_hz) * tau
        out: FloatArray = 2.0 * self.sigma_w_ftps**2 * tau * (1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2
        return out


def _shaping_filters(p: DrydenParams, velocity_ftps: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Continuous (A, B, C) of [u filter; w filter] driven by two unit white noises, outputs [u_g, w_g]."""
    tu = p.length_u_ft / velocity_ftps
    tw = p.length_w_ft / velocity_ftps
    a = np.zeros((3, 3))
    b = np.zeros((3, 2))
    c = np.zeros((2, 3))
    # u: x0' = -x0 / tu + sigma_u sqrt(2 / tu) n0 (stationary variance sigma_u^2)
    a[0, 0] = -1.0 / tu
    b[0, 0] = p.sigma_u_ftps * math.sqrt(2.0 / tu)
    c[0, 0] = 1.0
    # w: (1 + sqrt(3) tw s) / (1 + tw s)^2 in controllable form, x1'' + 2/tw x1' + x1/tw^2 = n1 / tw^2
    a[1, 2] = 1.0
    a[2, 1] = -1.0 / tw**2
    a[2, 2] = -2.0 / tw
    b[2, 1] = 1.0 / tw**2
    c[1, 1] = 1.0
    c[1, 2] = math.sqrt(3.0) * tw
    # scale the w noise so that the stationary variance of w_g is sigma_w^2
    sub = slice(1, 3)
    p_w = scipy.linalg.solve_continuous_lyapunov(a[sub, sub], -b[sub, 1:2] @ b[sub, 1:2].T)
    var = float(c[1, sub] @ p_w @ c[1, sub])
    b[2, 1] *= p.sigma_w_ftps / math.sqrt(var) if var > 0 else 0.0
    return a, b, c


class DrydenGust:
    """Seeded Dryden gusts (u_g, w_g) for N vehicles at the sample step ``dt_s`` (exact discretisation).

    The recursion x_{k+1} = Phi x_k + L n_k and the output (u_g, w_g) = C x run in numba
    (:func:`gust_next`, :func:`gust_output`, compiled on first use and cached on disk); the
    campaign kernel calls the same two functions, so a campaign run and a plant flying the same
    seed see the same gusts to the bit. Normals are drawn per sample as an (ns, N) block, so
    advancing in pieces gives the same stream as at once.

    Parameters
    ----------
    params : DrydenParams
    velocity_ftps : float
        Airspeed at which the frozen field is flown through (sets tau = L / V).
    dt_s : float
        Sample step.
    seed : int or numpy.random.SeedSequence
        Seed of numpy's PCG64 generator: the same seed gives the same gusts, bit for bit.
    n : int
        Independent vehicles (columns).
    filters : tuple, optional
        :func:`discretised_filters` of these parameters, velocity and step, when already computed.
    """

    def __init__(self, params: DrydenParams, velocity_ftps: float, dt_s: float,
                 seed: int | np.random.SeedSequence, n: int = 1,
                 filters: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None) -> None:
        check_positive("velocity", velocity_ftps)
        check_positive("step", dt_s)
        if n < 1:
            raise ValueError(f"need at least one vehicle, got {n}")
        self.params = params
        self.dt_s = dt_s
        self.velocity_ftps = velocity_ftps
        self.phi, self.noise_factor, self.c, p_inf = (
            filters if filters is not None else discretised_filters(params, velocity_ftps, dt_s))
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self.state: FloatArray = _psd_factor(p_inf) @ self.rng.standard_normal((self.phi.shape[0], n))
        self._filter: _FilterFn = compiled_filter()["_filter"]

    @property
    def value(self) -> FloatArray:
        """Current (u_g, w_g), shape (2, N), ft/s."""
        out = np.empty((1, 2, self.state.shape[1]))
        self._filter(self.phi, self.noise_factor, self.c, self.state.copy(), np.empty((0, 3, self.state.shape[1])),
                     out)
        first: FloatArray = out[0]
        return first

    def advance(self, n_steps: int = 1) -> FloatArray:
        """Advance ``n_steps`` samples; return every sample after each step, shape (n_steps, 2, N)."""
        normals = self.rng.standard_normal((n_steps, *self.state.shape))
        out = np.empty((n_steps + 1, 2, self.state.shape[1]))
        self._filter(self.phi, self.noise_factor, self.c, self.state, normals, out)
        return out[1:]


def discretised_filters(params: DrydenParams, velocity_ftps: float,
                        dt_s: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(Phi, L, C, P_inf) of the exactly discretised shaping filters (module docstring).

    Phi = e^{A h}; L L^T = Q_d, the covariance of the noise over one step (Van Loan); C the
    output map to (u_g, w_g); P_inf the stationary state covariance (the initial law).
    """
    a, b, c = _shaping_filters(params, velocity_ftps)
    ns = a.shape[0]
    # Van Loan: expm([[-A, B B^T], [0, A^T]] h) = [[., Phi^-1 Qd], [0, Phi^T]]
    big = np.zeros((2 * ns, 2 * ns))
    big[:ns, :ns] = -a
    big[:ns, ns:] = b @ b.T
    big[ns:, ns:] = a.T
    e = scipy.linalg.expm(big * dt_s)
    phi = np.ascontiguousarray(e[ns:, ns:].T)
    q_d = phi @ e[:ns, ns:]
    q_d = 0.5 * (q_d + q_d.T)
    p_inf = scipy.linalg.solve_discrete_lyapunov(phi, q_d)
    return phi, np.ascontiguousarray(_psd_factor(q_d)), np.ascontiguousarray(c), p_inf


def gust_next(phi: FloatArray, lf: FloatArray, x0: float, x1: float, x2: float, n0: float, n1: float,
              n2: float) -> tuple[float, float, float]:
    """One sample of the recursion x' = Phi x + L n (the three filter states; numba-compiled)."""
    return (phi[0, 0] * x0 + phi[0, 1] * x1 + phi[0, 2] * x2 + (lf[0, 0] * n0 + lf[0, 1] * n1 + lf[0, 2] * n2),
            phi[1, 0] * x0 + phi[1, 1] * x1 + phi[1, 2] * x2 + (lf[1, 0] * n0 + lf[1, 1] * n1 + lf[1, 2] * n2),
            phi[2, 0] * x0 + phi[2, 1] * x1 + phi[2, 2] * x2 + (lf[2, 0] * n0 + lf[2, 1] * n1 + lf[2, 2] * n2))


def gust_output(c: FloatArray, x0: float, x1: float, x2: float) -> tuple[float, float]:
    """(u_g, w_g) = C x (numba-compiled)."""
    return (c[0, 0] * x0 + c[0, 1] * x1 + c[0, 2] * x2, c[1, 0] * x0 + c[1, 1] * x1 + c[1, 2] * x2)


def _filter(phi: FloatArray, lf: FloatArray, c: FloatArray, x: FloatArray, normals: FloatArray,
            out: FloatArray) -> None:
    """out[0] = C x, then ``len(normals)`` samples of the recursion into out[1:], x in place."""
    for j in range(x.shape[1]):
        x0, x1, x2 = x[0, j], x[1, j], x[2, j]
        out[0, 0, j], out[0, 1, j] = gust_output(c, x0, x1, x2)
        for k in range(normals.shape[0]):
            x0, x1, x2 = gust_next(phi, lf, x0, x1, x2, normals[k, 0, j], normals[k, 1, j], normals[k, 2, j])
            out[k + 1, 0, j], out[k + 1, 1, j] = gust_output(c, x0, x1, x2)
        x[0, j], x[1, j], x[2, j] = x0, x1, x2


_FilterFn = Callable[[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray], None]
_compiled: dict[str, Any] = {}


def compiled_filter() -> dict[str, Any]:
    """:func:`gust_next`, :func:`gust_output` (inlined into their callers: the filter loop and the campaign
    kernel) and :func:`_filter`, compiled by :func:`plant_sim.jit.compile_functions` on first use."""
    if not _compiled:
        import sys

        from plant_sim.jit import compile_functions

        _compiled.update(compile_functions(sys.modules[__name__], ("gust_next", "gust_output", "_filter"),
                                           inline=("gust_next", "gust_output")))
    return _compiled


def _psd_factor(m: FloatArray) -> FloatArray:
    """L with L L^T = m for a symmetric positive semi-definite m (eigenvalues clipped at 0)."""
    w, v = np.linalg.eigh(0.5 * (m + m.T))
    out: FloatArray = v * np.sqrt(np.clip(w, 0.0, None))[None, :]
    return out


TURBULENCE_LEVELS: Final[dict[str, float]] = {"light": 1e-4, "moderate": 1e-5, "severe": 1e-6}
"""Probability of exceedance of each named level on MIL-F-8785C Figure 7.

The handbook's own mapping (light 1e-2, moderate 1e-3, severe 1e-5) gives zero intensity at
80,000 ft and above for light and moderate: the air there is almost always calm. A calm
campaign tests nothing, so the levels here are two decades rarer: at 85,000-90,000 ft (the
chart held at its 80,000 ft row) light is 2.1 ft/s, moderate 5.1 ft/s (the handbook's
*severe*) and severe 7.2 ft/s (docs/model.md section 7a)."""


def turbulence_params(level: str, altitude_ft: float) -> DrydenParams | None:
    """The Dryden parameters of a turbulence level at an altitude; None for calm air.

    Parameters
    ----------
    level : str
        ``none``, a key of :data:`TURBULENCE_LEVELS`, or a custom intensity: a number in ft/s
        (sigma_u = sigma_w), e.g. ``"3.5"``.
    altitude_ft : float
        Where the intensity is read off the chart.

    Raises
    ------
    ValueError
        An unknown level or a negative or non-finite intensity (the message lists the levels).
    """
    name = level.strip().lower()
    if name in ("none", "calm", "off"):
        return None
    if name in TURBULENCE_LEVELS:
        sigma = high_altitude_intensity_ftps(TURBULENCE_LEVELS[name], altitude_ft)
    else:
        try:
            sigma = float(name)
        except ValueError:
            raise ValueError(f"turbulence must be none, {', '.join(TURBULENCE_LEVELS)} or an intensity in ft/s, "
                             f"got {level!r}") from None
        check_nonnegative("turbulence intensity (ft/s)", sigma)
    return DrydenParams(sigma_u_ftps=sigma, sigma_w_ftps=sigma)
