"""``hsv bench one-model`` runs: the tree against itself (``--baseline-tree``) gives ratios near 1 and its JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_one_model_bench_against_its_own_tree() -> None:
    done = subprocess.run([sys.executable, "-m", "hsv", "bench", "one-model", "--quick", "--only", "model",
                           "--baseline-tree", str(ROOT)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout)
    assert out["baseline"]["tree"] == str(ROOT) and out["rounds"] == 2
    assert set(out["metrics"]) == {"scalar_rk4_steps_per_s", "scalar_derivatives_per_s", "linearize_per_s"}
    for name, m in out["metrics"].items():
        assert len(m["baseline_samples"]) == len(m["current_samples"]) == len(m["round_ratios"]) == 2, name
        assert all(r > 0 for r in m["baseline_samples"] + m["current_samples"]), name
        assert 0.5 < m["ratio"] < 2.0, (name, m)  # the same code on both sides: only the machine's noise
        assert m["within_5pct_or_faster"] == (m["ratio"] >= out["tolerance_ratio"])
    assert out["all_within_5pct_or_faster"] == all(m["within_5pct_or_faster"] for m in out["metrics"].values())
