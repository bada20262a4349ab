"""Level-flight trim of the nonlinear model over the envelope (MODEL.md section 2, step 1).

At a trim, theta = alpha, Q = 0 (flight-path angle zero) and V' = alpha' = Q' = 0 are
solved for (alpha, phi, delta_e); the flexible coordinates sit at their static
deflection eta_i = N_i(alpha, delta_e) / omega_i^2.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from interfaces.arrays import FloatArray
from interfaces.envelope import DEFAULT_ENVELOPE, Envelope
from interfaces.state import IDX_ALPHA, IDX_ETA1, IDX_ETA2, IDX_Q, IDX_THETA, IDX_V, N_STATES
from plant_sim.model import derivatives_batch
from plant_sim.params import VehicleParams

TRIM_RESIDUAL_TOL = 1e-8
"""Largest accepted max |x'| at a trim (the vehicle-model issue's acceptance bound)."""


class TrimError(ValueError):
    """A trim that cannot be computed: outside the envelope, or no convergence."""


@dataclass(frozen=True)
class TrimPoint:
    """One level-flight equilibrium.

    Attributes
    ----------
    velocity_ftps, altitude_ft : float
        The scheduling point.
    alpha_rad, phi, delta_e_rad, eta1, eta2 : float
        The trim angle of attack, fuel ratio, elevator and static flexible deflections.
    residual : float
        max |x'| over all nine state derivatives at the trim.
    iterations : int
        Newton iterations used.
    """

    velocity_ftps: float
    altitude_ft: float
    alpha_rad: float
    phi: float
    delta_e_rad: float
    eta1: float
    eta2: float
    residual: float
    iterations: int

    @property
    def state(self) -> FloatArray:
        """The trim state x_eq in the order of :mod:`interfaces.state`."""
        x = np.zeros(N_STATES)
        x[0], x[IDX_V] = self.altitude_ft, self.velocity_ftps
        x[IDX_ALPHA], x[IDX_THETA] = self.alpha_rad, self.alpha_rad
        x[IDX_ETA1], x[IDX_ETA2] = self.eta1, self.eta2
        return x

    @property
    def input(self) -> FloatArray:
        """The trim input u_eq = [phi, delta_e]."""
        return np.array([self.phi, self.delta_e_rad])

    def to_json(self) -> dict[str, float | int]:
        """JSON-ready record with degrees added for the angles."""
        d: dict[str, float | int] = dict(asdict(self))
        d["alpha_deg"] = math.degrees(self.alpha_rad)
        d["delta_e_deg"] = math.degrees(self.delta_e_rad)
        return d


def _state_of(p: VehicleParams, v: float, h: float, z: NDArray[np.generic]) -> NDArray[np.generic]:
    """Trim-candidate state for unknowns z = [alpha, phi, delta_e] (complex allowed)."""
    a, _, de = z
    x = np.zeros(N_STATES, dtype=np.result_type(z, float))
    x[0], x[IDX_V], x[IDX_ALPHA], x[IDX_THETA] = h, v, a, a
    x[IDX_ETA1] = (p.n1_alpha2 * a * a + p.n1_alpha * a + p.n1_0) / p.omega1_rad_per_s**2
    x[IDX_ETA2] = (p.n2_alpha2 * a * a + p.n2_alpha * a + p.n2_de * de + p.n2_0) / p.omega2_rad_per_s**2
    return x


def _residual3(p: VehicleParams, v: float, h: float, z: NDArray[np.generic]) -> NDArray[np.generic]:
    x = _state_of(p, v, h, z)
    f = derivatives_batch(p, x[:, None], np.asarray(z[1:], dtype=x.dtype)[:, None])[:, 0]
    return np.array([f[IDX_V], f[IDX_ALPHA], f[IDX_Q]])


def trim(
    p: VehicleParams, velocity_ftps: float, altitude_ft: float, *,
    envelope: Envelope | None = DEFAULT_ENVELOPE, max_iter: int = 50,
    initial_guess: tuple[float, float, float] = (0.02, 0.3, 0.2),
) -> TrimPoint:
    """Trim the vehicle in level flight at (V, H) by Newton's method with a complex-step Jacobian.

    Parameters
    ----------
    p : VehicleParams
        The vehicle.
    velocity_ftps, altitude_ft : float
        The trim point.
    envelope : Envelope or None
        Refuse points outside it (None: no check).
    max_iter : int
        Newton iteration limit.
    initial_guess : tuple
        (alpha_rad, phi, delta_e_rad) to start from.

    Returns
    -------
    TrimPoint

    Raises
    ------
    TrimError
        Outside the envelope, or no convergence to ``TRIM_RESIDUAL_TOL``.
    """
    if envelope is not None:
        why = envelope.why_outside(velocity_ftps, altitude_ft)
        if why is not None:
            raise TrimError(f"cannot trim: {why}")
    elif not (math.isfinite(velocity_ftps) and math.isfinite(altitude_ft)) or velocity_ftps <= 0:
        raise TrimError(f"cannot trim at V={velocity_ftps}, H={altitude_ft}")
    z = np.array(initial_guess, dtype=float)
    h_cs = 1e-30
    residual = math.inf
    for it in range(1, max_iter + 1):  # noqa: B007 (it is reported as TrimPoint.iterations)
        r = _residual3(p, velocity_ftps, altitude_ft, z).real
        jac = np.empty((3, 3))
        for j in range(3):
            zc = z.astype(complex)
            zc[j] += 1j * h_cs
            jac[:, j] = _residual3(p, velocity_ftps, altitude_ft, zc).imag / h_cs
        try:
            dz = np.linalg.solve(jac, -r)
        except np.linalg.LinAlgError as exc:
            raise TrimError(f"trim Jacobian singular at V={velocity_ftps}, H={altitude_ft}") from exc
        # damp steps that would leave the model's validity (|alpha| < 0.5 rad)
        scale = min(1.0, 0.1 / max(abs(dz[0]), 1e-300))
        z = z + scale * dz
        if not np.all(np.isfinite(z)):
            break
        full = derivatives_batch(
            p, _state_of(p, velocity_ftps, altitude_ft, z)[:, None], z[1:, None]
        )[:, 0]
        residual = float(np.max(np.abs(full)))
        if residual < TRIM_RESIDUAL_TOL * 1e-2 and np.max(np.abs(scale * dz)) < 1e-13:
            break
    if not math.isfinite(residual) or residual >= TRIM_RESIDUAL_TOL:
        raise TrimError(
            f"trim did not converge at V={velocity_ftps} ft/s, H={altitude_ft} ft "
            f"(max |x'| = {residual:.3g} after {max_iter} iterations)"
        )
    a, phi, de = (float(c) for c in z)
    x = _state_of(p, velocity_ftps, altitude_ft, z)
    return TrimPoint(
        velocity_ftps=float(velocity_ftps), altitude_ft=float(altitude_ft), alpha_rad=a, phi=phi,
        delta_e_rad=de, eta1=float(x[IDX_ETA1]), eta2=float(x[IDX_ETA2]), residual=residual,
        iterations=it,
    )


@dataclass(frozen=True)
class TrimGrid:
    """Trims on a rectangular grid: ``points[i][j]`` at (velocities[i], altitudes[j])."""

    velocities_ftps: FloatArray
    altitudes_ft: FloatArray
    points: list[list[TrimPoint]]

    def flat(self) -> Iterable[TrimPoint]:
        """Iterate over every trim point."""
        for row in self.points:
            yield from row


def trim_grid(
    p: VehicleParams, velocities_ftps: FloatArray, altitudes_ft: FloatArray, *,
    envelope: Envelope | None = DEFAULT_ENVELOPE,
    progress: Callable[[int, int], None] | None = None,
) -> TrimGrid:
    """Trim every (V, H) of a grid, warm-starting each point from its neighbour.

    Parameters
    ----------
    progress : callable, optional
        Called as ``progress(done, total)`` after each point.
    """
    vs = np.asarray(velocities_ftps, dtype=float)
    hs = np.asarray(altitudes_ft, dtype=float)
    total, done = vs.size * hs.size, 0
    rows: list[list[TrimPoint]] = []
    guess = (0.02, 0.3, 0.2)
    for v in vs:
        row: list[TrimPoint] = []
        for h in hs:
            tp = trim(p, float(v), float(h), envelope=envelope, initial_guess=guess)
            guess = (tp.alpha_rad, tp.phi, tp.delta_e_rad)
            row.append(tp)
            done += 1
            if progress is not None:
                progress(done, total)
        guess = (row[0].alpha_rad, row[0].phi, row[0].delta_e_rad)
        rows.append(row)
    return TrimGrid(vs, hs, rows)
