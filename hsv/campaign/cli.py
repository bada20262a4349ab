"""``hsv campaign`` (Monte Carlo campaigns) and the replay of one campaign run (``hsv sim --case``)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from hsv.metrics import json_default
from hsv.sim import METHODS
from interfaces.cli_text import add_command
from interfaces.errors import UsageError


def default_workers() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_campaign_command(args: Any) -> int:
    """Handler of ``hsv campaign``.

    Fly a scenario many times per design through Dryden turbulence, with the vehicle's coefficients,
    mass and inertia dispersed and the start and sensors perturbed, on worker processes here or on a
    Dask cluster; write summary.json, runs.parquet, report.md, figures and the failed runs' cases
    (docs/campaigns.md).
    """
    from hsv.campaign.dispersions import DispersionError, draw_run, load_dispersions
    from hsv.campaign.engine import CampaignSpec
    from hsv.campaign.execute import run_chunks
    from hsv.campaign.outputs import write_outputs
    from hsv.scenario import ScenarioError, load_scenario
    from hsv.sim import obtain_artifact
    from plant_sim.params import default_vehicle
    from plant_sim.turbulence import turbulence_params

    if args.report_from is not None:
        from hsv.campaign.outputs import rerender

        try:
            print(rerender(Path(args.report_from)))
        except (FileNotFoundError, KeyError, ValueError) as exc:
            raise UsageError(f"{args.report_from}: not a finished campaign ({exc})") from exc
        return 0
    if args.runs < 1:
        raise UsageError("--runs must be at least 1")
    workers = args.workers if args.workers is not None else default_workers()
    if workers < 1:
        raise UsageError("--workers must be at least 1")
    if args.chunk_size is not None and args.chunk_size < 1:
        raise UsageError("--chunk-size must be at least 1")
    try:
        scenario = load_scenario(args.scenario)
        dispersions = load_dispersions(args.dispersions)
    except (ScenarioError, DispersionError) as exc:
        raise UsageError(str(exc)) from exc
    if scenario.injections:
        raise UsageError(f"{args.scenario}: has [[injection]] entries; a campaign's compiled loop flies without "
                         "injections (hsv sim and hsv up fly them): remove them for a campaign")
    if args.duration is not None:
        if not args.duration > 0:
            raise UsageError("--duration must be positive")
        scenario = scenario.with_duration(args.duration)
    try:
        gust = turbulence_params(args.turbulence, scenario.initial_altitude_ft)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    methods = list(METHODS) if args.method == "all" else [args.method]
    if args.artifact and len(methods) > 1:
        raise UsageError("--artifact takes one method (not --method all)")
    vehicle = default_vehicle()
    try:  # every draw must be a physical vehicle before anything flies
        for r in range(args.runs):
            draw_run(dispersions, args.seed, r).vehicle(vehicle, dispersions, r)
    except DispersionError as exc:
        raise UsageError(str(exc)) from exc
    specs: dict[str, CampaignSpec] = {}
    paths: dict[str, Path] = {}
    for m in methods:
        art, path = obtain_artifact(m, artifact_path=args.artifact, artifacts_dir=Path(args.artifacts_dir))
        specs[art.method] = CampaignSpec(scenario, art, dispersions, args.turbulence, args.seed, vehicle)
        paths[art.method] = path
    _interrupt_on_signals()
    progress, bar = _progress(args, len(specs) * args.runs)
    try:
        run = run_chunks(list(specs.values()), args.runs, workers=workers, scheduler=args.scheduler,
                         chunk_size=args.chunk_size, progress=progress)
    except OSError as exc:
        raise UsageError(f"cannot reach the Dask scheduler {args.scheduler}: {exc}") from exc
    finally:
        if bar is not None:
            bar.close()
    out = Path(args.out)
    doc = write_outputs(out, run, specs, paths, args.runs, gust.sigma_u_ftps if gust is not None else 0.0)
    if args.json:
        print(json.dumps(doc, indent=1, default=json_default))
    else:
        for m, s in doc["methods"].items():
            lo, hi = s["success_ci95"]
            print(f"{m:9s} success {100 * s['success_rate']:6.2f} % [{100 * lo:.2f}, {100 * hi:.2f}] of {s['runs']}"
                  f"  departures {s['departures']}  clipped {s['clipped_runs']}  inadmissible "
                  f"{s['inadmissible_runs']}  wall {doc['method_wall_s'].get(m, float('nan')):.1f} s")
        print(f"{doc['runs_finished']} runs in {doc['wall_s']:.1f} s ({doc['runs_per_s']:.2f} runs/s, "
              f"{doc['executor']}); outputs in {out}")
    if run.interrupted:
        print(f"hsv campaign: interrupted; the {doc['runs_finished']} finished runs are in {out}", file=sys.stderr)
        return 130
    return 0


def _interrupt_on_signals() -> None:
    """Ctrl-C and SIGTERM stop the campaign like a KeyboardInterrupt (what finished is written), also when
    the shell started it in the background with SIGINT ignored."""
    import signal

    def interrupted(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)


def _progress(args: Any, total: int) -> tuple[Any, Any]:
    """A tqdm bar on stderr (None with --quiet) and its update callback."""
    if args.quiet:
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=total, unit="run", desc="campaign", file=sys.stderr, smoothing=0.05,
               mininterval=1.0 if sys.stderr.isatty() else 30.0)

    def update(method: str, n: int) -> None:
        bar.set_postfix_str(method, refresh=False)
        bar.update(n)

    return update, bar


def register(sub: Any) -> None:
    """Add ``hsv campaign`` to the top-level subparsers."""
    p = add_command(sub, "campaign", run_campaign_command,
                    help="Monte Carlo campaign: turbulence, model uncertainty and dispersions, many runs")
    p.add_argument("--scenario", default="paper", help="shipped scenario name or a TOML file (default: paper)")
    p.add_argument("--method", default="all", choices=[*METHODS, "all"], help="designs to fly (default: all)")
    p.add_argument("--runs", type=int, default=100, help="runs per design (default: 100)")
    p.add_argument("--dispersions", default="default",
                   help="shipped dispersion file name (default, none) or a TOML file (default: default)")
    p.add_argument("--turbulence", default="moderate",
                   help="none, light, moderate, severe or an intensity in ft/s (default: moderate)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed: run r is defined by (seed, r) (default: 0)")
    p.add_argument("--out", default="runs/campaign", help="output directory (default: runs/campaign)")
    p.add_argument("--scheduler", default=None, help="Dask scheduler address tcp://HOST:PORT (default: local)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: the CPUs)")
    p.add_argument("--chunk-size", type=int, default=None, help="runs per chunk (default: about 8 chunks a worker)")
    p.add_argument("--duration", type=float, default=None, help="cut the scenario to this duration, s")
    p.add_argument("--artifact", default=None, help="gains artifact to fly (one method)")
    p.add_argument("--artifacts-dir", default="artifacts",
                   help="where gains-<method>.json live (synthesised there when missing)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--report-from", metavar="DIR", default=None,
                   help="draw the figures and write report.md of the finished campaign in DIR again, fly nothing")
