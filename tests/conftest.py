"""Shared, session-scoped fixtures: the vehicle, its LPV fit and polytopes.

Append fixtures here; do not rewrite the ones others use.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from design.lpv import LPVModel, fit_lpv
from design.polytope import PartitionPolytope, build_polytopes
from interfaces.partitions import PartitionSet, load_partitions
from plant_sim.params import VehicleParams, default_vehicle

SESSION_MARK = "HSV_TEST_SESSION"
os.environ[SESSION_MARK] = uuid.uuid4().hex  # inherited by every process a test starts, and by theirs


def marked_processes() -> list[tuple[int, str]]:
    """(pid, command line) of the live processes that carry this session's mark in their environment."""
    mark = f"{SESSION_MARK}={os.environ[SESSION_MARK]}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if mark in (entry / "environ").read_bytes().split(b"\0"):
                cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
                if cmd:  # a zombie has no command line: it is gone, only not yet reaped
                    found.append((int(entry.name), cmd))
        except OSError:
            continue
    return found


@pytest.fixture(scope="session", autouse=True)
def no_process_left_behind() -> Iterator[None]:
    """The suite fails when a test leaves a process running (waits up to 15 s for stragglers to exit)."""
    yield
    deadline = time.monotonic() + 15.0
    left = marked_processes()
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = marked_processes()
    assert not left, f"processes left running by the tests: {left}"


@pytest.fixture(scope="session")
def vehicle() -> VehicleParams:
    """The shipped vehicle parameter set."""
    return default_vehicle()


@pytest.fixture(scope="session")
def lpv_model(vehicle: VehicleParams) -> LPVModel:
    """The default polynomial LPV fit (17 x 11 trim grid)."""
    return fit_lpv(vehicle)


@pytest.fixture(scope="session")
def partitions() -> PartitionSet:
    """The shipped partitions (three velocity bands)."""
    return load_partitions()


@pytest.fixture(scope="session")
def polytopes(lpv_model: LPVModel, partitions: PartitionSet) -> list[PartitionPolytope]:
    """One tensor-product polytope per partition."""
    return build_polytopes(lpv_model, partitions)


@pytest.fixture(scope="session")
def gains_artifacts(
    tmp_path_factory: pytest.TempPathFactory, vehicle: VehicleParams, lpv_model: LPVModel, partitions: PartitionSet,
) -> dict[str, Path]:
    """Certified gains artifacts of the four methods (pdt, mpdt, arbitrary, lpv), default settings.

    Synthesised once per run (about 16 s on 2 cores) into a temporary directory that the
    pytest-xdist workers of the run share (the first one synthesises under a lock, the others
    wait and read); maps the method name to the artifact path (load with
    ``interfaces.artifact.load_artifact``).
    """
    import fcntl

    from design.settings import SynthesisResult, default_settings
    from design.synthesis_pool import synthesize_methods
    from interfaces.artifact import save_artifact

    base = tmp_path_factory.getbasetemp()
    out = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "gains-shared"
    out.mkdir(exist_ok=True)
    methods = ("pdt", "mpdt", "arbitrary", "lpv")
    paths = {method: out / f"gains-{method}.json" for method in methods}
    with (out / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        missing = [m for m in methods if not paths[m].exists()]
        if missing:
            # the switched methods share their sector schedule; two workers design it (about 16 s)
            settings = [default_settings(m, 1 if m == "lpv" else partitions.n_modes) for m in missing]
            for method, res in zip(missing, synthesize_methods(vehicle=vehicle, partitions=partitions,
                                                               settings=settings, lpv=lpv_model, jobs=2),
                                   strict=True):
                assert isinstance(res, SynthesisResult), f"{method}: {res}"
                save_artifact(res.artifact, paths[method])
    return paths


@pytest.fixture(scope="session", params=["python", "c"])
def fc_impl(request: pytest.FixtureRequest) -> str:
    """The flight controller a process test runs (``hsv fc --impl``): ``python``, then ``c``.

    For ``c`` the C flight software (``build/fsw/hsv-fc``) is built here first when it is missing or
    older than its sources (under the build's lock, so pytest-xdist workers build it once); without a C
    compiler and make those runs skip and say so.
    """
    if request.param == "c":
        import shutil

        from hsv.fsw.build import compiler

        if compiler() is None or shutil.which("make") is None:
            pytest.skip("no C compiler (gcc, cc or $CC) and make here: the C flight controller cannot be built")
        from hsv.fsw.launch import ensure_built

        ensure_built()
    return str(request.param)


LONGEST_FILES = ("test_stock_gcs.py", "test_web_viewer.py", "test_three_hosts.py", "test_reliability.py",
                 "test_service.py", "test_interrupt.py", "test_compose.py", "test_one_model.py",
                 "test_three_hosts_credentials.py", "test_serial_link.py", "test_fsw_process.py", "test_relay.py")
"""The files with the most test time (``--durations``, 2026-12-21: 100-220 s each), started first so that the two
pytest-xdist workers (``--dist loadfile --no-loadscope-reorder``, scripts/test) end together instead of one
starting a long file as the other finishes."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The longest files first (:data:`LONGEST_FILES`), each file's tests and the other files in their order."""
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FILES)))
