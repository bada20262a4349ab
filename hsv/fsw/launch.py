"""``hsv fc --impl c``: the C flight controller (``build/fsw/hsv-fc``) behind the ``hsv fc`` command line.

The same flags, ports, environment variables and keys as the Python controller: the options are
checked here as :func:`hsv.service.cmd_fc` checks them (a bad one is exit status 2 before anything
starts), the artifact is loaded and refused the same way, its start-up tables are exported to a
temporary file (:func:`hsv.fsw.export.export_tables` with the command's control period), the C code
is built when the executable is missing or older than its sources (:func:`hsv.fsw.build.stale`),
and this process becomes ``hsv-fc`` (``os.execv``: same pid, so signals, stdout and the exit status
are the C process's) with every option given explicitly; the C process reads the tables and deletes
the temporary file (``--unlink-tables``). The C controller has no zenoh: the ``--zenoh-*`` options
are accepted and ignored with one line on stderr (its telemetry reaches zenoh through
``hsv gs relay``, from ``HSV_TELEMETRY`` on the ground-station port).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from interfaces.errors import UsageError

IMPLS = ("python", "c")
"""The flight-controller implementations ``hsv fc --impl`` (and ``$HSV_FC_IMPL``) selects."""


def _key_path(cli_value: str | None, env_name: str) -> Path | None:
    """The key file of ``--signing-key`` / ``--plant-signing-key`` or its environment variable, checked as
    :func:`interfaces.signing_keys.load_key` checks it (a bad file is a usage error naming it)."""
    from interfaces.signing_keys import KeyFileError, load_key

    path = Path(cli_value) if cli_value else (Path(os.environ[env_name]) if os.environ.get(env_name) else None)
    if path is None:
        return None
    try:
        load_key(path)
    except KeyFileError as exc:
        raise UsageError(str(exc)) from exc
    return path.resolve()


def check_options(args: argparse.Namespace) -> None:
    """The option checks of ``hsv fc`` for both implementations (:func:`hsv.service.cmd_fc` calls it too)."""
    if args.keep_cpu_awake and args.cpu is None:
        raise UsageError("--keep-cpu-awake needs --cpu (the CPU to keep awake)")
    if args.state_timeout_periods < 1:
        raise UsageError(f"--state-timeout-periods must be at least 1, got {args.state_timeout_periods}")
    if args.baud <= 0:
        raise UsageError(f"--baud must be positive, got {args.baud}")
    for flag, value, low, high in (("--start-lat", args.start_lat, -90.0, 90.0),
                                   ("--start-lon", args.start_lon, -180.0, 180.0),
                                   ("--start-heading", args.start_heading, 0.0, 360.0)):
        if not low <= value <= high:
            raise UsageError(f"{flag} must be in [{low:g}, {high:g}] deg, got {value}")
    for name in ("lockstep_state_timeout", "gcs_timeout", "plant_timeout"):
        if not getattr(args, name) > 0:
            raise UsageError(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    if not (args.spin_us >= 0 and args.spin_us < 1e6):
        raise UsageError(f"--spin-us must be in [0, 1e6), got {args.spin_us}")


def ensure_built() -> Path:
    """The C flight controller's executable, built first when it is missing or older than its sources."""
    from hsv.fsw.build import EXECUTABLE, BuildError, build, build_lock, stale

    with build_lock():
        if stale(EXECUTABLE):
            try:
                res = build()
            except BuildError as exc:
                raise UsageError(f"--impl c: the C flight controller {EXECUTABLE} is missing or out of date and "
                                 f"cannot be built: {exc}") from exc
            if res.executable is None or not res.executable.exists():
                raise UsageError(f"--impl c: the build did not produce {EXECUTABLE}")
    return EXECUTABLE


def c_argv(args: argparse.Namespace, executable: Path, tables: Path) -> list[str]:
    """The ``hsv-fc`` command line of the parsed ``hsv fc`` options (every option explicit)."""
    from interfaces.signing_keys import PLANT_SIGNING_KEY_ENV, SIGNING_KEY_ENV

    argv = [str(executable), "--tables", str(tables), "--unlink-tables",
            "--plant-host", args.plant_host, "--plant-port", str(args.plant_port),
            "--gs-host", args.gs_host, "--gs-port", str(args.gs_port),
            "--connect-timeout", repr(float(args.connect_timeout)), "--plant-timeout", repr(float(args.plant_timeout)),
            "--gcs-timeout", repr(float(args.gcs_timeout)),
            "--lockstep-state-timeout", repr(float(args.lockstep_state_timeout)),
            "--state-timeout-periods", str(args.state_timeout_periods),
            "--rt-priority", str(args.rt_priority), "--spin-us", repr(float(args.spin_us)),
            "--start-lat", repr(float(args.start_lat)), "--start-lon", repr(float(args.start_lon)),
            "--start-heading", repr(float(args.start_heading))]
    if args.plant_serial:
        argv += ["--plant-serial", args.plant_serial, "--baud", str(args.baud)]
    if args.cpu is not None:
        argv += ["--cpu", str(args.cpu)]
    if args.keep_cpu_awake:
        argv.append("--keep-cpu-awake")
    key = _key_path(args.signing_key, SIGNING_KEY_ENV)
    if key is not None:
        argv += ["--signing-key", str(key)]
    plant_key = _key_path(args.plant_signing_key, PLANT_SIGNING_KEY_ENV)
    if plant_key is not None:
        argv += ["--plant-signing-key", str(plant_key)]
    if args.log:
        argv += ["--log", args.log]
    if args.summary:
        argv += ["--summary", args.summary]
    return argv


def run_c(args: argparse.Namespace) -> int:
    """``hsv fc --impl c`` (module docstring); returns only when something is refused (exit status 2)."""
    from flight_controller.controller import ControllerConfig
    from hsv.fsw.export import export_tables
    from interfaces.artifact import ArtifactError, load_artifact

    check_options(args)
    try:
        artifact = load_artifact(args.artifact)
    except (ArtifactError, OSError) as exc:
        raise UsageError(str(exc)) from exc
    try:
        config = ControllerConfig(control_period_s=args.control_period)
    except ValueError as exc:
        raise UsageError(f"--control-period: {exc}") from exc
    executable = ensure_built()
    fd, name = tempfile.mkstemp(prefix="hsv-fc-", suffix=".tables")
    os.close(fd)
    tables = Path(name)
    try:
        export_tables(artifact, tables, config)
        argv = c_argv(args, executable, tables)
    except BaseException:
        tables.unlink(missing_ok=True)
        raise
    if args.zenoh_mode != "off":
        print(f"hsv fc: the C flight controller has no zenoh: --zenoh-mode {args.zenoh_mode} and the zenoh endpoints "
              "are ignored (its telemetry reaches zenoh through hsv gs relay, from HSV_TELEMETRY)", file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        os.execv(str(executable), argv)
    except OSError as exc:
        tables.unlink(missing_ok=True)
        raise UsageError(f"--impl c: cannot start {executable}: {exc}") from exc
    return 2  # not reached: execv replaced this process
