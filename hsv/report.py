"""Figures and ``report.md`` of ``hsv sim`` (the paper's Figs. 6-8 and its method comparison).

Figures (PNG, matplotlib with the Agg backend):

* ``fig6_poles.png`` -- open-loop poles of every vertex plant and closed-loop poles
  A_ik + B_ik K_ik of every vertex, per method (paper Fig. 6);
* ``fig7_tracking.png`` -- H and V of every method against the commanded and the
  prefiltered references (Fig. 7);
* ``fig8_inputs.png`` -- phi and delta_e with their limits (Fig. 8);
* ``switching.png`` -- the realised switching signal sigma(t) per method, waiting spans shaded.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hsv.metrics import (
    TOLERANCE_ALTITUDE_FT,
    TOLERANCE_VELOCITY_FTPS,
    SimResult,
    physical_vertex_systems,
)
from hsv.scenario import Scenario
from interfaces.artifact import GainsArtifact

COLORS = {"pdt": "tab:blue", "mpdt": "tab:red", "arbitrary": "tab:green", "lpv": "tab:purple"}
LABELS = {"pdt": "PDT (Cor. 1)", "mpdt": "MPDT (Thm. 1)", "arbitrary": "arbitrary switching", "lpv": "single LPV"}


def vertex_poles(artifact: GainsArtifact) -> tuple[np.ndarray, np.ndarray]:
    """(open-loop poles of the 9-state vertex plants, closed-loop poles of the 15-state vertex loops)."""
    a, b, _, _ = physical_vertex_systems(artifact)
    k = artifact.gains_physical
    open_loop = [np.linalg.eigvals(a[m, v, :9, :9]) for m in range(a.shape[0]) for v in range(a.shape[1])]
    closed = [np.linalg.eigvals(a[m, v] + b[m, v] @ k[m, v]) for m in range(a.shape[0]) for v in range(a.shape[1])]
    return np.concatenate(open_loop), np.concatenate(closed)


def _figures(out: Path, scenario: Scenario, results: Sequence[SimResult], artifacts: Sequence[GainsArtifact]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Fig. 6: poles
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
    ol, _ = vertex_poles(artifacts[0])
    ax0.plot(ol.real, ol.imag, "kx", ms=6)
    ax0.set_title("(a) open-loop poles, every vertex")
    for art in artifacts:
        _, cl = vertex_poles(art)
        ax1.plot(cl.real, cl.imag, "o", mfc="none", ms=5, color=COLORS.get(art.method), label=LABELS.get(art.method))
    ax1.set_title("(b) closed-loop poles A + B K, every vertex")
    for ax in (ax0, ax1):
        ax.axvline(0.0, color="0.6", lw=0.8)
        ax.set_xlabel("real part (1/s)")
        ax.set_ylabel("imaginary part (rad/s)")
        ax.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "fig6_poles.png", dpi=110)
    plt.close(fig)

    # Fig. 7: tracking
    fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    r0 = results[0]
    for ax, idx, cmd, ref, unit in ((axes[0], 1, r0.commanded_velocity_ftps, r0.reference_velocity_ftps, "V (ft/s)"),
                                    (axes[1], 0, r0.commanded_altitude_ft, r0.reference_altitude_ft, "H (ft)")):
        ax.plot(r0.t_s, cmd, color="0.5", lw=1.0, ls=":", label="operator command")
        ax.plot(r0.t_s, ref, color="k", lw=1.0, ls="--", label="prefiltered reference")
        for r in results:
            ax.plot(r.t_s, r.x[:, idx], color=COLORS.get(r.method), lw=1.2, label=LABELS.get(r.method))
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    axes[1].set_xlabel("t (s)")
    axes[0].set_title(f"Tracking responses, scenario '{scenario.name}'")
    fig.tight_layout()
    fig.savefig(out / "fig7_tracking.png", dpi=110)
    plt.close(fig)

    # Fig. 8: inputs with limits
    lim = artifacts[0].input_limits
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    for r in results:
        axes[0].plot(r.t_s, r.phi, color=COLORS.get(r.method), lw=1.0, label=LABELS.get(r.method))
        axes[1].plot(r.t_s, np.degrees(r.delta_e_rad), color=COLORS.get(r.method), lw=1.0)
    for ax, lo, hi in ((axes[0], lim.phi_min, lim.phi_max),
                       (axes[1], math.degrees(lim.delta_e_min_rad), math.degrees(lim.delta_e_max_rad))):
        ax.axhline(lo, color="r", ls="--", lw=0.8)
        ax.axhline(hi, color="r", ls="--", lw=0.8)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("phi (-)")
    axes[1].set_ylabel("delta_e (deg)")
    axes[1].set_xlabel("t (s)")
    axes[0].legend(fontsize=8, ncol=4)
    axes[0].set_title("Control inputs and their limits (dashed)")
    fig.tight_layout()
    fig.savefig(out / "fig8_inputs.png", dpi=110)
    plt.close(fig)

    # switching signal
    fig, axes = plt.subplots(len(results), 1, figsize=(10, 1.6 * len(results) + 0.8), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], results, strict=True):
        ax.step(r.t_s, r.mode, where="post", color=COLORS.get(r.method), lw=1.4, label="sigma (active)")
        ax.step(r.t_s, r.mode_proposed, where="post", color="0.5", lw=0.8, ls=":", label="proposed")
        if np.any(r.waiting):
            ax.fill_between(r.t_s, -0.3, 2.3, where=r.waiting, color="orange", alpha=0.25, step="post",
                            label="waiting (dwell)")
        ax.set_yticks(range(artifacts[0].partitions.n_modes if r.method != "lpv" else 1))
        ax.set_ylabel(r.method)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[-1, 0].set_xlabel("t (s)")
    axes[0, 0].set_title("Switching signal sigma(t)")
    fig.tight_layout()
    fig.savefig(out / "switching.png", dpi=110)
    plt.close(fig)


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf"
        return f"{v:.{nd}g}"
    return str(v)


def ordering_verdict(metrics: dict[str, dict[str, Any]]) -> tuple[bool | None, str]:
    """Whether the paper's speed ordering MPDT < PDT < {arbitrary, LPV} holds in these runs.

    "Faster" is judged on the integral squared tracking error against the prefiltered
    reference, normalised per output by the smallest value among the methods and summed
    (the rise and settling times are dominated by the common prefilter). Returns
    (holds or None when a method is missing, explanation).
    """
    need = {"pdt", "mpdt", "arbitrary", "lpv"}
    if not need.issubset(metrics):
        return None, "the ordering needs all four methods (run with --method all)"
    ise_h = {m: metrics[m]["ise"]["altitude_ft2_s"] for m in need}
    ise_v = {m: metrics[m]["ise"]["velocity_ft2_per_s"] for m in need}
    h0 = min(ise_h.values()) or 1.0
    v0 = min(ise_v.values()) or 1.0
    score = {m: ise_h[m] / h0 + ise_v[m] / v0 for m in need}
    order = sorted(need, key=lambda m: score[m])
    holds = score["mpdt"] < score["pdt"] < min(score["arbitrary"], score["lpv"])
    text = ("ranking by normalised ISE (lower is faster/tighter tracking): "
            + " < ".join(f"{m} ({score[m]:.5g})" for m in order))
    return holds, text


def write_report(out: Path, scenario: Scenario, results: Sequence[SimResult], artifacts: Sequence[GainsArtifact],
                 metrics: dict[str, dict[str, Any]]) -> Path:
    """Write the figures and ``report.md`` into ``out``; return the report's path."""
    out.mkdir(parents=True, exist_ok=True)
    _figures(out, scenario, results, artifacts)
    lines: list[str] = []
    lines.append(f"# Closed-loop comparison, scenario `{scenario.name}`\n")
    lines.append(f"{scenario.description}. Duration {scenario.duration_s:g} s, plant step "
                 f"{results[0].plant_dt_s * 1e3:g} ms (RK4), control period {results[0].control_period_s * 1e3:g} ms, "
                 f"disturbance `{scenario.disturbance}` (w1 = 0.1 e^-0.001t sin(0.1t + pi) on H', "
                 f"w2 = 0.2 e^-0.001t sin(0.1t + pi) on V').\n")
    lines.append("Reference steps (t, H, V): " + ", ".join(
        f"({r.t_s:g} s, {r.altitude_ft:g} ft, {r.velocity_ftps:g} ft/s)" for r in scenario.references) + ".\n")
    if scenario.injections:
        period = results[0].control_period_s
        lines.append("Injections (`[[injection]]`, applied as the plant applies them): " + "; ".join(
            inj.describe(period) for inj in scenario.planned_injections(period)) + ".\n")
    lines.append(f"Tolerance for *tracks*: final |V error| < {TOLERANCE_VELOCITY_FTPS:g} ft/s and final |H error| < "
                 f"{TOLERANCE_ALTITUDE_FT:g} ft against the last operator command. *Inputs within limits*: the "
                 f"controller never had to clip its command (the plant also clips).\n")
    lines.append("Figures: `fig6_poles.png` (poles, Fig. 6), `fig7_tracking.png` (Fig. 7), `fig8_inputs.png` "
                 "(Fig. 8), `switching.png` (sigma(t)); every control step is in `timeseries.csv`.\n")
    rows: list[tuple[str, Callable[[dict[str, Any]], str]]] = [
        ("certified gamma0", lambda m: _fmt(m["gamma0"])),
        ("certified gamma = beta gamma0", lambda m: _fmt(m["gamma"])),
        ("certified box scale, envelope-wide (sector)", lambda m: _fmt(m.get("box_scale"))),
        ("certified box scale, frozen at the trims (smallest)", lambda m: _fmt(m.get("box_scale_per_trim_min"))),
        ("gain levels flown (schedule)", lambda m: _fmt(m.get("gain_levels"))),
        ("measured L2 gain (linear LPV loop)", lambda m: _fmt(m.get("measured_l2_gain"))),
        ("measured <= certified", lambda m: _fmt(m.get("l2_gain_within_certificate"))),
        ("largest gain entry", lambda m: _fmt(m["max_gain"])),
        ("tracks", lambda m: _fmt(m["tracks"])),
        ("final error V (ft/s)", lambda m: _fmt(m["final_error_velocity_ftps"])),
        ("final error H (ft)", lambda m: _fmt(m["final_error_altitude_ft"])),
        ("rise time V (s, worst step)", lambda m: _fmt(m["rise_time_s"]["velocity_ftps"])),
        ("rise time H (s, worst step)", lambda m: _fmt(m["rise_time_s"]["altitude_ft"])),
        ("settling time V (s, 2 %)", lambda m: _fmt(m["settling_time_s"]["velocity_ftps"])),
        ("settling time H (s, 2 %)", lambda m: _fmt(m["settling_time_s"]["altitude_ft"])),
        ("overshoot V (%)", lambda m: _fmt(m["overshoot_pct"]["velocity_ftps"])),
        ("overshoot H (%)", lambda m: _fmt(m["overshoot_pct"]["altitude_ft"])),
        ("ISE V vs prefiltered ref (ft^2/s)", lambda m: _fmt(m["ise"]["velocity_ft2_per_s"])),
        ("ISE H vs prefiltered ref (ft^2 s)", lambda m: _fmt(m["ise"]["altitude_ft2_s"])),
        ("max abs(V - V_r) (ft/s)", lambda m: _fmt(m["max_abs_tracking_error"]["velocity_ftps"])),
        ("max abs(H - H_r) (ft)", lambda m: _fmt(m["max_abs_tracking_error"]["altitude_ft"])),
        ("phi min / max", lambda m: f"{m['phi_range'][0]:.3f} / {m['phi_range'][1]:.3f}"),
        ("delta_e min / max (deg)", lambda m: f"{math.degrees(m['delta_e_range_rad'][0]):.2f} / "
                                              f"{math.degrees(m['delta_e_range_rad'][1]):.2f}"),
        ("inputs within limits (no clipping)", lambda m: _fmt(m["inputs_within_limits"])),
        ("saturated steps", lambda m: _fmt(m["saturated_steps"])),
        ("switches", lambda m: _fmt(m["switches"])),
        ("switch times (s)", lambda m: ", ".join(f"{t:.2f}" for t in m["switch_times_s"]) or "-"),
        ("time waiting for dwell (s)", lambda m: _fmt(m["waiting_time_s"])),
        ("admissible under own class", lambda m: _fmt(m["admissible"])),
        ("admissible DT / ADT / PDT / MPDT", lambda m: " / ".join(
            _fmt(m["admissible_by_class"][c]) for c in ("dt", "adt", "pdt", "mpdt"))),
    ]
    names = list(metrics)
    lines.append("## Metrics\n")
    lines.append("| | " + " | ".join(LABELS.get(n, n) for n in names) + " |")
    lines.append("|---|" + "---|" * len(names))
    for label, fn in rows:
        lines.append(f"| {label} | " + " | ".join(fn(metrics[n]) for n in names) + " |")
    lines.append("")
    lines.append("Definitions: rise time 10-90 % and settling time (2 % band of the step size) are measured "
                 "from each operator step against the commanded value and the worst step is shown; ISE is the "
                 "integral of the squared error against the prefiltered reference the law tracks. DT and ADT use "
                 "tau = tau_a = the largest tau_i and N0 = 1 (the paper's remark); designs without dwell data "
                 "(arbitrary, LPV) are checked against the paper's PDT tau for comparison only.\n")
    lines.append("## Does the paper's ordering hold?\n")
    holds, text = ordering_verdict(metrics)
    if holds is None:
        lines.append(text + ".\n")
    else:
        lines.append(f"The paper (Section 4) reports MPDT faster than PDT, and PDT faster than arbitrary switching "
                     f"and the single LPV controller. Here: {text}. The ordering "
                     f"**{'holds' if holds else 'does not hold'}** in this run.\n")
        if not holds:
            lines.append(_why_not(metrics, results))
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report


def _why_not(metrics: dict[str, dict[str, Any]], results: Sequence[SimResult]) -> str:
    """Reasons read off the numbers when the ordering fails (no tuning towards it)."""
    from hsv.metrics import step_metrics

    names = list(metrics)
    parts = ["Why not, from the numbers above:"]
    g0 = {m: metrics[m]["gamma0"] for m in names}
    spread = 100 * (max(g0.values()) / min(g0.values()) - 1)
    parts.append("- certified gamma0: " + ", ".join(f"{m} {g0[m]:.4g}" for m in names) + f" (spread {spread:.2g} %).")
    switched = [m for m in ("pdt", "mpdt") if m in g0]
    common = [m for m in ("arbitrary", "lpv") if m in g0]
    scheduled = [m for m in names if (metrics[m].get("gain_levels") or 1) > 1]
    if scheduled:
        parts.append("  The sector-certified designs (docs/synthesis.md section 8) fly gains certified by one common "
                     "quadratic function per level: the only structure that certifies the required box (mode-wise "
                     "P_i with the growth mu^Qbar = 1.65^4 certify a fraction of it), so PDT, MPDT and arbitrary "
                     "switching fly the same gains and respond alike; the class changes the supervisor, beta and "
                     "gamma = beta gamma0 (" + ", ".join(f"{m} beta {metrics[m]['beta']:.3g}" for m in names)
                     + "), which orders them the other way round: the growth across switches that makes (M)PDT's "
                     "bound, not its response, worse.")
    elif switched and common and min(g0[m] for m in common) < min(g0[m] for m in switched):
        parts.append("  One Lyapunov matrix gives the lower gamma0 here. Under the saturation budget "
                     "(docs/synthesis.md section 9) the certified box must sit at 1/mu^Qbar of the invariant level "
                     "of PDT/MPDT (the growth of V across switches, 1.65^4 = 7.4), which a common X does not pay; "
                     "the per-mode X_i buy little because the three modes' polytopes differ little.")
    elif spread < 2:
        parts.append("  Every optimum sits at the same floor (with the paper formulation: about 1, which perfect "
                     "tracking imposes), so the richer Lyapunov class of PDT/MPDT has nothing left to buy over one "
                     "common X: the designs come out with loops of the same bandwidth.")
    for key, label in (("velocity_ft2_per_s", "V"), ("altitude_ft2_s", "H")):
        vals = {m: metrics[m]["ise"][key] for m in names}
        parts.append(f"- ISE of {label} against the prefiltered reference differs by "
                     f"{100 * (max(vals.values()) / min(vals.values()) - 1):.2g} % between the best and the worst "
                     f"method ({min(vals, key=lambda m: vals[m])} best, {max(vals, key=lambda m: vals[m])} worst).")
    r0 = results[0]
    ref_v = step_metrics(r0.t_s, r0.reference_velocity_ftps, r0.commanded_velocity_ftps)
    ref_h = step_metrics(r0.t_s, r0.reference_altitude_ft, r0.commanded_altitude_ft)
    dev = [abs(metrics[m]["rise_time_s"][key] - ref.rise_time_s) for m in names
           for key, ref in (("velocity_ftps", ref_v), ("altitude_ft", ref_h))
           if metrics[m]["rise_time_s"][key] is not None and ref.rise_time_s is not None]
    parts.append(f"- the shared reference prefilter alone has a worst-step rise time of {_fmt(ref_v.rise_time_s)} s "
                 f"(V) and {_fmt(ref_h.rise_time_s)} s (H); the vehicles' rise times differ from it by at most "
                 f"{_fmt(max(dev) if dev else None)} s, so rise and settling times measure the prefilter, not the "
                 "method.")
    sw = {m: metrics[m]["switch_times_s"] for m in names}
    same = len({tuple(round(t, 1) for t in v) for m, v in sw.items() if m in ("pdt", "mpdt")}) == 1
    parts.append("- switching: " + "; ".join(
        f"{m} " + (("at " + ", ".join(f"{t:.1f}" for t in sw[m]) + " s") if sw[m] else "never") for m in names)
                 + (". PDT and MPDT realise the same switching signal: with tau_i of 222-400 s and a flight of a few "
                    "minutes both switch inside one T-portion, so MPDT's shorter tau_i never comes into play."
                    if same else "."))
    return "\n".join(parts) + "\n"
