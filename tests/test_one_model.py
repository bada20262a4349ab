"""One vehicle model for every runner (issue 23): an edit to plant_sim.equations reaches them all, caches included.

The test copies the packages to a temporary tree, flies the runners there once (which compiles
and caches the plant's kernels in that tree), edits one line of :func:`plant_sim.equations.stage`
(H' gains 1 ft/s), and flies them again in a new process: the interpreted scalar model, the
compiled plant stepper, the batched RK4, the complex-step derivatives and the campaign kernel
must all see the edit, although the files that hold the compiled runners did not change (numba's
own cache stamp would have served their stale machine code).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from design.trim import trim
from plant_sim import jit
from plant_sim.params import default_vehicle

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("interfaces", "plant_sim", "design", "flight_controller", "ground_station", "hsv")
EDIT = ("        v * sg + w1,\n", "        v * sg + w1 + 1.0,\n")
"""The edit: H' = V sin(gamma) + w1 becomes V sin(gamma) + w1 + 1 ft/s."""
DT_S = 1e-3
FLIGHT_S = 0.2

RUNNERS = r'''
import json, sys
import numpy as np
from plant_sim.compiled import BatchRK4
from plant_sim.model import ScalarModel, derivatives_batch
from plant_sim.params import default_vehicle
from plant_sim.stepper import PlantStepper

p = default_vehicle()
x0, (phi, de) = json.loads(sys.argv[1])  # the unedited model's trim (the edited one has none: H' = 1)
out = {}
out["scalar"] = ScalarModel(p).rk4_step(x0, phi, de, 0.0, 0.0, DT_S)[0]
st = PlantStepper(p, dt_s=DT_S, x0=x0)
out["stepper"] = st.advance(phi, de, 1)[0]
out["batch"] = float(BatchRK4(p).step(np.array(x0)[:, None], np.array([phi, de]), DT_S)[0, 0])
out["complex_step"] = float(derivatives_batch(p, np.array(x0, complex)[:, None] + 0j, np.array([phi, de]))[0, 0].real)
if len(sys.argv) > 2:
    from hsv.campaign import engine
    from hsv.campaign.dispersions import load_dispersions
    from hsv.campaign.engine import CampaignSpec, fly_runs
    engine.initial_state = lambda scenario, vehicle: x0
    from hsv.scenario import load_scenario
    from interfaces.artifact import load_artifact
    spec = CampaignSpec(load_scenario("paper").with_duration(FLIGHT_S), load_artifact(sys.argv[2]),
                        load_dispersions("none"), "none", 0)
    out["kernel"] = float(fly_runs(spec, [0]).final_state[0, 0])
print(json.dumps(out))
'''.replace("DT_S", repr(DT_S)).replace("FLIGHT_S", repr(FLIGHT_S))


def _fly(tree: Path, *args: str) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    env.pop("NUMBA_CACHE_DIR", None)  # the caches live in the copied tree's __pycache__
    done = subprocess.run([sys.executable, "-c", RUNNERS, *args], cwd=tree, env=env, capture_output=True, text=True,
                          timeout=1500)
    assert done.returncode == 0, done.stderr[-3000:]
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def test_every_compiled_function_is_stamped_with_every_source() -> None:
    digest = jit.sources_digest()
    assert len(digest) == 64
    # every listed module exists (a missing one would silently drop out of the stamp)
    import importlib.util
    for name in jit.JIT_SOURCES:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None and Path(spec.origin).is_file(), name


def test_elementary_functions_follow_the_argument_type() -> None:
    assert jit.exp(1.0) == np.exp(1.0) and isinstance(jit.exp(1.0), float)
    assert isinstance(jit.sin(1.0 + 1e-30j), complex)
    assert jit.sin(0.3 + 1e-30j).imag == pytest.approx(1e-30 * np.cos(0.3), rel=1e-15)


def test_an_edit_to_the_one_model_reaches_every_runner(tmp_path: Path, gains_artifacts: dict[str, Path],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    tree = tmp_path / "tree"
    for pkg in PACKAGES:
        shutil.copytree(ROOT / pkg, tree / pkg, ignore=shutil.ignore_patterns("__pycache__", "fsw"))
    tp = trim(default_vehicle(), 9000.0, 87500.0)
    start = json.dumps([tp.state.tolist(), tp.input.tolist()])
    before = _fly(tree, start)  # compiles and caches the plant's kernels in the copy
    assert any((tree / "plant_sim" / "__pycache__").glob("compiled.rk4_held-*.nbi"))
    source = tree / "plant_sim" / "equations.py"
    text = source.read_text()
    assert text.count(EDIT[0]) == 1
    source.write_text(text.replace(*EDIT))
    after = _fly(tree, start, str(gains_artifacts["pdt"]))
    # this process (the unedited tree) gives the kernel's baseline
    from hsv.campaign import engine
    from hsv.campaign.dispersions import load_dispersions
    from hsv.campaign.engine import CampaignSpec, fly_runs
    from hsv.scenario import load_scenario
    from interfaces.artifact import load_artifact
    monkeypatch.setattr(engine, "initial_state", lambda scenario, vehicle: tp.state.tolist())
    spec = CampaignSpec(load_scenario("paper").with_duration(FLIGHT_S), load_artifact(gains_artifacts["pdt"]),
                        load_dispersions("none"), "none", 0)
    before["kernel"] = float(fly_runs(spec, [0]).final_state[0, 0])
    # one RK4 step of a constant 1 ft/s more climb is exactly dt more altitude (to the round-off of 87,500 ft)
    for name in ("scalar", "stepper", "batch"):
        assert after[name] - before[name] == pytest.approx(DT_S, abs=1e-9), name
    assert after["complex_step"] - before["complex_step"] == pytest.approx(1.0, abs=1e-9)
    # the closed loop over the flight: 1 ft/s more climb for FLIGHT_S, the law's reaction within 1 %
    assert after["kernel"] - before["kernel"] == pytest.approx(FLIGHT_S, rel=1e-2)
