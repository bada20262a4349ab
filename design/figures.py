"""Open-loop pictures of the model: poles over the envelope (paper Fig. 6a) and the
nonlinear-versus-LPV check (paper Remark 1, Fig. 3).

matplotlib is imported inside the functions with the non-interactive Agg backend, so
importing this module costs nothing and works without a display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from design.lpv import LPVModel
from design.validate import ValidationResult
from interfaces.arrays import FloatArray
from interfaces.state import INPUT_SYMBOLS, STATE_SYMBOLS


def open_loop_poles(lpv: LPVModel) -> tuple[NDArray[np.complex128], FloatArray]:
    """Eigenvalues of the trim Jacobian A at every grid point of the fit.

    Returns
    -------
    poles : ndarray, shape (n_points, 9), complex
    velocity_ftps : ndarray, shape (n_points,)
        The velocity of each point (for colouring).
    """
    nv, nh = lpv.jac_a.shape[:2]
    poles = np.asarray(np.linalg.eigvals(lpv.jac_a.reshape(nv * nh, 9, 9)), dtype=np.complex128)
    vv = np.repeat(np.asarray(lpv.grid.velocities_ftps, dtype=np.float64), nh)
    return poles, vv


def plot_poles(lpv: LPVModel, out_dir: Path) -> Path:
    """Write ``poles.png``: open-loop poles at every trim of the grid (paper Fig. 6a).

    Three panels: the whole spectrum (flexible modes near 21 and 54 rad/s), a zoom on
    the short-period pair (the unstable real pole near +1.8 rad/s) and one on the
    phugoid / altitude poles at the origin.

    Returns
    -------
    Path
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    poles, vv = open_loop_poles(lpv)
    colour = np.repeat(vv[:, None], poles.shape[1], axis=1).ravel()
    re, im = poles.real.ravel(), poles.imag.ravel()
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8), layout="constrained")
    windows = [
        ("all open-loop poles", None),
        ("short period (zoom)", (-2.5, 2.5, -0.1, 0.1)),
        ("phugoid and altitude (zoom)", (-0.002, 0.001, -0.06, 0.06)),
    ]
    sc = None
    for ax, (title, win) in zip(axes, windows, strict=True):
        if win is None:
            keep = np.ones_like(re, dtype=bool)
        else:
            keep = (re >= win[0]) & (re <= win[1]) & (im >= win[2]) & (im <= win[3])
        sc = ax.scatter(re[keep], im[keep], c=colour[keep], cmap="viridis", marker="x", s=18)
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.axhline(0.0, color="0.5", lw=0.8)
        if win is not None:
            ax.set_xlim(win[0], win[1])
            ax.set_ylim(win[2], win[3])
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-2, 3))
        ax.set_title(title)
        ax.set_xlabel("real part (1/s)")
        ax.set_ylabel("imaginary part (rad/s)")
        ax.grid(True, alpha=0.3)
    assert sc is not None
    fig.colorbar(sc, ax=axes, label="trim velocity (ft/s)")
    nv, nh = lpv.jac_a.shape[:2]
    fig.suptitle(f"Open-loop poles over the envelope ({nv} x {nh} trims), cf. Zhang et al. 2019 Fig. 6(a)")
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "poles.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_validation(result: ValidationResult, out_dir: Path) -> Path:
    """Write ``validate.png``: nonlinear vs LPV deviations and their difference (paper Fig. 3).

    Columns: rigid-body states, their difference, flexible states, their difference;
    the last flexible row shows the input sequence.

    Returns
    -------
    Path
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.time_s
    nl, lp, diff = result.nonlinear_delta, result.lpv_delta, result.difference
    fig, axes = plt.subplots(5, 4, figsize=(17, 13), sharex=True)
    for col, states in ((0, range(5)), (2, range(5, 9))):          # rigid body, then flexible modes
        for row, idx in enumerate(states):
            ax = axes[row, col]
            ax.plot(t, nl[:, idx], label="nonlinear")
            ax.plot(t, lp[:, idx], "--", label="LPV")
            ax.set_ylabel(f"Δ{STATE_SYMBOLS[idx]}")
            axes[row, col + 1].plot(t, diff[:, idx], color="C3")
            axes[row, col + 1].set_ylabel(f"LPV − NL, {STATE_SYMBOLS[idx]}")
    ax_u = axes[4, 2]
    for j, sym in enumerate(INPUT_SYMBOLS):
        ax_u.step(t, result.input_delta[:, j], where="post", label=f"Δ{sym}")
    ax_u.set_ylabel("input deviation")
    ax_u.legend(loc="upper right", fontsize=8)
    axes[4, 3].axis("off")
    axes[0, 0].legend(loc="upper left", fontsize=8)
    axes[0, 0].set_title("rigid body")
    axes[0, 1].set_title("rigid body: difference")
    axes[0, 2].set_title("flexible modes")
    axes[0, 3].set_title("flexible modes: difference")
    for ax in axes[-1, :3]:
        ax.set_xlabel("time (s)")
    for ax in axes.ravel():
        ax.grid(True, alpha=0.3)
    tp = result.trim
    fig.suptitle(
        f"Nonlinear model vs polytopic LPV model (mode '{result.mode_name}') around the trim "
        f"V = {tp.velocity_ftps:g} ft/s, H = {tp.altitude_ft:g} ft; cf. Zhang et al. 2019 Remark 1, Fig. 3"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "validate.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
