"""Every command the issues name exists under that name, and hsv bench finds its scripts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hsv.bench import BENCHMARKS
from hsv.cli import build_parser

NAMED = [
    ["design", "trim"], ["design", "linearize"], ["design", "lpv"], ["design", "polytopes"],
    ["design", "poles"], ["design", "validate"], ["design", "synthesize"], ["design", "table2"],
    ["sim"], ["up"], ["view"], ["plant"], ["fc"], ["gs", "set-ref"], ["gs", "status"], ["gs", "watch"],
    ["keygen"], ["bench"], ["fsw", "export"], ["fsw", "build"], ["fsw", "compare"],
]


@pytest.mark.parametrize("path", NAMED, ids=lambda p: " ".join(p))
def test_named_command_parses_help(path: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([*path, "--help"])
    assert exc.value.code == 0
    assert "usage: hsv " + " ".join(path) in capsys.readouterr().out


def test_unknown_command_is_a_usage_error() -> None:
    proc = subprocess.run([sys.executable, "-m", "hsv", "no-such-command"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr


def test_every_benchmark_script_exists() -> None:
    bench = Path(__file__).resolve().parent.parent / "bench"
    for script in BENCHMARKS.values():
        assert (bench / script).is_file(), script
    listed = {p.name for p in bench.glob("bench_*.py")}
    assert listed == set(BENCHMARKS.values())
