"""A loopback TCP port held taken while a test runs what must refuse it (``hsv up``, ``hsv view``)."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def taken_port() -> Iterator[int]:
    """Yield a 127.0.0.1 port with a socket listening on it until the block ends."""
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        yield taken.getsockname()[1]
