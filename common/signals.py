"""Early signal handling for service processes.

A service imports numpy, zenoh and more before its runtime installs the real handlers; a
SIGTERM in that second would kill it with -15. Installed first thing in `__main__`, these
handlers make such an early stop a clean exit with code 0 (nothing has started yet).
"""

from __future__ import annotations

import faulthandler
import signal


def _exit_now(signum: int, _frame: object) -> None:
    raise SystemExit(0)


def exit_cleanly_on_signals() -> None:
    signal.signal(signal.SIGTERM, _exit_now)
    signal.signal(signal.SIGINT, _exit_now)
    # A supervisor that finds a process hung sends SIGUSR1 first: every thread's stack goes
    # to the log, so the cause is named before the process is killed.
    faulthandler.register(signal.SIGUSR1, all_threads=True)


def ignore_signals_while_exiting() -> None:
    """After a clean stop: a second SIGTERM (a supervisor's, after a Ctrl-C) must not turn the
    exit into a kill while the interpreter shuts down."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
