"""The cell's zenoh router: routes, authenticates, and enforces who may command the robot.

Consumes nothing and produces nothing of its own: it carries every other service's traffic.
Started with `--auth-dictionary FILE` it requires user/password authentication and turns on
access control, so that only the safety identities may put on `hrc/*/safety/override`.
Started without (the bare contract command) it runs open for development and warns.
"""

from __future__ import annotations

from common.signals import exit_cleanly_on_signals, ignore_signals_while_exiting

exit_cleanly_on_signals()

import json  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import threading  # noqa: E402
from collections.abc import Sequence  # noqa: E402

import zenoh  # noqa: E402

from common import keys  # noqa: E402
from common.runtime import configure_logging  # noqa: E402
from common.settings import exit_with_error, load_settings  # noqa: E402
from services.router.access import CredentialsError, router_config  # noqa: E402
from services.router.settings import RouterSettings  # noqa: E402

log = logging.getLogger("services.router")
PROG = "python -m services.router"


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

    signalled = []

    def on_signal(signum: int, _frame: object) -> None:
        # Re-entered by a second signal, Event.set would deadlock on its own lock.
        if signalled:
            return
        signalled.append(signum)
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
        # Wake up now and then: a signal may be delivered to one of zenoh's threads, and
        # Python runs its handler only when the main thread executes again.
        while not stop.wait(0.2):
            pass
        token.undeclare()
    log.info("router stopped")
    ignore_signals_while_exiting()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
