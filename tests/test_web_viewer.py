"""The web viewer: loopback only unless asked, a taken port is a usage error, it serves after the flight, it
dies with its starter; ``hsv view`` serves a finished run; the finished recording is compacted."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import marked_processes
from test_service import HSV, Proc, free_port, service_artifact, write_scenario

__all__ = ["service_artifact"]


def _wait_until(cond: Callable[[], object], timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return False


def _tree(root: int) -> list[int]:
    """``root`` and its live descendants (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo.extend(children.get(pid, []))
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


def _listening(pids: list[int]) -> set[tuple[str, int]]:
    """(address, port) of the listening TCP sockets and bound UDP sockets of ``pids`` (from /proc)."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    found: set[tuple[str, int]] = set()
    for table, listen_state in (("tcp", "0A"), ("tcp6", "0A"), ("udp", "07"), ("udp6", "07")):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] != listen_state or cols[9] not in inodes:
                continue
            hex_addr, hex_port = cols[1].split(":")
            raw = bytes.fromhex(hex_addr)
            if len(raw) == 4:
                addr = ".".join(str(b) for b in raw[::-1])
            else:
                words = [raw[i:i + 4][::-1] for i in range(0, 16, 4)]
                addr = ":".join(b"".join(words)[i:i + 2].hex() for i in range(0, 16, 2))
            found.add((addr, int(hex_port, 16)))
    return found


def _is_loopback(addr: str) -> bool:
    import ipaddress

    return ipaddress.ip_address(addr).is_loopback


def _get(url: str) -> tuple[int, bytes]:
    with urllib.request.urlopen(url, timeout=10) as resp:
        return int(resp.status), resp.read()


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory, service_artifact: Path) -> Path:
    """The run directory of a 6 s lockstep flight paced at 2x (no viewer; the recording compacted: the bridge's
    0.5 s flushes made several chunks of each entity); ``hsv up``'s progress lines in its ``up.stderr``."""
    tmp = tmp_path_factory.mktemp("viewer")
    scenario = write_scenario(tmp / "s.toml", 6.0)
    done = subprocess.run([*HSV, "up", "--lockstep", "--speed-factor", "2", "--scenario", str(scenario),
                           "--artifact", str(service_artifact), "--viewer", "none", "--runs-dir", str(tmp / "runs"),
                           "--plant-port", str(free_port()),
                           "--gs-port", str(free_port()), "--zenoh-port", str(free_port())],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (run,) = (tmp / "runs").iterdir()
    (run / "up.stderr").write_text(done.stderr)
    return run


def test_hsv_up_compacts_the_finished_recording(finished_run: Path) -> None:
    """The bridge compacts the recording it closed and ``hsv up`` says how many chunks it had and has (the
    bridge's log too, with the bytes)."""
    import json
    import re

    from ground_station.viewer import recording_chunks

    found = re.search(r"recording compacted: (\d+) -> (\d+) chunks", (finished_run / "up.stderr").read_text())
    assert found is not None
    before, after = int(found[1]), int(found[2])
    assert after < before and recording_chunks(finished_run / "recording.rrd") == after
    assert not list(finished_run.glob("*.compacting"))
    line = next(x for x in (finished_run / "bridge.stderr.log").read_text().splitlines() if "recording compacted" in x)
    kept = json.loads(line.split("recording compacted: ", 1)[1])
    assert (kept["chunks_before"], kept["chunks_after"]) == (before, after)
    assert kept["bytes_after"] == (finished_run / "recording.rrd").stat().st_size


def test_hsv_view_web_serves_a_finished_run_on_loopback_and_stops_with_sigterm(finished_run: Path,
                                                                                tmp_path: Path) -> None:
    web, grpc = free_port(), free_port()
    view = Proc([*HSV, "view", str(finished_run), "--web", "--web-port", str(web), "--grpc-port", str(grpc),
                 "--json"], tmp_path / "view.log")
    try:
        ready = view.wait_event("ready", 60)
        assert ready["viewer_url"] == (f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}"
                                       "%2Fproxy")
        pids = _tree(view.p.pid)
        assert len(pids) == 2, pids  # hsv view and the rerun binary, no wrapper between them
        assert _listening(pids) == {("127.0.0.1", web), ("127.0.0.1", grpc)}
        status, body = _get(f"http://127.0.0.1:{web}/")
        assert status == 200 and b"<html" in body.lower()
        view.p.send_signal(signal.SIGTERM)
        assert view.p.wait(20) == 0
        assert _wait_until(lambda: not any(_alive(p) for p in pids), 10), [p for p in pids if _alive(p)]
    finally:
        view.stop()


def test_the_viewer_dies_with_hsv_view_even_when_it_is_killed(finished_run: Path, tmp_path: Path) -> None:
    view = Proc([*HSV, "view", str(finished_run), "--web", "--web-port", str(free_port()), "--grpc-port",
                 str(free_port()), "--json"], tmp_path / "view.log")
    try:
        view.wait_event("ready", 60)
        (viewer,) = [p for p in _tree(view.p.pid) if p != view.p.pid]
        view.p.kill()  # no handler runs: the kernel's parent-death signal ends the viewer
        view.p.wait(10)
        assert _wait_until(lambda: not _alive(viewer), 10)
    finally:
        view.stop()


def test_a_taken_web_port_is_a_one_line_usage_error_and_nothing_starts(tmp_path: Path,
                                                                       service_artifact: Path) -> None:
    from held_port import taken_port

    scenario = write_scenario(tmp_path / "s.toml", 5.0)
    with taken_port() as port:
        up = subprocess.run([*HSV, "up", "--lockstep", "--scenario", str(scenario), "--artifact",
                             str(service_artifact), "--runs-dir", str(tmp_path / "runs"), "--web-port", str(port),
                             "--grpc-port", str(free_port()), "--plant-port", str(free_port()),
                             "--gs-port", str(free_port()), "--zenoh-port", str(free_port())],
                            capture_output=True, text=True, timeout=120)
        view = subprocess.run([*HSV, "view", str(tmp_path), "--web", "--web-port", str(port)],
                              capture_output=True, text=True, timeout=60)
        (tmp_path / "recording.rrd").write_bytes(b"")
        view_taken = subprocess.run([*HSV, "view", str(tmp_path), "--web", "--web-port", str(port), "--grpc-port",
                                     str(free_port())], capture_output=True, text=True, timeout=60)
    assert up.returncode == 2
    assert len(up.stderr.strip().splitlines()) == 1 and "--web-port" in up.stderr, up.stderr
    assert not (tmp_path / "runs").exists()  # refused before anything started, no run directory
    assert not [cmd for _, cmd in marked_processes() if str(tmp_path) in cmd]
    assert view.returncode == 2 and "has no recording.rrd" in view.stderr
    assert view_taken.returncode == 2 and "--web-port" in view_taken.stderr
    assert len(view_taken.stderr.strip().splitlines()) == 1


def test_realtime_hsv_up_serves_on_loopback_through_the_flight_and_after_it_until_ctrl_c(
        tmp_path: Path, service_artifact: Path) -> None:
    """Every listening socket of hsv up's processes is on loopback; after the flight (summary written) the web
    viewer still serves the recording until SIGINT; then nothing is left."""
    scenario = write_scenario(tmp_path / "s.toml", 6.0)
    web, grpc = free_port(), free_port()
    up = subprocess.Popen([*HSV, "up", "--scenario", str(scenario), "--artifact", str(service_artifact),
                           "--runs-dir", str(tmp_path / "runs"), "--web-port", str(web), "--grpc-port", str(grpc),
                           "--plant-port", str(free_port()), "--gs-port", str(free_port()),
                           "--zenoh-port", str(free_port())],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert up.stderr is not None
        lines = []
        for line in up.stderr:
            lines.append(line)
            if "flying" in line:
                break
        pids = _tree(up.pid)
        sockets = _listening(pids)
        assert ("127.0.0.1", web) in sockets and ("127.0.0.1", grpc) in sockets, sockets
        assert all(_is_loopback(addr) for addr, _ in sockets), sockets
        for line in up.stderr:
            lines.append(line)
            if "flight over" in line:
                break
        assert "until Ctrl-C" in lines[-1], lines
        (run,) = (tmp_path / "runs").iterdir()
        assert (run / "summary.json").is_file()
        assert _get(f"http://127.0.0.1:{web}/")[0] == 200  # still serving after the flight
        assert up.poll() is None
        pids = _tree(up.pid)
        up.send_signal(signal.SIGINT)
        assert up.wait(60) == 0, "".join(lines) + up.stderr.read()
        assert _wait_until(lambda: not any(_alive(p) for p in pids), 15), [p for p in pids if _alive(p)]
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()


def test_sigterm_to_hsv_up_while_it_flies_stops_the_web_viewer_too(tmp_path: Path, service_artifact: Path) -> None:
    scenario = write_scenario(tmp_path / "s.toml", 60.0)
    up = subprocess.Popen([*HSV, "up", "--scenario", str(scenario), "--artifact", str(service_artifact),
                           "--runs-dir", str(tmp_path / "runs"), "--web-port", str(free_port()), "--grpc-port",
                           str(free_port()), "--plant-port", str(free_port()), "--gs-port", str(free_port()),
                           "--zenoh-port", str(free_port())], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True)
    try:
        assert up.stderr is not None
        for line in up.stderr:
            if "flying" in line:
                break
        pids = _tree(up.pid)
        assert any("rerun_cli/rerun" in Path(f"/proc/{p}/cmdline").read_text() for p in pids if _alive(p))
        up.send_signal(signal.SIGTERM)
        assert up.wait(60) == 130
        assert _wait_until(lambda: not any(_alive(p) for p in pids), 15), [p for p in pids if _alive(p)]
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()


def test_compaction_keeps_the_data_in_fewer_chunks(tmp_path: Path) -> None:
    """Many small flushes (one chunk each) compacted: fewer chunks, the same data (``rerun rrd compare``)."""
    script = f"""
import numpy as np, rerun as rr
rr.init("compaction_test", spawn=False)
rr.save({str(tmp_path / "small.rrd")!r})
for k in range(200):
    t = np.arange(k * 10, (k + 1) * 10) * 0.01
    rr.send_columns("x", indexes=[rr.TimeColumn("sim_time", duration=t)], columns=rr.Scalars.columns(scalars=t))
rr.disconnect()
"""
    subprocess.run([sys.executable, "-c", script], check=True, timeout=120)
    from ground_station.viewer import compact_recording

    def rows(path: Path) -> list[tuple[object, object]]:
        import pyarrow as pa
        import rerun.chunk as rc

        reader = rc.RrdReader(str(path))
        out = []
        for chunk in reader.stream(store=reader.recordings()[0]):
            if chunk.entity_path == "/x":
                batch = chunk.to_record_batch()
                times = batch.column("sim_time").cast(pa.int64()).to_pylist()
                out += list(zip(times, batch.column("Scalars:scalars").to_pylist(), strict=True))
        return sorted(out)

    before = rows(tmp_path / "small.rrd")
    result = compact_recording(tmp_path / "small.rrd")
    assert result["chunks_before"] >= 200 and result["chunks_after"] <= 5, result
    assert result["bytes_after"] < result["bytes_before"]
    assert len(before) == 2000 and rows(tmp_path / "small.rrd") == before
    assert not list(tmp_path.glob("*.compacting"))


def test_exposure_warning_is_given_off_loopback_only() -> None:
    from ground_station.viewer import exposure_warning, viewer_url

    assert exposure_warning("127.0.0.1", "--web-bind") is None
    assert exposure_warning("::1", "--web-bind") is None
    warning = exposure_warning("0.0.0.0", "--web-bind")
    assert warning is not None and "--web-bind 0.0.0.0" in warning and "network" in warning
    assert viewer_url("0.0.0.0", 9090, 9876).startswith("http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1")


def test_the_browser_check_passes_live_and_on_a_finished_run(tmp_path: Path) -> None:
    """``scripts/check-web-viewer`` in headless Chromium: the live viewer of a 10 s real-time flight followed to
    its last step, then the finished run served by ``hsv view --web`` loaded to its end; screenshots of both."""
    import json

    from ground_station.browser_check import find_chromium

    if find_chromium() is None:
        pytest.skip("no Chromium on PATH (Debian: apt-get install chromium; scripts/test installs it as root)")
    pytest.importorskip("websockets", reason="the DevTools client needs websockets (pip install -e '.[test]')")
    script = Path(__file__).resolve().parent.parent / "scripts" / "check-web-viewer"
    done = subprocess.run([str(script)], env=dict(os.environ, DURATION="10", OUT=str(tmp_path), TIMEOUT="400"),
                          capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["ok"]
    for part in ("live", "finished"):
        r = report[part]
        assert r["app_id"] == "hsv_slpv" and not r["missing_views"] and not r["app_errors"], r
        assert r["sim_time_s"] >= r["until_sim_time_s"] - 1e-6 and r["loaded_s"] is not None, r
        assert (tmp_path / f"{part}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert report["live"]["progress"][0][1] < report["live"]["until_sim_time_s"]  # it followed the flight
