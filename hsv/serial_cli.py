"""``hsv pty-pair``: two pseudo-terminals joined back to back, a serial line for the plant link without hardware.

What socat's ``pty,raw,echo=0 pty,raw,echo=0`` does, in the project's Python (no package to install;
it counts the bytes each way, which is how bench/bench_serial.py measures the link): the plant
opens one device (``hsv plant --serial A``), the controller the other (``hsv fc --plant-serial B``).
Prints ``ready`` with the two device paths, and at SIGTERM / SIGINT ``done`` with the byte counts.
"""

from __future__ import annotations

import argparse
import signal
from typing import Any

from hsv.service import _emit
from interfaces.cli_text import add_command


def cmd_pty_pair(args: argparse.Namespace) -> int:
    """``hsv pty-pair``: run the pair until a signal.

    A serial line without hardware: prints the two device paths (ready), copies bytes both ways until
    SIGTERM/SIGINT, then prints the byte counts (done).
    """
    from interfaces.serial_link import PtyPair

    links = (args.link_a, args.link_b) if args.link_a and args.link_b else None
    if (args.link_a or args.link_b) and links is None:
        from interfaces.errors import UsageError

        raise UsageError("give both --link-a and --link-b, or neither")
    pair = PtyPair(links)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: pair.stop())
    try:
        _emit({"event": "ready", "devices": list(pair.names), "ttys": list(pair.devices)})
        pair.run()
    finally:
        pair.close()
    _emit({"event": "done", "bytes": {"a_to_b": pair.bytes[0], "b_to_a": pair.bytes[1]}})
    return 0


def register(sub: Any) -> None:
    """Add ``hsv pty-pair``."""
    p = add_command(sub, "pty-pair", cmd_pty_pair,
                    help="two pseudo-terminals joined back to back (a serial plant link for tests)")
    p.add_argument("--link-a", default="", help="symbolic link to create to the first device")
    p.add_argument("--link-b", default="", help="symbolic link to create to the second device")
