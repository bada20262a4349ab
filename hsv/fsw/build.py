"""``hsv fsw build``: compile the C flight software with make into a git-ignored build directory."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCE = ROOT / "flight_controller" / "fsw"
BUILD = ROOT / "build" / "fsw"
LIBRARY = BUILD / "libhsvfsw.so"


class BuildError(RuntimeError):
    """No compiler, or the build failed (the message holds the compiler's output)."""


@dataclass(frozen=True)
class BuildResult:
    """What was built, with what, in how long."""

    library: Path
    compiler: str
    seconds: float


def compiler() -> str | None:
    """The C compiler make will use ($CC, else gcc, else cc), or None."""
    for name in (os.environ.get("CC"), "gcc", "cc"):
        if name and shutil.which(name):
            return name
    return None


def build(out_dir: Path = BUILD) -> BuildResult:
    """Run ``make`` in ``flight_controller/fsw/`` with BUILD = ``out_dir``; raise :class:`BuildError` when it cannot."""
    cc = compiler()
    if cc is None:
        raise BuildError("no C compiler (gcc or cc, or $CC) on this machine")
    if shutil.which("make") is None:
        raise BuildError("make is not installed")
    t0 = time.perf_counter()
    proc = subprocess.run(["make", "-s", f"BUILD={out_dir}", f"CC={cc}"], cwd=SOURCE, capture_output=True,
                          text=True, timeout=300)
    if proc.returncode != 0:
        raise BuildError(f"make failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout.splitlines()
    return BuildResult(out_dir / "libhsvfsw.so", version[0] if version else cc, time.perf_counter() - t0)
