"""Router configuration: authentication and the access control that guards the bus.

Pure functions from the router's settings to a zenoh configuration (a dict). The rule that
matters most (DESIGN.md invariant 4): only the safety identities may put on
`hrc/*/safety/override`. Beyond it, each identity may publish only its own service's
streams, so no process can forge the safety FIS's inputs (frames, robot state, clusters)
either. Access control denies by default, so an identity the dictionary gains later gets
nothing by accident, and a key expression nobody listed is refused.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from common import keys

_READ = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
# What the router forwards to others: samples, replies and the declarations behind them.
_DELIVER = ["put", "delete", "reply", "liveliness_token", "declare_queryable"]


class CredentialsError(ValueError):
    """A credentials dictionary that cannot be used."""


def read_identities(dictionary_file: Path) -> list[str]:
    """User names of a zenoh usrpwd dictionary (`user:password` per line), read as zenoh
    reads it: every line is an identity, so a comment or blank line is refused here with its
    line number (zenoh refuses the file without one, and reads `#user:pw` as a user
    `#user` who can log in)."""
    try:
        lines = dictionary_file.read_text().splitlines()
    except OSError as exc:
        raise CredentialsError(f"cannot read {dictionary_file}: {exc.strerror}") from None
    users = []
    for number, line in enumerate(lines, 1):
        where = f"{dictionary_file}:{number}"
        if not line.strip() or line.lstrip().startswith("#"):
            raise CredentialsError(f"{where}: a blank or comment line (zenoh takes every line "
                                   "as user:password; remove it)")  # fmt: skip
        user, sep, password = line.partition(":")
        if not sep or not user.strip() or not password:
            raise CredentialsError(f"{where}: expected user:password")
        if user.strip() in users:
            raise CredentialsError(f"{where}: {user.strip()} is listed twice")
        users.append(user.strip())
    if not users:
        raise CredentialsError(f"{dictionary_file} lists no identity")
    return users


def access_control(identities: Iterable[str], safety_identities: Iterable[str]) -> dict[str, Any]:
    """Deny by default; everyone reads; each identity writes only its own streams.

    An identity named like a service (`workcell_sim`, `robot_bridge`, ...) may put on that
    service's outputs (`keys.OUTPUTS`), hold its liveliness token and answer its status; the
    safety identities alone may put on the override. Any other identity (an observer, a
    dashboard) only reads.
    """
    everyone = sorted(set(identities))
    safety = sorted(set(safety_identities) & set(everyone))
    if not safety:
        raise CredentialsError("no safety identity in the credentials: nobody could move the robot")
    rules = [
        _rule("read", _READ, ["ingress", "egress"], keys.EVERYTHING),
        _rule("deliver", _DELIVER, ["egress"], keys.EVERYTHING),
        _rule("command_the_robot", ["put"], ["ingress"], [keys.any_cell_override()]),
    ]
    subjects = [{"id": "everyone", "usernames": everyone}, {"id": "safety", "usernames": safety}]
    policies = [
        {"id": "everyone_reads", "rules": ["read", "deliver"], "subjects": ["everyone"]},
        {"id": "only_safety_commands", "rules": ["command_the_robot"], "subjects": ["safety"]},
    ]
    for identity in everyone:
        own = _own_rules(identity, identity in safety)
        if not own:
            continue  # a read-only identity (observer, dashboard)
        rules += own
        subjects.append({"id": f"id_{identity}", "usernames": [identity]})
        policies.append(
            {"id": f"{identity}_writes", "rules": [r["id"] for r in own],
             "subjects": [f"id_{identity}"]}
        )  # fmt: skip
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _own_rules(identity: str, is_safety: bool) -> list[dict[str, Any]]:
    service = "safety_fis" if is_safety else identity
    if service not in keys.SERVICES:
        return []
    rules = [
        _rule(f"{identity}_alive", ["liveliness_token"], ["ingress"],
              [keys.any_cell_alive(service)]),
        _rule(f"{identity}_status", ["declare_queryable", "reply"], ["ingress"],
              [keys.any_cell_status(service)]),
    ]  # fmt: skip
    outputs = keys.OUTPUTS.get(service, ())
    if outputs:
        rules.append(
            _rule(f"{identity}_outputs", ["put", "declare_queryable", "reply"], ["ingress"],
                  outputs)
        )  # fmt: skip
    return rules


def _rule(rule_id: str, messages: list[str], flows: list[str], key_exprs) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": list(flows),
        "permission": "allow",
        "key_exprs": list(key_exprs),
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
