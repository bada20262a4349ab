"""``hsv keygen --zenoh DIR``: a complete set of zenoh credentials (mutual TLS and user/password).

Written into ``DIR`` (created mode 0700 when missing); secrets mode 0600, never printed:

=================  ======  ==========================================================================
``ca.crt``         0644    the certificate authority every host trusts (``HSV_ZENOH_CA``)
``server.crt``     0644    the listener's certificate (the router's, or a listening peer's): its subject
                           alternative names are the ``--zenoh-host`` names and addresses the others dial
``server.key``     0600    its private key
``client.crt``     0644    the certificate of the sessions that connect (controller, bridge, relay)
``client.key``     0600    its private key
``users``          0600    the listener's user dictionary (``HSV_ZENOH_USERS``: ``user:password``)
``password``       0600    the connecting sessions' password (``HSV_ZENOH_PASSWORD_FILE``)
=================  ======  ==========================================================================

Keys are ECDSA P-256, certificates SHA-256 signed. The CA's private key is not kept: it signs the two
certificates and is dropped, so nobody can issue another certificate of this CA; a new host name or a
rotation is a new set (``--force``), given to every host. Each set is checked as the processes check
it (:meth:`interfaces.zenoh_auth.ZenohCredentials.from_env`) before ``hsv keygen`` reports success.
"""

from __future__ import annotations

import datetime
import hashlib
import ipaddress
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from hsv.secret_files import write_file
from interfaces.errors import UsageError
from interfaces.zenoh_auth import (
    ENV_CA,
    ENV_CERT,
    ENV_KEY,
    ENV_PASSWORD_FILE,
    ENV_USER,
    ENV_USERS,
    ZenohCredentialError,
    ZenohCredentials,
)

FILES: Final[dict[str, int]] = {"ca.crt": 0o644, "server.crt": 0o644, "server.key": 0o600, "client.crt": 0o644,
                                "client.key": 0o600, "users": 0o600, "password": 0o600}
"""The files of a set and their modes."""
DEFAULT_HOSTS: Final[tuple[str, ...]] = ("localhost", "127.0.0.1")
DEFAULT_USER: Final[str] = "hsv"
DEFAULT_DAYS: Final[int] = 365
PASSWORD_BYTES: Final[int] = 24
"""Random bytes of the generated password (URL-safe base64: 32 characters)."""
CLOCK_SKEW_S: Final[float] = 3600.0
"""Certificates are valid from this long before they are made (hosts' clocks a little behind)."""


@dataclass(frozen=True)
class ZenohKeySet:
    """What :func:`write_zenoh_credentials` wrote (no secret in it)."""

    directory: Path
    hosts: tuple[str, ...]
    user: str
    ca_fingerprint: str
    """SHA-256 of the CA certificate (DER), hex: compare it across hosts."""
    not_after: datetime.datetime


def listener_env(directory: Path) -> dict[str, str]:
    """The ``HSV_ZENOH_*`` variables of the listening process (router or listening peer) for a set in ``directory``."""
    return {ENV_CA: str(directory / "ca.crt"), ENV_CERT: str(directory / "server.crt"),
            ENV_KEY: str(directory / "server.key"), ENV_USERS: str(directory / "users")}


def connector_env(directory: Path, user: str = DEFAULT_USER) -> dict[str, str]:
    """The ``HSV_ZENOH_*`` variables of a connecting process (controller, bridge, relay) for a set in ``directory``."""
    return {ENV_CA: str(directory / "ca.crt"), ENV_CERT: str(directory / "client.crt"),
            ENV_KEY: str(directory / "client.key"), ENV_USER: user, ENV_PASSWORD_FILE: str(directory / "password")}


def _name(common_name: str) -> Any:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _alt_names(hosts: tuple[str, ...]) -> list[Any]:
    from cryptography import x509

    names: list[Any] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def _certificate(subject: str, key: Any, issuer: Any, issuer_key: Any, days: int, *, ca: bool,
                 hosts: tuple[str, ...] = ()) -> Any:
    """A certificate of ``key`` signed by ``issuer_key`` (a CA when ``ca``; SANs ``hosts``)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    now = datetime.datetime.now(datetime.UTC)
    usage = dict(digital_signature=True, content_commitment=False, key_encipherment=False, data_encipherment=False,
                 key_agreement=False, key_cert_sign=ca, crl_sign=ca, encipher_only=False, decipher_only=False)
    builder = (x509.CertificateBuilder()
               .subject_name(_name(subject)).issuer_name(issuer).public_key(key.public_key())
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(seconds=CLOCK_SKEW_S))
               .not_valid_after(now + datetime.timedelta(days=days))
               .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
               .add_extension(x509.KeyUsage(**usage), critical=True)
               .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False))
    if not ca:
        builder = (builder
                   .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(issuer_key.public_key()),
                                  critical=False)
                   .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                         ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False))
        if hosts:
            builder = builder.add_extension(x509.SubjectAlternativeName(_alt_names(hosts)), critical=False)
    return builder.sign(issuer_key, hashes.SHA256())


def check_zenoh_credentials(directory: Path, user: str = DEFAULT_USER) -> None:
    """Check a set in ``directory`` as the listener and a connector will (:class:`ZenohCredentialError`)."""
    ZenohCredentials.from_env(listener_env(directory))
    ZenohCredentials.from_env(connector_env(directory, user))


def _check_hosts(hosts: tuple[str, ...]) -> None:
    for host in hosts:
        try:
            ipaddress.ip_address(host)
        except ValueError:
            labels = host.rstrip(".").split(".")
            if not host or not all(lab and len(lab) <= 63 and lab.replace("-", "").isalnum() for lab in labels):
                raise UsageError(f"--zenoh-host {host!r}: not a host name or an IP address") from None


def write_zenoh_credentials(directory: str | os.PathLike[str], *, hosts: tuple[str, ...] = DEFAULT_HOSTS,
                            user: str = DEFAULT_USER, days: int = DEFAULT_DAYS, force: bool = False) -> ZenohKeySet:
    """Write a new set of zenoh credentials into ``directory`` (module docstring) and check it.

    Parameters
    ----------
    directory : path-like
        Created (mode 0700) when missing.
    hosts : tuple of str
        Host names and IP addresses the listener is dialled at (its certificate's subject alternative names).
    user : str
        The user name of the connecting sessions.
    days : int
        Validity of the certificates.
    force : bool
        Replace the files of an existing set.

    Raises
    ------
    UsageError
        A file of the set exists (without ``force``), a host or the user is invalid, or a file cannot be written.
    """
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    out = Path(directory)
    hosts = tuple(dict.fromkeys(hosts))
    if not hosts:
        raise UsageError("--zenoh-host: at least one host name or address of the listener")
    _check_hosts(hosts)
    if not user or ":" in user or any(c.isspace() for c in user):
        raise UsageError(f"--zenoh-user {user!r}: a user name must be non-empty, without ':' or white space")
    if days < 1:
        raise UsageError(f"--zenoh-days must be at least 1, got {days}")
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: exists and is not a directory (--zenoh wants a directory)")
    if not force and (present := [name for name in FILES if (out / name).exists()]):
        raise UsageError(f"{out}: already holds {', '.join(present)}; refusing to overwrite credentials "
                         "(use --force for a new set)")
    try:
        out.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out}: cannot create the directory: {exc.strerror}") from None

    pem = serialization.Encoding.PEM
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_cert = _certificate("hsv-slpv zenoh CA", ca_key, _name("hsv-slpv zenoh CA"), ca_key, days, ca=True)
    files: dict[str, bytes] = {"ca.crt": ca_cert.public_bytes(pem)}
    for role, role_hosts in (("server", hosts), ("client", ())):
        key = ec.generate_private_key(ec.SECP256R1())
        cert = _certificate(f"hsv-slpv zenoh {role}", key, ca_cert.subject, ca_key, days, ca=False, hosts=role_hosts)
        files[f"{role}.crt"] = cert.public_bytes(pem)
        files[f"{role}.key"] = key.private_bytes(pem, serialization.PrivateFormat.PKCS8,
                                                 serialization.NoEncryption())
    password = secrets.token_urlsafe(PASSWORD_BYTES)
    files["users"] = f"{user}:{password}\n".encode()
    files["password"] = f"{password}\n".encode()
    try:
        for name, mode in FILES.items():
            write_file(out / name, files[name], mode, force=force)
    except FileExistsError as exc:
        raise UsageError(f"{exc.filename}: already exists; refusing to overwrite credentials (use --force)") from None
    except OSError as exc:
        raise UsageError(f"{out}: cannot write zenoh credentials: {exc.strerror}") from None
    try:
        check_zenoh_credentials(out, user)
    except ZenohCredentialError as exc:
        raise UsageError(str(exc)) from None
    return ZenohKeySet(directory=out, hosts=hosts, user=user,
                       ca_fingerprint=hashlib.sha256(ca_cert.public_bytes(serialization.Encoding.DER)).hexdigest(),
                       not_after=ca_cert.not_valid_after_utc)
