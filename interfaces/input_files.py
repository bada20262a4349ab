"""Reading the files a user names (TOML and JSON), with one-line errors that name the file.

Every loader of such a file (vehicle, partitions, region budget, scenario, dispersions, the gains
artifact, a campaign case) reads it here and raises its own error type: a missing file is
``"<path>: <kind> file not found"``, an unreadable or malformed one ``"<path>: not a readable TOML
file: <reason>"`` (JSON: ``"... JSON file (truncated or corrupt): <reason>"``). What the document
must contain is each loader's own check.
"""

from __future__ import annotations

import json
import math
import os
import stat
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

ErrorType = Callable[[str], Exception]
"""The loader's exception class (called with the message)."""


def read_toml(path: str | Path, kind: str, error: ErrorType) -> dict[str, Any]:
    """The tables of a TOML file.

    Parameters
    ----------
    path : str or Path
    kind : str
        What the file is, for the message ("vehicle", "budget", ...).
    error : callable
        The exception type to raise.

    Raises
    ------
    Exception
        ``error(message)`` when the file is missing, unreadable or not TOML.
    """
    p = Path(path)
    try:
        return tomllib.loads(_text(p, kind, error, "TOML"))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{p}: not a readable TOML file: {exc}") from exc


def read_json(path: str | Path, kind: str, error: ErrorType) -> Any:
    """The parsed document of a JSON file (as :func:`read_toml`; a partial file is refused as truncated)."""
    p = Path(path)
    try:
        return json.loads(_text(p, kind, error, "JSON"))
    except json.JSONDecodeError as exc:
        raise error(f"{p}: not a readable JSON file (truncated or corrupt): {exc}") from exc


def _text(p: Path, kind: str, error: ErrorType, file_format: str) -> str:
    try:
        return p.read_text()
    except FileNotFoundError as exc:
        raise error(f"{p}: {kind} file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{p}: not a readable {file_format} file: {exc}") from exc


def finite_number(raw: dict[str, Any], key: str, where: str, error: ErrorType, default: float | None = None) -> float:
    """Field ``key`` of a table as a float: present (or ``default``), a number (not a bool), finite.

    ``where`` names the table in the message (``"<file> [initial]"``).
    """
    if key not in raw:
        if default is not None:
            return default
        raise error(f"{where}: missing field '{key}'")
    val = raw[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
        raise error(f"{where}: field '{key}' must be a finite number, got {val!r}")
    return float(val)


def table_array(raw: Any, name: str, source: str, error: ErrorType, *,
                required: bool = False) -> list[tuple[str, dict[str, Any]]]:
    """The tables of an array of tables ``[[name]]``, each with its place for messages (``"<file> [[name]] #n"``).

    ``required``: at least one table.
    """
    if required and (not isinstance(raw, list) or not raw):
        raise error(f"{source}: needs at least one [[{name}]]")
    if not isinstance(raw, list):
        raise error(f"{source}: [[{name}]] must be an array of tables")
    out = []
    for n, item in enumerate(raw):
        where = f"{source} [[{name}]] #{n + 1}"
        if not isinstance(item, dict):
            raise error(f"{where}: must be a table")
        out.append((where, item))
    return out


def read_private_file(path: str | Path, label: str, what: str, error: ErrorType, *, secret: bool,
                      max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes``; with ``secret``, one only its owner may access.

    For key and credential files. ``label`` starts every message (the path, or ``VAR=path``), ``what``
    names the file ("signing key"); no message holds the file's content.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise error(f"{label}: cannot open {what}: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{label}: {what} is not a regular file")
        if secret and info.st_mode & 0o077:
            raise error(f"{label}: {what} is accessible by group or others (mode {stat.S_IMODE(info.st_mode):04o}); "
                        f"run chmod 600 {p}")
        if info.st_size > max_bytes:
            raise error(f"{label}: {what} is {info.st_size} bytes, more than the {max_bytes} such a file holds")
        chunks: list[bytes] = []
        while chunk := os.read(fd, 65536):
            chunks.append(chunk)
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"{label}: cannot read {what}: {exc.strerror}") from None
    finally:
        os.close(fd)
