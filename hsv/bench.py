"""``hsv bench NAME [ARGS...]``: run one of the repository's benchmarks (``bench/bench_NAME.py``).

Each benchmark prints one JSON object with its baseline measured in the same run
(see ``bench/README.md``). They live in the repository, not in the installed package,
so this command works from a checkout (an editable install).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

BENCHMARKS: dict[str, str] = {
    "model": "bench_model.py",
    "synthesis": "bench_synthesis.py",
    "closed-loop": "bench_closed_loop.py",
    "campaign": "bench_campaign.py",
    "service": "bench_service.py",
    "soak": "bench_soak.py",
    "serial": "bench_serial.py",
    "fsw": "bench_fsw.py",
    "one-model": "bench_one_model.py",
}


def _bench_dir() -> Path:
    return Path(__file__).resolve().parent.parent / "bench"


def _run(args: argparse.Namespace) -> int:
    from interfaces.errors import UsageError

    script = _bench_dir() / BENCHMARKS[args.name]
    if not script.is_file():
        raise UsageError(f"{script}: benchmark not found (run hsv bench from a checkout of the repository)")
    env = dict(os.environ)
    root = str(script.parent.parent)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.call([sys.executable, str(script), *args.bench_args], cwd=root, env=env)


def register(sub: Any) -> None:
    """Add ``hsv bench``."""
    parser: argparse.ArgumentParser = sub.add_parser(
        "bench", help="run a benchmark (prints JSON with its same-run baseline)",
        description="Run bench/bench_NAME.py; arguments after NAME go to the benchmark (try NAME --help).",
    )
    parser.add_argument("name", choices=sorted(BENCHMARKS), help="which benchmark")
    parser.add_argument("bench_args", nargs=argparse.REMAINDER, help="arguments for the benchmark")
    parser.set_defaults(handler=_run)
