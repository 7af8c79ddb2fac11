"""Zenoh sessions in the three ways the system uses them.

- isolated: a peer with no endpoints and no scouting, the in-memory bus of the tests; every
  service of a test shares one such session.
- peer: a peer that listens and connects where told (multicast scouting stays off so a
  cell never joins a neighbour's bus by accident).
- client: a client of a router, the deployed form, with the user/password and TLS settings
  the router asks for.
"""

from __future__ import annotations

import json
import logging
from typing import Any, Literal

import zenoh

from common.settings import ServiceSettings

log = logging.getLogger(__name__)
SessionMode = Literal["isolated", "peer", "client"]


def isolated_config() -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(_base("peer", [], [])))


def config_from_settings(settings: ServiceSettings) -> zenoh.Config:
    """The zenoh configuration a service's settings ask for."""
    if settings.mode == "client" and not settings.connect:
        raise ValueError("client mode needs --connect (HRC_CONNECT) with the router's endpoint")
    values = _base(settings.mode, settings.connect, settings.listen)
    password = settings.resolved_password()
    if settings.user is not None or password is not None:
        if settings.user is None or password is None:
            raise ValueError("authentication needs both --user and a password")
        values["transport"] = {"auth": {"usrpwd": {"user": settings.user, "password": password}}}
    if settings.tls_root_ca is not None:
        tls = {"root_ca_certificate": str(settings.tls_root_ca)}
        values.setdefault("transport", {})["link"] = {"tls": tls}
    return zenoh.Config.from_json5(json.dumps(values))


def _base(mode: str, connect: list[str], listen: list[str]) -> dict[str, Any]:
    return {
        "mode": mode,
        "connect": {"endpoints": list(connect)},
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": mode == "peer"}},
    }


def open_session(settings: ServiceSettings | None) -> zenoh.Session:
    """Open a session from settings, or an isolated one when settings is None."""
    config = isolated_config() if settings is None else config_from_settings(settings)
    where = "isolated" if settings is None else f"{settings.mode} {settings.connect}"
    log.debug("opening zenoh session (%s)", where)
    return zenoh.open(config)
