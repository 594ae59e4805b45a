"""TLS and user/password for a robot's Zenoh session (``link.security:`` in its YAML).

Why Zenoh's own mechanisms: the fleet's router (``platoon-router``) checks the
robot's client certificate (mutual TLS: the certificate's CN is the robot id)
and its user/password, then applies access-control rules per subject
(:mod:`agent.link.router_config`). The robot side only has to present them, which is
what :func:`apply_security` configures (zenoh 1.x keys
``transport/link/tls/*`` and ``transport/auth/usrpwd/*``).

Measured with eclipse-zenoh 1.10.2 against a router with mutual TLS and a
usrpwd dictionary: a session without a certificate, with one of another CA,
over plain tcp, without credentials or with a wrong password cannot open
(``zenoh.open`` of a client raises at once, < 0.1 s on loopback).

The password is never in the YAML: ``password_file`` names a file whose first
line is the password (``chmod 600``, owned by the agent's user). That file and
the private key are refused when anyone may read them (the same rule ssh
applies to keys): a readable key is a copied robot identity.

All fields are optional and off by default; the section is used only by robots
of a secure fleet (``configs/secure/``, docs/deploy.md).
"""

from __future__ import annotations

import json
import os
import stat
from dataclasses import dataclass

import zenoh


@dataclass
class SecurityConfig:
    """The ``link.security`` section.

    ``root_ca``: the fleet CA (PEM) that signed the router's certificate; it
    turns TLS on (every endpoint must then be ``tls/``). ``certificate`` /
    ``private_key``: this robot's client certificate (CN = robot id) and key,
    for mutual TLS. ``verify_name``: check that the router's certificate names
    the host in the endpoint (its subjectAltName); leave on, turn off only for
    a router reached by an address its certificate does not list.
    ``username`` / ``password_file``: Zenoh user/password authentication.
    """

    root_ca: str = ""
    certificate: str = ""
    private_key: str = ""
    verify_name: bool = True
    username: str = ""
    password_file: str = ""

    @property
    def tls(self) -> bool:
        return bool(self.root_ca)

    @property
    def enabled(self) -> bool:
        return self.tls or bool(self.username)

    def validate(self) -> None:
        if (self.certificate or self.private_key) and not self.root_ca:
            raise ValueError(
                "root_ca: a client certificate needs the fleet CA to verify the router"
            )
        if bool(self.certificate) != bool(self.private_key):
            missing = "private_key" if self.certificate else "certificate"
            raise ValueError(f"{missing}: certificate and private_key go together")
        for name in ("root_ca", "certificate"):
            _readable_file(name, getattr(self, name))
        _readable_file("private_key", self.private_key, secret=True)
        if bool(self.username) != bool(self.password_file):
            missing = "password_file" if self.username else "username"
            raise ValueError(f"{missing}: username and password_file go together")
        if self.username and (
            ":" in self.username or not self.username.isprintable() or self.username.strip() == ""
        ):
            raise ValueError("username: printable, without ':' (the router's user:password file)")
        if self.password_file:
            _readable_file("password_file", self.password_file, secret=True)
            if not read_password(self.password_file):
                raise ValueError(f"password_file: {self.password_file} has an empty first line")


def _readable_file(name: str, path: str, secret: bool = False) -> None:
    if not path:
        return
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"{name}: {path}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{name}: {path} is not a regular file")
    if not os.access(path, os.R_OK):
        raise ValueError(f"{name}: {path} is not readable by this user")
    if secret and st.st_mode & (stat.S_IROTH | stat.S_IWOTH):
        raise ValueError(f"{name}: {path} is world-readable or -writable (chmod 600 {path})")


def read_password(path: str) -> str:
    """The first line of ``path`` without its line end (the rest is ignored)."""
    with open(path, encoding="utf-8") as f:
        return f.readline().rstrip("\r\n")


def apply_security(c: zenoh.Config, sec: SecurityConfig) -> None:
    """Insert the TLS and usrpwd keys of ``sec`` into ``c``; nothing if it is off.

    With TLS on, ``transport/link/protocols`` is set to ``["tls"]`` so a typo'd
    ``tcp/`` endpoint fails instead of silently connecting in clear text, and
    ``close_link_on_expiration`` closes the link when a certificate expires
    rather than keeping an expired identity connected.
    """
    sec.validate()
    if sec.tls:
        tls = {
            "root_ca_certificate": sec.root_ca,
            "verify_name_on_connect": sec.verify_name,
            "close_link_on_expiration": True,
        }
        if sec.certificate:
            tls |= {
                "enable_mtls": True,
                "connect_certificate": sec.certificate,
                "connect_private_key": sec.private_key,
            }
        for key, value in tls.items():
            c.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
        c.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    if sec.username:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(sec.username))
        c.insert_json5(
            "transport/auth/usrpwd/password", json.dumps(read_password(sec.password_file))
        )
