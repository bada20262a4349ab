"""MAVLink 2 signing keys: the key file, its fingerprint, and where a process finds it.

Key files hold exactly 32 raw bytes, mode 0600 (``hsv keygen --out PATH``); :func:`load_key`
refuses anything else. The key is located by ``--signing-key PATH`` or the ``HSV_SIGNING_KEY``
environment variable (:func:`configured_key_path`); the plant link's by ``--plant-signing-key`` or
``HSV_PLANT_SIGNING_KEY``. What a key signs and checks is :mod:`interfaces.signing`.
"""

from __future__ import annotations

import argparse
import hashlib
import os
from collections.abc import Mapping
from pathlib import Path

from interfaces.input_files import read_private_file

KEY_SIZE_BYTES = 32
"""A MAVLink 2 secret key is 32 bytes."""

SIGNING_KEY_ENV = "HSV_SIGNING_KEY"
"""Environment variable holding the path of the signing key file (``--signing-key`` wins)."""

PLANT_SIGNING_KEY_ENV = "HSV_PLANT_SIGNING_KEY"
"""Environment variable of the plant-link key (separate from ``HSV_SIGNING_KEY``: both ends must agree;
``--plant-signing-key`` wins)."""


class KeyFileError(ValueError):
    """A signing key file that cannot be used (missing, wrong size, readable by others)."""


def key_fingerprint(key: bytes) -> str:
    """A short public identifier of a key: 8 hex digits of a domain-separated SHA-256.

    The fingerprint lets two operators check they hold the same key without showing it.
    """
    return hashlib.sha256(b"hsv-signing-key-fingerprint\x00" + key).hexdigest()[:8]


def load_key(path: str | os.PathLike[str]) -> bytes:
    """Read a signing key file, refusing one that is not a private 32-byte regular file.

    Parameters
    ----------
    path : path-like
        The key file written by ``hsv keygen``.

    Returns
    -------
    bytes
        The 32-byte secret.

    Raises
    ------
    KeyFileError
        The file is missing, not a regular file, accessible by group or others, or not 32 bytes.
        The message names the file and what is wrong; it never contains key material.
    """
    key_path = Path(path)
    key = read_private_file(key_path, str(key_path), "signing key", KeyFileError, secret=True,
                            max_bytes=KEY_SIZE_BYTES)
    if len(key) != KEY_SIZE_BYTES:
        raise KeyFileError(f"{key_path}: signing key size is {len(key)} bytes, expected {KEY_SIZE_BYTES} "
                           "(write one with hsv keygen --out PATH)")
    return key


def configured_key_path(cli_value: str | None, environ: Mapping[str, str] | None = None) -> Path | None:
    """The key file to use: ``--signing-key`` if given, else ``$HSV_SIGNING_KEY``, else none.

    An empty value means "no key" (signing off).
    """
    if cli_value:
        return Path(cli_value)
    env = os.environ if environ is None else environ
    value = env.get(SIGNING_KEY_ENV, "")
    return Path(value) if value else None


def add_signing_key_argument(parser: argparse.ArgumentParser) -> None:
    """Add the common ``--signing-key PATH`` option (``hsv up``, ``hsv fc``, ``hsv gs``).

    Read it back with ``load_configured_key(args.signing_key)``; turn a :class:`KeyFileError`
    into a usage error (exit status 2).
    """
    parser.add_argument(
        "--signing-key",
        metavar="PATH",
        default=None,
        help=f"MAVLink 2 signing key file from 'hsv keygen' (default: ${SIGNING_KEY_ENV}; none: signing off)",
    )


def load_configured_key(cli_value: str | None, environ: Mapping[str, str] | None = None) -> bytes | None:
    """:func:`load_key` of :func:`configured_key_path`, or ``None`` when no key is configured."""
    key_path = configured_key_path(cli_value, environ)
    return None if key_path is None else load_key(key_path)
