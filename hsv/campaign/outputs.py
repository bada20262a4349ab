"""What a campaign writes: ``summary.json``, ``runs.parquet``, ``report.md``, figures and replayable cases.

``envelopes.npz`` keeps every run's tracking errors every second (``<method>_runs``,
``<method>_error_velocity_ftps``, ``<method>_error_altitude_ft``: runs x samples, NaN after a
departure) for plots of one's own.

Success of a run: it does not depart, it tracks (final errors against the operator's last
reference within 1 ft/s and 10 ft, as ``hsv sim``) and its realised switching is admissible
for the design's class (checked by :func:`flight_controller.switching.check_all`, not taken
from the supervisor). Success rates carry 95 % Wilson score intervals
(``scipy.stats.binomtest(...).proportion_ci(method="wilson")``).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hsv.campaign.engine import (
    DEPART_ALPHA_DEG,
    ENVELOPE_PERIOD_S,
    TOLERANCE_ALTITUDE_FT,
    TOLERANCE_VELOCITY_FTPS,
    CampaignSpec,
    ChunkResult,
)
from hsv.campaign.execute import CampaignRun
from hsv.metrics import json_default
from hsv.scenario import scenario_to_dict
from interfaces.arrays import FloatArray
from interfaces.state import STATE_NAMES

CASE_KIND = "hsv-campaign-case"
SUCCESS_RULE = (f"no departure (|alpha - alpha_trim(reference)| <= {DEPART_ALPHA_DEG} deg, finite state), final "
                f"|V - V_c| < {TOLERANCE_VELOCITY_FTPS} ft/s and |H - H_c| < {TOLERANCE_ALTITUDE_FT} ft against "
                "the last operator reference, and the realised switching admissible for the design's class")


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (NaN for no runs)."""
    if n == 0:
        return math.nan, math.nan
    from scipy.stats import binomtest

    ci = binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


def _worst(a: FloatArray) -> float | None:
    """Largest |value| over the runs that have one (None when none has)."""
    finite = np.abs(a[np.isfinite(a)])
    return float(finite.max()) if finite.size else None


def method_summary(res: ChunkResult) -> dict[str, Any]:
    """The ``--json`` object of one design."""
    n = int(res.runs.size)
    ok = int(res.success.sum())
    lo, hi = wilson_interval(ok, n)
    return {
        "runs": n,
        "success_rate": ok / n if n else math.nan,
        "success_ci95": [lo, hi],
        "departures": int(res.departed.sum()),
        "clipped_runs": int((res.clipped_steps > 0).sum()),
        "inadmissible_runs": int((~res.admissible).sum()),
        "not_tracking_runs": int((~res.tracks).sum()),
        "worst_final_error_velocity_ftps": _worst(res.final_error_velocity_ftps),
        "worst_final_error_altitude_ft": _worst(res.final_error_altitude_ft),
        "worst_max_error_velocity_ftps": _worst(res.max_error_velocity_ftps),
        "worst_max_error_altitude_ft": _worst(res.max_error_altitude_ft),
        "earliest_departure_s": _worst(res.depart_time_s),
    }


def artifact_sha256(path: Path) -> str:
    """SHA-256 of an artifact file's bytes (a case refuses another artifact)."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def case_document(spec: CampaignSpec, artifact_path: Path, res: ChunkResult, row: int, reason: str) -> dict[str, Any]:
    """A replayable case: everything ``hsv sim --case`` needs to fly run ``res.runs[row]`` again."""
    names = spec.dispersions.draw_names
    return {
        "kind": CASE_KIND, "version": 1, "reason": reason,
        "run": int(res.runs[row]), "seed": spec.seed, "method": spec.method, "turbulence": spec.turbulence,
        "artifact": {"path": str(artifact_path.resolve()), "sha256": artifact_sha256(artifact_path)},
        "scenario": scenario_to_dict(spec.scenario),
        "dispersions": spec.dispersions.to_json(),
        "draws": {k: float(res.draws[row, i]) for i, k in enumerate(names)},
        "outcome": run_outcome(res, row),
    }


def run_outcome(res: ChunkResult, row: int) -> dict[str, Any]:
    """One run's outcome (a case's and ``hsv sim --case``'s), the final state exact (``float.hex``)."""
    def num(v: float) -> float | None:
        return None if not math.isfinite(v) else float(v)

    return {
        "success": bool(res.success[row]), "tracks": bool(res.tracks[row]), "departed": bool(res.departed[row]),
        "depart_time_s": num(float(res.depart_time_s[row])), "clipped_steps": int(res.clipped_steps[row]),
        "switches": int(res.switches[row]), "admissible": bool(res.admissible[row]),
        "max_error_altitude_ft": num(float(res.max_error_altitude_ft[row])),
        "max_error_velocity_ftps": num(float(res.max_error_velocity_ftps[row])),
        "final_error_altitude_ft": num(float(res.final_error_altitude_ft[row])),
        "final_error_velocity_ftps": num(float(res.final_error_velocity_ftps[row])),
        "final_state": dict(zip(STATE_NAMES, map(float, res.final_state[row]), strict=True)),
        "final_state_hex": [float(v).hex() for v in res.final_state[row]],
    }


def write_runs_parquet(path: Path, specs: Mapping[str, CampaignSpec], results: Mapping[str, ChunkResult]) -> Path:
    """``runs.parquet``: one row per (design, run) with its draws and outcome."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = []
    for method, res in results.items():
        names = specs[method].dispersions.draw_names
        cols: dict[str, Any] = {"method": [method] * res.runs.size, "run": res.runs}
        for i, k in enumerate(names):
            cols[k] = res.draws[:, i]
        cols.update({
            "success": res.success, "tracks": res.tracks, "departed": res.departed,
            "depart_time_s": res.depart_time_s, "clipped_steps": res.clipped_steps, "switches": res.switches,
            "admissible": res.admissible, "max_error_altitude_ft": res.max_error_altitude_ft,
            "max_error_velocity_ftps": res.max_error_velocity_ftps,
            "final_error_altitude_ft": res.final_error_altitude_ft,
            "final_error_velocity_ftps": res.final_error_velocity_ftps,
        })
        for i, name in enumerate(STATE_NAMES):
            cols[f"final_{name}"] = res.final_state[:, i]
        tables.append(pa.table(cols))
    pq.write_table(pa.concat_tables(tables, promote_options="default"), path)
    return path


def closeness_to_failure(res: ChunkResult) -> FloatArray:
    """How close each run came to failing: max(|V - V_c| / 1 ft/s, |H - H_c| / 10 ft) at the end (1 = the
    tolerance; a departed run counts as infinitely far gone)."""
    with np.errstate(invalid="ignore"):
        score = np.maximum(np.abs(res.final_error_velocity_ftps) / TOLERANCE_VELOCITY_FTPS,
                           np.abs(res.final_error_altitude_ft) / TOLERANCE_ALTITUDE_FT)
    out: FloatArray = np.where(res.departed, np.inf, score)
    return out


INFLUENCE_SCORE = "closeness to failure, max(|V - V_c| / 1 ft/s, |H - H_c| / 10 ft) at the end"


def influential_draws(res: ChunkResult, names: tuple[str, ...]) -> list[tuple[str, float]]:
    """Draws ranked by |Spearman rho| with failure, or, when every run succeeds (or every run fails), with
    :func:`closeness_to_failure`."""
    from scipy.stats import spearmanr

    fail = (~res.success).astype(float)
    score = fail if 0 < fail.sum() < fail.size else np.nan_to_num(closeness_to_failure(res), posinf=1e9)
    out = []
    for i, k in enumerate(names):
        col = res.draws[:, i]
        if np.ptp(col) == 0 or np.ptp(score) == 0:
            continue
        rho = float(spearmanr(col, score).statistic)
        out.append((k, abs(rho) if math.isfinite(rho) else 0.0))
    return sorted(out, key=lambda kv: -kv[1])


def plot_figures(out: Path, draw_names: Mapping[str, tuple[str, ...]], results: Mapping[str, ChunkResult]) -> list[str]:
    """success_rate.png, error_envelopes.png and dispersion_scatter.png; returns their names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(results)
    colours = dict(zip(("pdt", "mpdt", "arbitrary", "lpv"), ("tab:blue", "tab:orange", "tab:green", "tab:red"),
                       strict=True))
    names: list[str] = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, m in enumerate(methods):
        s = method_summary(results[m])
        rate, (lo, hi) = s["success_rate"], s["success_ci95"]
        ax.bar(i, 100 * rate, color=colours.get(m, "grey"), alpha=0.8)
        ax.errorbar(i, 100 * rate, yerr=[[100 * (rate - lo)], [100 * (hi - rate)]], color="k", capsize=6)
        ax.text(i, 100 * lo - 0.3, f"{100 * rate:.2f} %\n[{100 * lo:.2f}, {100 * hi:.2f}]", ha="center", va="top",
                fontsize=8)
    lows = [method_summary(results[m])["success_ci95"][0] for m in methods]
    ax.set_ylim(max(0.0, 100 * min(lows) - 3.0), 100.5)
    ax.set_xticks(range(len(methods)), methods)
    ax.set_ylabel("success rate, % (95 % Wilson interval)")
    ax.set_title(f"{results[methods[0]].runs.size} runs per design")
    fig.tight_layout()
    fig.savefig(out / "success_rate.png", dpi=120)
    plt.close(fig)
    names.append("success_rate.png")

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for m in methods:
        env = results[m].envelope.astype(float)
        t = np.arange(env.shape[1]) * ENVELOPE_PERIOD_S
        for ax, ch, label in ((axes[0], 0, "V - V_r, ft/s"), (axes[1], 1, "H - H_r, ft")):
            data = env[:, :, ch]
            if np.all(np.isnan(data)):
                continue
            q = np.nanquantile(data, [0.01, 0.5, 0.99], axis=0)
            ax.fill_between(t, q[0], q[2], color=colours.get(m, "grey"), alpha=0.2, lw=0)
            ax.plot(t, q[1], color=colours.get(m, "grey"), lw=1.2, label=f"{m} median (band 1-99 %)")
            ax.set_ylabel(label)
    axes[0].legend(fontsize=8, ncol=2)
    axes[1].set_xlabel("t, s")
    fig.suptitle("tracking-error envelopes against the prefiltered reference")
    fig.tight_layout()
    fig.savefig(out / "error_envelopes.png", dpi=120)
    plt.close(fig)
    names.append("error_envelopes.png")

    fig, axes_s = plt.subplots(1, len(methods), figsize=(4.2 * len(methods), 3.8), squeeze=False)
    for ax, m in zip(axes_s[0], methods, strict=True):
        res = results[m]
        names_m = draw_names[m]
        ranked = influential_draws(res, names_m)
        if len(ranked) < 2:
            ax.set_title(f"{m}: fewer than two dispersed draws")
            continue
        (ka, ra), (kb, rb) = ranked[0], ranked[1]
        ia, ib = names_m.index(ka), names_m.index(kb)
        ok = res.success
        ax.scatter(res.draws[ok, ia], res.draws[ok, ib], s=4, c="tab:blue", alpha=0.5, label=f"success ({ok.sum()})")
        ax.scatter(res.draws[~ok, ia], res.draws[~ok, ib], s=14, c="tab:red", marker="x",
                   label=f"failure ({(~ok).sum()})")
        ax.set_xlabel(f"{ka} (|rho| {ra:.2f})")
        ax.set_ylabel(f"{kb} (|rho| {rb:.2f})")
        ax.set_title(m)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "dispersion_scatter.png", dpi=120)
    plt.close(fig)
    names.append("dispersion_scatter.png")
    return names


def write_report(out: Path, doc: dict[str, Any], draw_names: Mapping[str, tuple[str, ...]],
                 results: Mapping[str, ChunkResult], figures: list[str], cases: Mapping[str, list[str]]) -> Path:
    """``report.md``: the designs side by side, the rule, the figures, the failed runs."""
    disp = doc["dispersions"]
    lines = [
        f"# Campaign: {doc['scenario']}, {doc['runs']} runs per design",
        "",
        f"Seed {doc['seed']}; turbulence `{doc['turbulence']['level']}` ({doc['turbulence']['sigma_ftps']} ft/s); "
        f"dispersions `{disp['name']}` ({doc.get('dispersions_source', '')}); executor {doc['executor']}; "
        f"{doc['wall_s']:.1f} s ({doc['runs_per_s']:.2f} runs/s)" + (" -- **interrupted**" if doc["interrupted"]
                                                                     else "") + ".",
        "",
        f"Success: {SUCCESS_RULE}.",
        "",
        "| design | runs | success | 95 % CI | departures | clipped runs | inadmissible | not tracking | "
        "worst final V error, ft/s | worst final H error, ft | worst max V error, ft/s | worst max H error, ft | "
        "wall, s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def f(v: float | None, fmt: str = ".3g") -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    for m, s in doc["methods"].items():
        lo, hi = s["success_ci95"]
        lines.append(
            f"| {m} | {s['runs']} | {100 * s['success_rate']:.2f} % | [{100 * lo:.2f}, {100 * hi:.2f}] % | "
            f"{s['departures']} | {s['clipped_runs']} | {s['inadmissible_runs']} | {s['not_tracking_runs']} | "
            f"{f(s['worst_final_error_velocity_ftps'])} | {f(s['worst_final_error_altitude_ft'])} | "
            f"{f(s['worst_max_error_velocity_ftps'])} | {f(s['worst_max_error_altitude_ft'])} | "
            f"{f(doc['method_wall_s'].get(m), '.1f')} |")
    lines += ["", *(f"![{n}]({n})" for n in figures), ""]
    for m, res in results.items():
        ranked = influential_draws(res, draw_names[m])[:3]
        if ranked:
            lines.append(f"- {m}: most influential draws (|Spearman rho| with "
                         f"{'failure' if (~res.success).any() and res.success.any() else INFLUENCE_SCORE}): "
                         + ", ".join(f"`{k}` {r:.2f}" for k, r in ranked))
    lines += ["", "## Cases", "",
              "Each file replays one run alone, bit for bit: `hsv sim --case FILE`.", ""]
    for m, files in cases.items():
        lines.append(f"- {m}: " + (", ".join(f"`{c}`" for c in files[:30]) if files else "none")
                     + (f" and {len(files) - 30} more" if len(files) > 30 else ""))
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_outputs(out: Path, run: CampaignRun, specs: Mapping[str, CampaignSpec], artifacts: Mapping[str, Path],
                  runs_requested: int, turbulence_sigma_ftps: float) -> dict[str, Any]:
    """Write everything into ``out``; return the summary document (``--json`` prints it)."""
    out.mkdir(parents=True, exist_ok=True)
    results = run.results
    total = sum(int(r.runs.size) for r in results.values())
    first = next(iter(specs.values()))
    doc: dict[str, Any] = {
        "runs": runs_requested,
        "methods": {m: method_summary(r) for m, r in results.items()},
        "wall_s": run.wall_s,
        "runs_per_s": total / run.wall_s if run.wall_s > 0 else math.nan,
        "executor": run.executor,
        "interrupted": run.interrupted,
        "runs_finished": total,
        "method_wall_s": run.method_wall_s,
        "scenario": first.scenario.name,
        "duration_s": first.scenario.duration_s,
        "seed": first.seed,
        "turbulence": {"level": first.turbulence, "sigma_ftps": turbulence_sigma_ftps},
        "dispersions": first.dispersions.to_json(),
        "dispersions_source": first.dispersions.source,
        "success_rule": SUCCESS_RULE,
        "artifacts": {m: str(p) for m, p in artifacts.items()},
        "out": str(out),
    }
    cases: dict[str, list[str]] = {}
    if results:
        write_runs_parquet(out / "runs.parquet", specs, results)
        arrays: dict[str, Any] = {"period_s": np.array(ENVELOPE_PERIOD_S)}
        for m, r in results.items():
            arrays.update({f"{m}_runs": r.runs, f"{m}_error_velocity_ftps": r.envelope[:, :, 0],
                           f"{m}_error_altitude_ft": r.envelope[:, :, 1]})
        np.savez_compressed(out / "envelopes.npz", **arrays)
        case_dir = out / "cases"
        case_dir.mkdir(exist_ok=True)
        for stale in case_dir.glob("*.json"):  # a previous campaign's cases in the same --out
            stale.unlink()
        for m, res in results.items():
            rows = [(int(j), "failed") for j in np.flatnonzero(~res.success)]
            worst = int(np.argmax(np.where(res.success, closeness_to_failure(res), -np.inf))) \
                if res.success.any() else None
            if worst is not None:
                rows.append((worst, "the successful run closest to failing"))
            names = []
            for j, reason in rows:
                name = f"{int(res.runs[j]):06d}-{m}.json"
                (case_dir / name).write_text(json.dumps(case_document(specs[m], artifacts[m], res, j, reason),
                                                        indent=1) + "\n")
                names.append(f"cases/{name}")
            cases[m] = names
        doc["cases"] = {m: len(c) for m, c in cases.items()}
        draw_names = {m: specs[m].dispersions.draw_names for m in results}
        figures = plot_figures(out, draw_names, results)
        write_report(out, doc, draw_names, results, figures, cases)
    (out / "summary.json").write_text(json.dumps(doc, indent=1, default=json_default) + "\n")
    return doc


def load_results(out: Path) -> tuple[dict[str, Any], dict[str, ChunkResult], dict[str, tuple[str, ...]]]:
    """A finished campaign read back from ``out``: its summary, every run's outcome, the draw names.

    Raises
    ------
    FileNotFoundError
        ``out`` holds no finished campaign (summary.json, runs.parquet, envelopes.npz).
    """
    import pyarrow.parquet as pq

    from hsv.campaign.dispersions import dispersions_from_dict

    doc = json.loads((out / "summary.json").read_text())
    table = pq.read_table(out / "runs.parquet").to_pydict()
    env = np.load(out / "envelopes.npz")
    names = dispersions_from_dict(doc["dispersions"], str(out / "summary.json")).draw_names
    method_col = np.asarray(table["method"])
    results: dict[str, ChunkResult] = {}
    for m in doc["methods"]:
        sel = method_col == m
        col = {k: np.asarray(v)[sel] for k, v in table.items()}
        results[m] = ChunkResult(
            runs=col["run"].astype(np.int64), draws=np.column_stack([col[k] for k in names]) if names
            else np.zeros((int(sel.sum()), 0)), departed=col["departed"].astype(bool),
            depart_time_s=col["depart_time_s"].astype(float), clipped_steps=col["clipped_steps"].astype(np.int64),
            switches=col["switches"].astype(np.int64), admissible=col["admissible"].astype(bool),
            max_error_altitude_ft=col["max_error_altitude_ft"].astype(float),
            max_error_velocity_ftps=col["max_error_velocity_ftps"].astype(float),
            final_error_altitude_ft=col["final_error_altitude_ft"].astype(float),
            final_error_velocity_ftps=col["final_error_velocity_ftps"].astype(float),
            final_state=np.column_stack([col[f"final_{n}"] for n in STATE_NAMES]),
            envelope=np.stack([env[f"{m}_error_velocity_ftps"], env[f"{m}_error_altitude_ft"]], axis=2),
        )
    return doc, results, {m: names for m in results}


def rerender(out: Path) -> Path:
    """Draw the figures and write report.md of a finished campaign again (after a change of the plots)."""
    doc, results, names = load_results(out)
    cases: dict[str, list[str]] = {m: sorted(f"cases/{p.name}" for p in (out / "cases").glob(f"*-{m}.json"))
                                   for m in results}
    figures = plot_figures(out, names, results)
    return write_report(out, doc, names, results, figures, cases)
