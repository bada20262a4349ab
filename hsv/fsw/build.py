"""``hsv fsw build``: compile the C flight software with make into a git-ignored build directory.

The make file (``flight_controller/fsw/Makefile``) builds the shared library of the back-to-back tests
(``libhsvfsw.so``) and the flight-controller process ``hsv-fc``; it generates the MAVLink C headers of the
project's dialect with this interpreter's pymavlink (mavgen) into ``<build>/mavlink`` first.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "flight_controller" / "fsw"
BUILD = ROOT / "build" / "fsw"
LIBRARY = BUILD / "libhsvfsw.so"
EXECUTABLE = BUILD / "hsv-fc"
DIALECT = ROOT / "interfaces" / "dialect" / "hsv.xml"


class BuildError(RuntimeError):
    """No compiler, or the build failed (the message holds the compiler's output)."""


@dataclass(frozen=True)
class BuildResult:
    """What was built, with what, in how long."""

    library: Path
    compiler: str
    seconds: float
    executable: Path | None = None


def compiler() -> str | None:
    """The C compiler make will use ($CC, else gcc, else cc), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


@contextlib.contextmanager
def build_lock(out_dir: Path = BUILD) -> Iterator[None]:
    """Hold ``<out_dir>/.lock`` (an exclusive ``flock``): one build (or staleness check and build) at a time."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with (out_dir / ".lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def build(out_dir: Path = BUILD) -> BuildResult:
    """Run ``make`` in ``flight_controller/fsw/`` with BUILD = ``out_dir``; raise :class:`BuildError` when it cannot."""
    cc = compiler()
    if cc is None:
        raise BuildError("no C compiler (gcc or cc, or $CC) on this machine")
    if shutil.which("make") is None:
        raise BuildError("make is not installed")
    t0 = time.perf_counter()
    proc = subprocess.run(["make", "-s", f"BUILD={out_dir}", f"CC={cc}", f"PYTHON={sys.executable}"], cwd=SOURCE,
                          capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise BuildError(f"make failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout.splitlines()
    return BuildResult(out_dir / "libhsvfsw.so", version[0] if version else cc, time.perf_counter() - t0,
                       out_dir / "hsv-fc")


def sources() -> list[Path]:
    """What the build reads: the C sources and headers, the make file, the dialect (its headers are generated)."""
    return sorted([*SOURCE.glob("src/*.[ch]"), *SOURCE.glob("include/*.h"), SOURCE / "Makefile", DIALECT])


def stale(target: Path = EXECUTABLE) -> bool:
    """Whether ``target`` is missing or older than one of :func:`sources`."""
    if not target.exists():
        return True
    built = target.stat().st_mtime
    return any(src.stat().st_mtime > built for src in sources() if src.exists())
