"""zenoh credentials across hosts: mutual TLS and user/password, from files named by ``HSV_ZENOH_*`` variables.

A session without credentials is open to any peer that reaches its endpoints; that is the default and
is fine on loopback (``hsv up``). Across hosts (compose, a rig) every session is given:

``HSV_ZENOH_CA``
    The certificate authority (PEM) that every certificate of the deployment is issued by: a session
    accepts a peer only with a certificate of this CA (mutual TLS), and connects only to a listener
    whose certificate names the address it dials.
``HSV_ZENOH_CERT``, ``HSV_ZENOH_KEY``
    This process's certificate (PEM, issued by the CA) and its private key (PEM, mode 0600): presented
    when it listens (the router, a listening peer: the *server* certificate, whose subject alternative
    names are the host names and addresses the others dial) and when it connects (the *client* one).
``HSV_ZENOH_USER``, ``HSV_ZENOH_PASSWORD_FILE``
    The user name and the file holding its password (mode 0600) that a connecting session presents
    (zenoh's ``usrpwd`` authentication, inside the TLS link).
``HSV_ZENOH_USERS``
    The listener's dictionary of accepted users (mode 0600, one ``user:password`` a line).

``hsv keygen --zenoh DIR`` writes a complete set (:mod:`hsv.keygen`). Every file is read and checked
when the process starts (:meth:`ZenohCredentials.from_env`): a missing, unreadable, corrupt, foreign
or group-readable file is one :class:`ZenohCredentialError` line naming the variable and the file, never
its content (``hsv`` exits with status 2). With credentials every endpoint must be ``tls/`` and the
session speaks nothing else (``transport/link/protocols``); without them a ``tls/`` endpoint is refused.
The zenoh configuration keys are those of eclipse-zenoh 1.x (``transport/link/tls/*``,
``transport/auth/usrpwd/*``), measured on loopback and across network namespaces
(``tests/test_zenoh_credentials.py``).
"""

from __future__ import annotations

import datetime
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from interfaces.errors import UsageError
from interfaces.input_files import read_private_file

ENV_CA: Final[str] = "HSV_ZENOH_CA"
ENV_CERT: Final[str] = "HSV_ZENOH_CERT"
ENV_KEY: Final[str] = "HSV_ZENOH_KEY"
ENV_USER: Final[str] = "HSV_ZENOH_USER"
ENV_PASSWORD_FILE: Final[str] = "HSV_ZENOH_PASSWORD_FILE"
ENV_USERS: Final[str] = "HSV_ZENOH_USERS"
CREDENTIAL_VARIABLES: Final[tuple[str, ...]] = (ENV_CA, ENV_CERT, ENV_KEY, ENV_USER, ENV_PASSWORD_FILE, ENV_USERS)
"""Every variable of a session's credentials; a process with none of them set (or all empty) is open."""

TLS_PREFIX: Final[str] = "tls/"
MAX_FILE_BYTES: Final[int] = 1 << 20
"""Largest credential file read (a certificate chain or a dictionary is a few kB)."""


class ZenohCredentialError(UsageError):
    """A credential variable or file that cannot be used; the message names it and never holds secrets."""


class ZenohConnectError(ConnectionError, RuntimeError):
    """A zenoh session that could not open (listen or connect), credentials refused included."""


def _read(var: str, path: Path, what: str, *, secret: bool) -> bytes:
    """The bytes of a regular file (secrets: accessible by the owner only), or a :class:`ZenohCredentialError`."""
    return read_private_file(path, f"{var}={path}", what, ZenohCredentialError, secret=secret, max_bytes=MAX_FILE_BYTES)


def _check_validity(var: str, path: Path, cert: Any, now: datetime.datetime) -> None:
    if cert.not_valid_after_utc < now:
        raise ZenohCredentialError(f"{var}={path}: certificate expired on {cert.not_valid_after_utc:%Y-%m-%d}")
    if cert.not_valid_before_utc > now:
        raise ZenohCredentialError(f"{var}={path}: certificate not valid before "
                                   f"{cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (check the clock)")


def _check_tls_files(ca_path: Path, cert_path: Path, key_path: Path) -> None:
    """Parse the CA, the certificate and the key; the certificate must be the CA's and the key its own."""
    from cryptography import x509
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives import serialization

    now = datetime.datetime.now(datetime.UTC)
    try:
        ca = x509.load_pem_x509_certificate(_read(ENV_CA, ca_path, "CA certificate", secret=False))
    except ValueError:
        raise ZenohCredentialError(f"{ENV_CA}={ca_path}: not a PEM certificate") from None
    try:
        is_ca = ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    except x509.ExtensionNotFound:
        is_ca = False
    if not is_ca:
        raise ZenohCredentialError(f"{ENV_CA}={ca_path}: not a CA certificate (no basicConstraints CA:TRUE)")
    _check_validity(ENV_CA, ca_path, ca, now)
    try:
        cert = x509.load_pem_x509_certificate(_read(ENV_CERT, cert_path, "certificate", secret=False))
    except ValueError:
        raise ZenohCredentialError(f"{ENV_CERT}={cert_path}: not a PEM certificate") from None
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature) as exc:
        raise ZenohCredentialError(f"{ENV_CERT}={cert_path}: not issued by the CA in {ENV_CA}={ca_path} "
                                   f"({type(exc).__name__})") from None
    _check_validity(ENV_CERT, cert_path, cert, now)
    try:
        key = serialization.load_pem_private_key(_read(ENV_KEY, key_path, "private key", secret=True), password=None)
    except TypeError:
        raise ZenohCredentialError(f"{ENV_KEY}={key_path}: the private key is encrypted (zenoh needs it in the "
                                   "clear; protect it by its mode)") from None
    except ValueError:
        raise ZenohCredentialError(f"{ENV_KEY}={key_path}: not a PEM private key") from None
    spki = serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    if key.public_key().public_bytes(*spki) != cert.public_key().public_bytes(*spki):
        raise ZenohCredentialError(f"{ENV_KEY}={key_path}: not the key of the certificate in {ENV_CERT}={cert_path}")


def _text(var: str, path: Path, data: bytes, what: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ZenohCredentialError(f"{var}={path}: {what} is not UTF-8 text") from None


def _check_user(var: str, user: str) -> None:
    if not user or ":" in user or any(c.isspace() for c in user):
        raise ZenohCredentialError(f"{var}: a user name must be non-empty, without ':' or white space")


def _read_password(path: Path) -> str:
    text = _text(ENV_PASSWORD_FILE, path, _read(ENV_PASSWORD_FILE, path, "password file", secret=True), "the password")
    password = text.removesuffix("\n").removesuffix("\r")
    if not password or "\n" in password or "\r" in password:
        raise ZenohCredentialError(f"{ENV_PASSWORD_FILE}={path}: the password file must hold one non-empty line")
    return password


def _check_users(path: Path) -> None:
    text = _text(ENV_USERS, path, _read(ENV_USERS, path, "user dictionary", secret=True), "the dictionary")
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        raise ZenohCredentialError(f"{ENV_USERS}={path}: the user dictionary is empty")
    for number, line in enumerate(lines, 1):
        user, sep, password = line.partition(":")
        if not sep or not user or not password or any(c.isspace() for c in user):
            raise ZenohCredentialError(f"{ENV_USERS}={path}: entry {number} is not user:password")


@dataclass(frozen=True)
class ZenohCredentials:
    """What one zenoh session presents and checks (module docstring); built by :meth:`from_env`.

    Parameters
    ----------
    ca_path, cert_path, key_path : Path
        The CA certificate, this process's certificate and its private key (PEM files).
    user, password : str
        The user/password this session presents when it connects ("" for none).
    users_path : Path or None
        The dictionary a listening session checks connecting users against.
    """

    ca_path: Path
    cert_path: Path
    key_path: Path
    user: str = ""
    password: str = field(default="", repr=False)
    users_path: Path | None = None

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> ZenohCredentials | None:
        """The credentials the ``HSV_ZENOH_*`` variables name, every file read and checked; None when none is set.

        Parameters
        ----------
        environ : mapping, optional
            The variables (``os.environ`` when omitted).

        Raises
        ------
        ZenohCredentialError
            A variable is missing from a set that needs it, or a file cannot be used.
        """
        env = os.environ if environ is None else environ
        values = {var: env.get(var, "").strip() for var in CREDENTIAL_VARIABLES}
        if not any(values.values()):
            return None
        missing = [var for var in (ENV_CA, ENV_CERT, ENV_KEY) if not values[var]]
        if missing:
            given = ", ".join(var for var, value in values.items() if value)
            raise ZenohCredentialError(f"{given} set but not {', '.join(missing)}: zenoh credentials are mutual TLS "
                                       "(a CA, this process's certificate and key), user/password on top")
        if bool(values[ENV_USER]) != bool(values[ENV_PASSWORD_FILE]):
            raise ZenohCredentialError(f"{ENV_USER} and {ENV_PASSWORD_FILE} go together (the user a connecting "
                                       "session presents, and the file of its password)")
        ca, cert, key = (Path(values[v]) for v in (ENV_CA, ENV_CERT, ENV_KEY))
        _check_tls_files(ca, cert, key)
        password = ""
        if values[ENV_USER]:
            _check_user(ENV_USER, values[ENV_USER])
            password = _read_password(Path(values[ENV_PASSWORD_FILE]))
        users = Path(values[ENV_USERS]) if values[ENV_USERS] else None
        if users is not None:
            _check_users(users)
        return cls(ca_path=ca.resolve(), cert_path=cert.resolve(), key_path=key.resolve(), user=values[ENV_USER],
                   password=password, users_path=None if users is None else users.resolve())

    def config_entries(self) -> dict[str, str]:
        """JSON5 entries (path -> value) of the session config: TLS only, mutual, names verified, usrpwd."""
        entries = {
            "transport/link/protocols": json.dumps(["tls"]),
            "transport/link/tls/root_ca_certificate": json.dumps(str(self.ca_path)),
            "transport/link/tls/listen_certificate": json.dumps(str(self.cert_path)),
            "transport/link/tls/listen_private_key": json.dumps(str(self.key_path)),
            "transport/link/tls/connect_certificate": json.dumps(str(self.cert_path)),
            "transport/link/tls/connect_private_key": json.dumps(str(self.key_path)),
            "transport/link/tls/enable_mtls": "true",
            "transport/link/tls/verify_name_on_connect": "true",
        }
        if self.user:
            entries["transport/auth/usrpwd/user"] = json.dumps(self.user)
            entries["transport/auth/usrpwd/password"] = json.dumps(self.password)
        if self.users_path is not None:
            entries["transport/auth/usrpwd/dictionary_file"] = json.dumps(str(self.users_path))
        return entries


def check_endpoints(credentials: ZenohCredentials | None, endpoints: tuple[str, ...]) -> None:
    """Refuse a plain endpoint with credentials (it would bypass them) and a ``tls/`` one without."""
    for endpoint in endpoints:
        tls = endpoint.startswith(TLS_PREFIX)
        if credentials is not None and not tls:
            raise ZenohCredentialError(f"zenoh endpoint {endpoint}: with {ENV_CA} set every endpoint must be "
                                       f"tls/HOST:PORT")
        if credentials is None and tls:
            raise ZenohCredentialError(f"zenoh endpoint {endpoint}: a tls/ endpoint needs {ENV_CA}, {ENV_CERT} and "
                                       f"{ENV_KEY}")


def open_session(entries: Mapping[str, str]) -> Any:
    """Open a zenoh session with these config entries (:func:`interfaces.topics.zenoh_config_entries`).

    Raises
    ------
    ZenohConnectError
        zenoh could not listen or connect (an address in use, nobody there, or the credentials refused):
        one line, zenoh's own reason included.
    """
    import zenoh

    conf = zenoh.Config()
    for key, value in entries.items():
        conf.insert_json5(key, value)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        reason = str(exc).split(" at /", 1)[0].strip() or type(exc).__name__  # zenoh appends its source paths
        hint = ""
        if "transport/link/tls/root_ca_certificate" in entries:
            hint = (" (with credentials: check that the peer's CA is this one, that this user is in its dictionary "
                    "and that the dialled address is in its certificate)")
        listen, connect = (json.loads(entries.get(f"{k}/endpoints", "[]")) for k in ("listen", "connect"))
        raise ZenohConnectError(f"zenoh session (listen {listen}, connect {connect}) did not open: "
                                f"{reason}{hint}") from None
