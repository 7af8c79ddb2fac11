"""The cell's zenoh router: routes, authenticates, and enforces who may command the robot.

Consumes nothing and produces nothing of its own: it carries every other service's traffic.
Started with `--auth-dictionary FILE` it requires user/password authentication and turns on
access control, so that only the safety identities may put on `hrc/*/safety/override`.
Started without (the bare contract command) it runs open for development and warns.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
from collections.abc import Sequence
from pathlib import Path

import zenoh
from pydantic import Field

from common import keys
from common.runtime import configure_logging
from common.settings import EndpointList, ServiceSettings, exit_with_error, load_settings
from services.router.access import CredentialsError, router_config

log = logging.getLogger("services.router")
PROG = "python -m services.router"


class RouterSettings(ServiceSettings):
    listen: EndpointList = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"],
        description="Endpoints the router listens on, comma-separated.",
    )
    auth_dictionary: Path | None = Field(
        None,
        description="user:password file; when given, authentication and access control are on.",
    )
    safety_identities: EndpointList = Field(
        default_factory=lambda: ["safety_fis"],
        description="Identities allowed to put on hrc/*/safety/override, comma-separated.",
    )
    tls_certificate: Path | None = Field(None, description="TLS certificate of the router.")
    tls_private_key: Path | None = Field(None, description="TLS private key of the router.")


def build_config(settings: RouterSettings) -> dict:
    return router_config(
        listen=settings.listen,
        connect=settings.connect,
        dictionary_file=settings.auth_dictionary,
        safety_identities=settings.safety_identities,
        user=settings.user,
        password=settings.resolved_password(),
        tls_certificate=settings.tls_certificate,
        tls_private_key=settings.tls_private_key,
        tls_root_ca=settings.tls_root_ca,
    )


def main(argv: Sequence[str] | None = None) -> int:
    settings = load_settings(RouterSettings, argv, PROG, __doc__ or "")
    configure_logging(settings.log_level)
    try:
        config = build_config(settings)
    except CredentialsError as exc:
        exit_with_error(PROG, str(exc))
    if settings.auth_dictionary is None:
        log.warning(
            "router runs OPEN (no --auth-dictionary): any process may command the robot; "
            "for development only"
        )
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        log.info("%s received, stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError as exc:
        exit_with_error(PROG, f"cannot start the router: {exc}")
    with session:
        token = session.liveliness().declare_token(
            keys.alive(settings.cell, "router", settings.instance)
        )
        acl = "on" if "access_control" in config else "off"
        log.info("router listening on %s (access control %s)", settings.listen, acl)
        stop.wait()
        token.undeclare()
    log.info("router stopped")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
