"""``hsv keygen --out PATH``: a fresh 32-byte MAVLink 2 signing key, mode 0600; ``--zenoh DIR``: zenoh credentials.

The key itself is never printed or logged: only the path and a fingerprint
(:func:`interfaces.signing_keys.key_fingerprint`). Processes read it with
:func:`interfaces.signing_keys.load_key` from ``--signing-key PATH`` or ``$HSV_SIGNING_KEY``.
``--zenoh DIR`` writes a CA, the listener's and the connectors' certificates and keys and a user/password
(:mod:`hsv.keygen_zenoh`), read by every zenoh session from the ``HSV_ZENOH_*`` variables
(:mod:`interfaces.zenoh_auth`).
"""

from __future__ import annotations

import argparse
import os
import secrets
import sys
from pathlib import Path
from typing import Any

from hsv.secret_files import write_file
from interfaces.cli_text import add_command
from interfaces.errors import UsageError
from interfaces.signing_keys import KEY_SIZE_BYTES, KeyFileError, key_fingerprint, load_key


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
        :func:`interfaces.signing_keys.key_fingerprint` of the new key.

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
        write_file(out, key, 0o600, force=force)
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


def _handle_zenoh(args: argparse.Namespace) -> int:
    from hsv.keygen_zenoh import (
        DEFAULT_HOSTS,
        FILES,
        check_zenoh_credentials,
        connector_env,
        listener_env,
        write_zenoh_credentials,
    )
    from interfaces.zenoh_auth import ZenohCredentialError

    out = Path(args.zenoh)
    present = [name for name in FILES if (out / name).exists()]
    if args.if_missing and present and not args.force:
        if len(present) < len(FILES):
            missing = ", ".join(name for name in FILES if name not in present)
            raise UsageError(f"{out}: an incomplete set of zenoh credentials (no {missing}); remove it or use --force")
        try:
            check_zenoh_credentials(out, args.zenoh_user)
        except ZenohCredentialError as exc:
            raise UsageError(str(exc)) from None
        print(f"kept the zenoh credentials in {out} (checked)")
        return 0
    keys = write_zenoh_credentials(out, hosts=tuple(args.zenoh_host or DEFAULT_HOSTS), user=args.zenoh_user,
                                   days=args.zenoh_days, force=args.force)
    print(f"wrote zenoh credentials in {out}: ca.crt, server.crt/.key (hosts {', '.join(keys.hosts)}), "
          f"client.crt/.key, users, password (user {keys.user}); secrets mode 0600; valid to "
          f"{keys.not_after:%Y-%m-%d}; CA sha256 {keys.ca_fingerprint[:16]}")
    for role, env in (("listener (hsv router, a listening peer)", listener_env(out)),
                      ("connecting sessions (hsv fc, hsv gs bridge, hsv gs relay)", connector_env(out, keys.user))):
        print(f"  {role}: " + " ".join(f"{k}={v}" for k, v in env.items()))
    if _inside_git_work_tree(out):
        print(f"hsv: warning: {out} is inside a git work tree; keep it out of commits", file=sys.stderr)
    return 0


def _handle(args: argparse.Namespace) -> int:
    """Handler of ``hsv keygen``.

    Write a new MAVLink 2 signing key (--out; use it with --signing-key PATH or HSV_SIGNING_KEY=PATH),
    or zenoh credentials (--zenoh DIR: a CA, the listener's and the connectors' certificates and keys,
    a user and password; name them with the HSV_ZENOH_* variables, docs/deployment.md).
    """
    if (args.out is None) == (args.zenoh is None):
        raise UsageError("hsv keygen: one of --out PATH (a signing key) or --zenoh DIR (zenoh credentials)")
    if args.zenoh is not None:
        return _handle_zenoh(args)
    out = Path(args.out)
    fingerprint = write_key_file(out, force=args.force)
    print(f"wrote signing key {out} (mode 0600, fingerprint {fingerprint})")
    if _inside_git_work_tree(out):
        print(f"hsv: warning: {out} is inside a git work tree; keep it out of commits", file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    """Add ``hsv keygen`` to the ``hsv`` subcommands."""
    parser = add_command(
        sub, "keygen", _handle,
        help="write a new MAVLink 2 signing key (32 random bytes, mode 0600) or a set of zenoh credentials",
    )
    parser.add_argument("--out", metavar="PATH", help="signing key file to create (must not exist)")
    parser.add_argument("--zenoh", metavar="DIR", help="directory to write a set of zenoh credentials into")
    parser.add_argument("--zenoh-host", action="append", metavar="HOST",
                        help="a host name or IP address the listener (router) is dialled at, in its certificate "
                             "(repeat; default localhost and 127.0.0.1)")
    parser.add_argument("--zenoh-user", default="hsv", metavar="NAME", help="user name of the connecting sessions")
    parser.add_argument("--zenoh-days", type=int, default=365, metavar="N", help="certificate validity in days")
    parser.add_argument("--if-missing", action="store_true",
                        help="with --zenoh: keep (and check) a complete set already in DIR instead of refusing")
    parser.add_argument("--force", action="store_true", help="replace an existing key file or set")
