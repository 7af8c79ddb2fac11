"""TLS where certificates are configured: the router on tls/, services verifying its CA."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest
import zenoh

from common import keys
from launcher.health import tcp_alive
from launcher.supervisor import Credentials, free_port, router_argv, service_argv
from tests.conftest import wait_for
from tests.e2e.conftest import Cell

pytestmark = pytest.mark.e2e


def _openssl(*args: str, cwd) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True)


def _certificates(folder) -> None:
    """A throw-away CA, a server certificate for localhost signed by it, and a foreign CA."""
    folder.mkdir()
    for ca in ("ca", "other_ca"):
        _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{ca}.key",
                 "-out", f"{ca}.pem", "-days", "1", "-subj", f"/CN=hrc-{ca}",
                 cwd=folder)  # fmt: skip
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "server.key", "-out",
             "server.csr", "-subj", "/CN=localhost", cwd=folder)  # fmt: skip
    (folder / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", "server.pem", "-days", "1", "-extfile", "ext.cnf",
             cwd=folder)  # fmt: skip


def _client(endpoint: str, ca, user: str, password: str) -> zenoh.Session:
    config = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "auth": {"usrpwd": {"user": user, "password": password}},
            "link": {"tls": {"root_ca_certificate": str(ca)}},
        },
    }
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_tls_router_with_authentication(tmp_path):
    certs = tmp_path / "certs"
    _certificates(certs)
    credentials = Credentials(tmp_path / "secrets", ("robot_bridge", "safety_fis", "observer"))
    credentials.write()
    cell = Cell(tmp_path, "tls", credentials)
    port = free_port()
    cell.endpoint = f"tls/localhost:{port}"
    argv = [
        *router_argv(cell.endpoint, credentials.dictionary),
        "--tls-certificate", str(certs / "server.pem"),
        "--tls-private-key", str(certs / "server.key"),
    ]  # fmt: skip
    try:
        cell.start("router", argv)
        wait_for(lambda: tcp_alive(f"127.0.0.1:{port}"), 20, "router port")
        rb = service_argv("robot_bridge", "tls", cell.endpoint,
                          ["--tls-root-ca", str(certs / "ca.pem")])  # fmt: skip
        cell.start("robot_bridge", rb, cell.identity_env("robot_bridge"))
        observer = _client(cell.endpoint, certs / "ca.pem", "observer",
                           credentials.passwords["observer"])  # fmt: skip
        received = []
        observer.declare_subscriber(keys.robot_state("tls"), received.append)
        wait_for(lambda: len(received) > 10, 30, "robot state over TLS")
        observer.close()
        # A client that does not trust the router's CA cannot connect.
        with pytest.raises(zenoh.ZError):
            _client(cell.endpoint, certs / "other_ca.pem", "observer",
                    credentials.passwords["observer"])  # fmt: skip
        assert cell.stop("robot_bridge") == 0
    finally:
        cell.close()
