"""The rerun viewer as a process of ours: the web viewer on a chosen address, a native viewer, compaction.

rerun-sdk 0.41's ``rr.serve_web_viewer`` takes no bind address and listens on 0.0.0.0; the rerun CLI
binary shipped in the same wheel (``rerun_cli/rerun``) does take one:
``rerun --serve-web --bind ADDR --port GRPC --web-viewer-port WEB [FILE.rrd]`` hosts the gRPC server
(a producer's :class:`rr.GrpcSink` connects to it, or it serves FILE) and the web viewer's assets,
both on ADDR. The bridge and ``hsv view`` start that binary directly: the Python wrapper
``.venv/bin/rerun`` is a separate process whose death leaves the viewer running.

The viewer is a separate process, so it outlives the producer's stream: a page that has not yet
received the whole flight keeps receiving it after the bridge has disconnected, for as long as the
viewer runs. It dies with the process that started it (``PR_SET_PDEATHSIG``: SIGTERM when its parent
ends, however that ends), and runs with rerun's usage analytics off (a private configuration
directory, written by ``rerun analytics disable``), so that it sends nothing off the machine.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import functools
import ipaddress
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from interfaces.errors import UsageError

__all__ = ["LOOPBACK", "RerunViewer", "check_port_free", "compact_recording", "die_with_this_process",
           "exposure_warning", "is_loopback", "recording_chunks", "rerun_env", "rerun_executable", "viewer_url"]

LOOPBACK = "127.0.0.1"
"""The default bind address of the viewer's servers."""

_PR_SET_PDEATHSIG = 1


def rerun_executable() -> str:
    """Path of the rerun CLI binary in the installed rerun-sdk wheel (not the Python wrapper)."""
    import rerun_cli

    path = Path(rerun_cli.__file__).with_name("rerun")
    if not path.is_file():
        raise UsageError(f"the rerun viewer binary is missing ({path}): reinstall rerun-sdk")
    return str(path)


@functools.cache
def _private_home() -> Path:
    """This process's private directory for rerun (its configuration, viewer logs), removed at exit."""
    home = Path(tempfile.mkdtemp(prefix="hsv-rerun-"))
    atexit.register(shutil.rmtree, home, True)
    return home


@functools.cache
def rerun_env() -> dict[str, str]:
    """Environment for the rerun binary: this one with rerun's configuration in a private directory whose
    analytics are off."""
    home = _private_home()
    env = dict(os.environ, XDG_CONFIG_HOME=str(home / "config"), XDG_DATA_HOME=str(home / "data"))
    subprocess.run([rerun_executable(), "analytics", "disable"], env=env, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, timeout=30, check=False)
    return env


def is_loopback(address: str) -> bool:
    """Whether ``address`` (an IP address or ``localhost``) is a loopback address."""
    if address == "localhost":
        return True
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False


def exposure_warning(address: str, flag: str) -> str | None:
    """The warning for serving the viewer on a non-loopback ``address`` (None on loopback)."""
    if is_loopback(address):
        return None
    return (f"warning: {flag} {address}: the web viewer and its gRPC server (the flight's telemetry, unauthenticated) "
            f"are reachable from the network")


def client_address(bind: str) -> str:
    """The address a local client reaches a server bound to ``bind`` on (loopback for a wildcard)."""
    return LOOPBACK if bind in ("", "0.0.0.0", "::") else bind


def _host(address: str) -> str:
    return f"[{address}]" if ":" in address else address


def grpc_url(bind: str, grpc_port: int) -> str:
    """The viewer's gRPC proxy URL as a local client reaches it."""
    return f"rerun+http://{_host(client_address(bind))}:{grpc_port}/proxy"


def viewer_url(bind: str, web_port: int, grpc_port: int) -> str:
    """The web viewer's page, connected to its gRPC server."""
    host = _host(client_address(bind))
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(grpc_url(bind, grpc_port), safe='')}"


def check_port_free(address: str, port: int, flag: str) -> None:
    """Raise :class:`UsageError` naming ``flag`` when ``address:port`` cannot be bound now."""
    if not 0 < port < 65536:
        raise UsageError(f"{flag} must be a TCP port (1-65535), got {port}")
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers do: a closed port's TIME_WAIT is free
        try:
            s.bind((address, port))
        except OSError as exc:
            raise UsageError(f"{flag} {port}: cannot listen on {address}:{port} ({exc.strerror}); "
                             f"choose another with {flag}") from None


@functools.cache
def _libc() -> Any:
    return ctypes.CDLL(None, use_errno=True)


def _die_with_parent(parent: int) -> None:
    """In the forked child: SIGTERM when the parent ends (or exit now if it has already)."""
    _libc().prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != parent:
        os._exit(1)


def die_with_this_process() -> Callable[[], None]:
    """A ``preexec_fn`` that makes the child get SIGTERM when this process ends (``PR_SET_PDEATHSIG``; the
    signal follows the thread that forks, so fork from the main thread, before other threads exist)."""
    _libc()  # loaded before the fork: the child only calls it
    return functools.partial(_die_with_parent, os.getpid())


class RerunViewer:
    """A rerun viewer process of ours (web or native), ready once its ports accept connections.

    Start it from the main thread before other threads exist (it is forked with a ``preexec_fn``, and the
    parent-death signal follows the thread that forked it).

    Parameters
    ----------
    argv : list of str
        Arguments after the binary.
    ports : tuple of int
        Ports that accept connections once it is up.
    bind : str
        The address it binds.
    log : Path or None
        Its stdout and stderr (None: a file in this process's private directory, removed at exit).
    """

    def __init__(self, argv: list[str], ports: tuple[int, ...], bind: str, log: Path | None) -> None:
        self.bind = bind
        self.ports = ports
        if log is None:
            fd, name = tempfile.mkstemp(prefix="viewer-", suffix=".log", dir=_private_home())
            os.close(fd)
            log = Path(name)
        self.log_path = log
        self._log: IO[bytes] = log.open("wb")
        self.proc = subprocess.Popen([rerun_executable(), *argv], stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, env=rerun_env(), start_new_session=True,
                                     preexec_fn=die_with_this_process())

    @classmethod
    def web(cls, *, bind: str, grpc_port: int, web_port: int, log: Path | None,
            rrd: Path | None = None) -> RerunViewer:
        """The web viewer and its gRPC server on ``bind``, serving ``rrd`` or what producers send."""
        argv = ["--serve-web", "--bind", bind, "--port", str(grpc_port), "--web-viewer-port", str(web_port)]
        return cls([*argv, *([str(rrd)] if rrd is not None else [])], (grpc_port, web_port), bind, log)

    @classmethod
    def native(cls, *, bind: str, grpc_port: int, log: Path | None, rrd: Path | None = None) -> RerunViewer:
        """A native viewer window, with its gRPC server on ``bind`` for producers, or showing ``rrd`` (its own
        server then on a free port: ``--new``, else rerun hands the file to a viewer already on the port)."""
        if rrd is not None:
            return cls(["--bind", bind, "--new", str(rrd)], (), bind, log)
        return cls(["--bind", bind, "--port", str(grpc_port), "--expect-data-soon"], (grpc_port,), bind, log)

    def wait_ready(self, timeout_s: float = 30.0) -> None:
        """Wait until every port accepts a connection; raise RuntimeError if it exits or times out first."""
        deadline = time.monotonic() + timeout_s
        pending = list(self.ports)
        while pending:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the rerun viewer exited ({self.proc.returncode}): {self.tail()}")
            try:
                with socket.create_connection((client_address(self.bind), pending[0]), timeout=1.0):
                    pending.pop(0)
                continue
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"the rerun viewer did not listen on port {pending[0]} within {timeout_s:g} s: "
                                   f"{self.tail()}")
            time.sleep(0.05)  # poll period of the port check

    @property
    def url(self) -> str | None:
        """The web viewer's page (None for a native viewer)."""
        return viewer_url(self.bind, self.ports[1], self.ports[0]) if len(self.ports) == 2 else None

    def alive(self) -> bool:
        """Whether the viewer still runs (a native one ends when its window is closed)."""
        return self.proc.poll() is None

    def tail(self) -> str:
        """The last line of the viewer's log."""
        self._log.flush()
        lines = self.log_path.read_text(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; return its exit status."""
        signal_until_exit(self.proc, (signal.SIGTERM, signal.SIGKILL), timeout_s)
        self._log.close()
        return self.proc.poll()


def signal_until_exit(proc: subprocess.Popen[Any], signals: tuple[int, ...], timeout_s: float) -> int | None:
    """Send ``signals`` to ``proc`` one after the other, each after ``timeout_s`` more without its exit.

    Parameters
    ----------
    proc : subprocess.Popen
        The child (one that has exited already gets no signal).
    signals : tuple of int
        The signals in the order sent, the strongest last (e.g. SIGTERM, SIGKILL).
    timeout_s : float
        How long to wait for the exit after each signal.

    Returns
    -------
    int or None
        The exit status, None when it still runs after the last signal's wait.
    """
    for sig in signals:
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout_s)
    return proc.poll()


def recording_chunks(path: Path) -> int:
    """Chunks of the recording store of an ``.rrd`` file (its blueprint's left out)."""
    import rerun.chunk as rc

    reader = rc.RrdReader(str(path))
    return sum(sum(1 for _ in reader.stream(store=store)) for store in reader.recordings())


def compact_recording(path: Path, timeout_s: float = 600.0) -> dict[str, Any]:
    """Compact a finished ``.rrd`` in place with ``rerun rrd optimize`` (fewer, larger chunks: a viewer loads it
    faster); return chunks and bytes before and after and the seconds it took. On failure the file is left as
    it was and the result says why (``error``)."""
    t0 = time.monotonic()
    before = {"chunks_before": recording_chunks(path), "bytes_before": path.stat().st_size}
    tmp = path.with_name(path.name + ".compacting")
    done = subprocess.run([rerun_executable(), "rrd", "optimize", str(path), "-o", str(tmp)], env=rerun_env(),
                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          timeout=timeout_s, check=False)
    if done.returncode != 0 or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        lines = done.stderr.strip().splitlines()
        return {**before, "error": f"rerun rrd optimize exited {done.returncode}: {lines[-1] if lines else ''}"}
    os.replace(tmp, path)
    return {**before, "chunks_after": recording_chunks(path), "bytes_after": path.stat().st_size,
            "seconds": round(time.monotonic() - t0, 3)}
