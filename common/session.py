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
import threading
import time
from typing import Any, Literal

import zenoh

from common.settings import ServiceSettings

log = logging.getLogger(__name__)
SessionMode = Literal["isolated", "peer", "client"]


def isolated_config() -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(_base("peer", [], [])))


def config_from_settings(settings: ServiceSettings) -> zenoh.Config:
    """The zenoh configuration a service's settings ask for."""
    return zenoh.Config.from_json5(json.dumps(_values(settings)))


def _values(settings: ServiceSettings) -> dict[str, Any]:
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
    return values


def _base(mode: str, connect: list[str], listen: list[str]) -> dict[str, Any]:
    return {
        "mode": mode,
        "connect": {"endpoints": list(connect)},
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": mode == "peer"}},
    }


class SessionStopped(Exception):
    """Asked to stop while still waiting for the router."""


def open_session(
    settings: ServiceSettings | None,
    stop: threading.Event | None = None,
    retry_s: float = 0.5,
) -> zenoh.Session:
    """Open a session from settings, or an isolated one when settings is None.

    With a `stop` event, a router that is not up yet (or not reachable) is waited for, since
    no service may assume another is running: the attempt is retried every `retry_s` until it
    succeeds or `stop` is set (then `SessionStopped`). Without one, the first error raises.
    """
    if settings is None:
        return zenoh.open(isolated_config())
    config_json = json.dumps(_values(settings))
    started = time.monotonic()
    last_report = -1e9
    while True:
        try:
            session = zenoh.open(zenoh.Config.from_json5(config_json))
        except zenoh.ZError as exc:
            if stop is None:
                raise
            if time.monotonic() - last_report > 10.0:
                log.warning(
                    "cannot reach %s (%s); retrying every %.1f s (wrong credentials also "
                    "look like this: check the router's log)", settings.connect,
                    str(exc).split(" at ")[0], retry_s,
                )  # fmt: skip
                last_report = time.monotonic()
            if stop.wait(retry_s):
                raise SessionStopped from None
            continue
        if time.monotonic() - started > 1.0:
            log.info("connected to %s", settings.connect)
        return session
