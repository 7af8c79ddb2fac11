"""The cell launcher: run the demo, run the cell, write credentials, check health.

python -m launcher demo      # router + every service + a short scenario + a summary
python -m launcher run       # router + every service until Ctrl-C
python -m launcher secrets DIR
python -m launcher health --service robot_bridge   (container health check)
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from common.runtime import configure_logging
from common.settings import seconds_argument


def _is_port(text: str) -> bool:
    return text.isdigit() and 0 < int(text) < 65536


def _host_port(text: str) -> str:
    host, _, port = text.rpartition(":")
    if not host or not _is_port(port):
        raise argparse.ArgumentTypeError(f"not HOST:PORT: {text!r}")
    return text


def _port(text: str) -> int:
    if not _is_port(text):
        raise argparse.ArgumentTypeError(f"not a port (1-65535): {text!r}")
    return int(text)


def _demo(args: argparse.Namespace) -> int:
    from launcher.demo import run_demo

    return run_demo(
        duration_s=args.duration, out_dir=args.out, cell=args.cell, seed=args.seed, auth=args.auth
    )


def _run(args: argparse.Namespace) -> int:
    from launcher.demo import run_cell

    return run_cell(out_dir=args.out, cell=args.cell, seed=args.seed, auth=args.auth,
                    port=args.port)  # fmt: skip


def _secrets(args: argparse.Namespace) -> int:
    from launcher.demo import IDENTITIES
    from launcher.supervisor import Credentials

    try:
        credentials = Credentials(args.folder, IDENTITIES).write()
    except OSError as error:
        sys.stderr.write(f"python -m launcher secrets: cannot write to {args.folder}: {error}\n")
        return 1
    sys.stdout.write(f"wrote {credentials.dictionary} and one password file per identity\n")
    return 0


def _health(args: argparse.Namespace) -> int:
    """0 healthy, 1 unhealthy (the reason on stderr: container health logs show it), 2 for a
    check that cannot be made as asked."""
    from launcher import health

    if args.tcp:
        if health.tcp_alive(args.tcp):
            return 0
        return _unhealthy(f"nothing accepts connections on {args.tcp}")
    from common import keys
    from common.settings import ServiceSettings, load_settings

    if args.service not in keys.SERVICES:
        return _refuse(f"no service {args.service!r}: one of {', '.join(keys.SERVICES)}")
    argv = [*(["--cell", args.cell] if args.cell else []),
            *(["--connect", args.connect] if args.connect else [])]  # fmt: skip
    settings = load_settings(ServiceSettings, argv, "python -m launcher health", "")
    try:
        verdict = health.service_health(settings, args.service)
    except ValueError as error:  # the connection settings (endpoint, identity) are incomplete
        return _refuse(str(error))
    return 0 if verdict is None else _unhealthy(verdict)


def _unhealthy(reason: str) -> int:
    sys.stderr.write(f"unhealthy: {reason}\n")
    return 1


def _refuse(reason: str) -> int:
    sys.stderr.write(f"python -m launcher health: error: {reason}\n")
    return 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m launcher",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name, fn, text in (
        ("demo", _demo, "start the cell, run a short scenario, print and write a summary"),
        ("run", _run, "start the cell and supervise it until Ctrl-C"),
    ):
        p = sub.add_parser(name, help=text, description=text)
        p.add_argument("--cell", default="cell1", help="cell name (default cell1)")
        p.add_argument("--seed", type=int, default=1, help="scenario seed (default 1)")
        p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
        p.add_argument(
            "--no-auth",
            dest="auth",
            action="store_false",
            help="run the router open, without authentication and access control",
        )
        if name == "run":
            p.add_argument("--port", type=_port, default=7447,
                           help="the router's loopback port (default 7447)")  # fmt: skip
        if name == "demo":
            p.add_argument(
                "--duration",
                type=seconds_argument,
                default=20.0,
                help="scenario length in seconds (default 20)",
            )
        p.set_defaults(fn=fn)
    p = sub.add_parser("secrets", help="write a credentials dictionary and password files")
    p.add_argument("folder", type=Path)
    p.set_defaults(fn=_secrets)
    p = sub.add_parser("health", help="exit 0 when healthy (container health check)")
    group = p.add_mutually_exclusive_group(required=True)
    group.add_argument("--tcp", metavar="HOST:PORT", type=_host_port,
                       help="check that a port accepts connections")  # fmt: skip
    group.add_argument("--service", help="check this host's instance of a service is alive")
    p.add_argument("--cell", help="the service's cell (default: HRC_CELL)")
    p.add_argument("--connect", help="router endpoint (default: HRC_CONNECT); the identity "
                   "comes from HRC_USER and HRC_PASSWORD_FILE")  # fmt: skip
    p.set_defaults(fn=_health)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    configure_logging("INFO" if args.command in ("demo", "run") else "WARNING")
    logging.getLogger("launcher").debug("command %s", args.command)
    return args.fn(args)


if __name__ == "__main__":
    raise SystemExit(main())
