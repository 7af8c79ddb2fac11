"""Router configuration: authentication and the access control that guards the override.

Pure functions from the router's settings to a zenoh configuration (a dict). The rule that
matters (DESIGN.md invariant 4): only the safety identities may put on
`hrc/*/safety/override`; every identity may read it and use the rest of the `hrc` bus.
Access control denies by default, so an identity the dictionary gains later gets no
override permission by accident, and a key expression nobody listed is refused.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from common import keys

# Everything but the override, written as the key expressions the ACL allows.
BUS_KEY_EXPRS = (
    f"{keys.ROOT}/*/sensors/**",
    f"{keys.ROOT}/*/robot/**",
    f"{keys.ROOT}/*/perception/**",
    f"{keys.ROOT}/*/prediction/**",
    f"{keys.ROOT}/*/sim/**",
    f"{keys.ROOT}/*/@alive/**",
    f"{keys.ROOT}/*/*/*/status",
)
_ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


class CredentialsError(ValueError):
    """A credentials dictionary that cannot be used."""


def read_identities(dictionary_file: Path) -> list[str]:
    """User names of a zenoh usrpwd dictionary (`user:password` per line)."""
    try:
        lines = dictionary_file.read_text().splitlines()
    except OSError as exc:
        raise CredentialsError(f"cannot read {dictionary_file}: {exc.strerror}") from None
    users = []
    for number, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user.strip() or not password:
            raise CredentialsError(f"{dictionary_file}:{number}: expected user:password")
        users.append(user.strip())
    if not users:
        raise CredentialsError(f"{dictionary_file} lists no identity")
    return users


def access_control(identities: Iterable[str], safety_identities: Iterable[str]) -> dict[str, Any]:
    everyone = sorted(set(identities))
    safety = sorted(set(safety_identities) & set(everyone))
    if not safety:
        raise CredentialsError("no safety identity in the credentials: nobody could move the robot")
    override = keys.any_cell_override()
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "bus",
                "messages": _ALL_MESSAGES,
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": list(BUS_KEY_EXPRS),
            },
            {
                "id": "override_subscribe",
                "messages": ["declare_subscriber"],
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": [override],
            },
            {
                # Anyone may watch the override: the egress put is its delivery to them.
                "id": "override_deliver",
                "messages": ["put"],
                "flows": ["egress"],
                "permission": "allow",
                "key_exprs": [override],
            },
            {
                "id": "override_write",
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": [override],
            },
        ],
        "subjects": [
            {"id": "services", "usernames": everyone},
            {"id": "safety", "usernames": safety},
        ],
        "policies": [
            {
                "id": "services_use_the_bus",
                "rules": ["bus", "override_subscribe", "override_deliver"],
                "subjects": ["services"],
            },
            {"id": "only_safety_commands", "rules": ["override_write"], "subjects": ["safety"]},
        ],
    }


def router_config(
    *,
    listen: list[str],
    connect: list[str],
    dictionary_file: Path | None,
    safety_identities: Iterable[str],
    user: str | None,
    password: str | None,
    tls_certificate: Path | None,
    tls_private_key: Path | None,
    tls_root_ca: Path | None,
) -> dict[str, Any]:
    """The whole zenoh configuration of a router."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
    }
    transport: dict[str, Any] = {}
    if dictionary_file is not None:
        usrpwd: dict[str, Any] = {"dictionary_file": str(dictionary_file)}
        if user is not None and password is not None:
            usrpwd |= {"user": user, "password": password}
        transport["auth"] = {"usrpwd": usrpwd}
        config["access_control"] = access_control(
            read_identities(dictionary_file), safety_identities
        )
    tls = _tls(tls_certificate, tls_private_key, tls_root_ca)
    if tls:
        transport["link"] = {"tls": tls}
    if transport:
        config["transport"] = transport
    return config


def _tls(certificate: Path | None, key: Path | None, root_ca: Path | None) -> dict[str, str]:
    if (certificate is None) != (key is None):
        raise CredentialsError("TLS needs both --tls-certificate and --tls-private-key")
    tls = {}
    if certificate is not None and key is not None:
        tls |= {"listen_certificate": str(certificate), "listen_private_key": str(key)}
    if root_ca is not None:
        tls["root_ca_certificate"] = str(root_ca)
    return tls
