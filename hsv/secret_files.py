"""Files that hold secrets or credentials, written by ``hsv keygen``: created exclusively with an exact mode.

A file is never overwritten in place: without ``force`` an existing path (a symbolic link included)
is refused; with it, a new file is written beside and renamed over the old one, so that a reader
sees the old file or the new one, never a half-written one.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

_CREATE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def write_new_file(path: Path, data: bytes, mode: int = 0o600) -> None:
    """Create ``path`` exclusively with ``mode`` and write ``data`` (fails if it exists, even as a symlink)."""
    fd = os.open(path, _CREATE_FLAGS, mode)
    try:
        os.fchmod(fd, mode)  # the umask could only have removed bits; make the mode exact
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_file(path: Path, data: bytes, mode: int = 0o600, *, force: bool = False) -> None:
    """:func:`write_new_file`, or with ``force`` replace ``path`` atomically (a new file renamed over it).

    Raises
    ------
    FileExistsError
        ``path`` exists and ``force`` is false.
    OSError
        The file cannot be written (nothing is left behind).
    """
    if not force:
        write_new_file(path, data, mode)
        return
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    write_new_file(tmp, data, mode)
    try:
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
