"""``hsv keygen --out PATH``: write a fresh 32-byte MAVLink 2 signing key, mode 0600.

The key itself is never printed or logged: only the path and a fingerprint
(:func:`interfaces.signing.key_fingerprint`). Processes read it with
:func:`interfaces.signing.load_key` from ``--signing-key PATH`` or ``$HSV_SIGNING_KEY``.
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys
from pathlib import Path
from typing import Any

from interfaces.errors import UsageError
from interfaces.signing import KEY_SIZE_BYTES, KeyFileError, key_fingerprint, load_key

_CREATE_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)


def _write_new(path: Path, key: bytes) -> None:
    """Create ``path`` exclusively with mode 0600 and write ``key`` (fails if it exists, even as a symlink)."""
    fd = os.open(path, _CREATE_FLAGS, 0o600)
    try:
        os.fchmod(fd, 0o600)  # the umask could only have removed bits; make the mode exact
        view = memoryview(key)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_key_file(path: str | os.PathLike[str], *, force: bool = False) -> str:
    """Write a new random signing key to ``path``; return its fingerprint.

    Parameters
    ----------
    path : path-like
        Destination; its directory must exist.
    force : bool
        Replace an existing file (atomically: a new 0600 file is renamed over it).

    Returns
    -------
    str
        :func:`interfaces.signing.key_fingerprint` of the new key.

    Raises
    ------
    UsageError
        ``path`` exists and ``force`` is false, is a directory, or cannot be written.
    """
    out = Path(path)
    key = secrets.token_bytes(KEY_SIZE_BYTES)
    if out.is_dir():
        raise UsageError(f"{out}: is a directory (--out wants a file path)")
    if not out.parent.is_dir():
        raise UsageError(f"{out}: directory {out.parent} does not exist")
    try:
        if not force:
            _write_new(out, key)
        else:
            tmp = out.with_name(f".{out.name}.{secrets.token_hex(4)}.tmp")
            _write_new(tmp, key)
            try:
                os.replace(tmp, out)
            except OSError:
                tmp.unlink(missing_ok=True)
                raise
    except FileExistsError:
        raise UsageError(f"{out}: already exists; refusing to overwrite a key (use --force)") from None
    except OSError as exc:
        raise UsageError(f"{out}: cannot write signing key: {exc.strerror}") from None
    try:
        load_key(out)  # what the processes will do: size and mode must pass
    except KeyFileError as exc:
        raise UsageError(str(exc)) from None
    return key_fingerprint(key)


def _inside_git_work_tree(path: Path) -> bool:
    return any((parent / ".git").exists() for parent in path.resolve().parents)


def _handle(args: argparse.Namespace) -> int:
    out = Path(args.out)
    fingerprint = write_key_file(out, force=args.force)
    print(f"wrote signing key {out} (mode 0600, fingerprint {fingerprint})")
    if _inside_git_work_tree(out):
        print(f"hsv: warning: {out} is inside a git work tree; keep it out of commits", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    """Add ``hsv keygen`` to the ``hsv`` subcommands."""
    parser = sub.add_parser(
        "keygen",
        help="write a new MAVLink 2 signing key (32 random bytes, mode 0600)",
        description="Write a new MAVLink 2 signing key. Use it with --signing-key PATH or HSV_SIGNING_KEY=PATH.",
    )
    parser.add_argument("--out", required=True, metavar="PATH", help="key file to create (must not exist)")
    parser.add_argument("--force", action="store_true", help="replace an existing key file")
    parser.set_defaults(handler=_handle)
