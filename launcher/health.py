"""Health checks for containers: a TCP port, or a service's liveliness token on this host."""

from __future__ import annotations

import socket

import zenoh

from common import keys
from common.session import open_session
from common.settings import ServiceSettings


def tcp_alive(address: str, timeout_s: float = 2.0) -> bool:
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def service_health(settings: ServiceSettings, service: str, timeout_s: float = 3.0) -> str | None:
    """None when an instance of `service` started on this host holds its liveliness token,
    else why not.

    Instances are named `{host}-{pid}` by default, so the check matches this host's prefix
    and a replica cannot pass for another. Incomplete connection settings raise ValueError.
    """
    host_prefix = settings.instance.rsplit("-", 1)[0]
    selector = keys.alive_on_host(settings.cell, service, host_prefix)
    try:
        session = open_session(settings)
    except zenoh.ZError as error:
        return f"cannot reach the router at {', '.join(settings.connect)} ({error})"
    with session:
        replies = session.liveliness().get(selector, timeout=timeout_s)
        if any(isinstance(r.ok, zenoh.Sample) for r in replies):
            return None
    return f"no {service} of host {host_prefix} alive in cell {settings.cell}"
