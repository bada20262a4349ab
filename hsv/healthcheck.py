"""``python -m hsv.healthcheck PORT``: exit 0 when a TCP socket listens on PORT (container health checks).

Reads ``/proc/net/tcp`` and ``/proc/net/tcp6`` instead of connecting, because the plant accepts
exactly one connection (its flight controller): a probing connection would take its place.
"""

from __future__ import annotations

import sys
from pathlib import Path

TCP_LISTEN = "0A"


def listening(port: int, tables: tuple[str, ...] = ("/proc/net/tcp", "/proc/net/tcp6")) -> bool:
    """True when some socket in the kernel's TCP tables is in LISTEN state on ``port``."""
    for table in tables:
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and fields[3] == TCP_LISTEN and int(fields[1].rsplit(":", 1)[1], 16) == port:
                return True
    return False


def main(argv: list[str]) -> int:
    """Exit status 0 when ``argv[0]`` is a listening port, 1 when not, 2 on bad usage."""
    if len(argv) != 1 or not argv[0].isdigit():
        print("usage: python -m hsv.healthcheck PORT", file=sys.stderr)
        return 2
    return 0 if listening(int(argv[0])) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
