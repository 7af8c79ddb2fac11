"""docker/compose.yaml: valid against the Compose Specification, and every service in it
starts with the command and environment compose gives it (on loopback, no Docker engine)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest
import yaml

from common import keys
from launcher.supervisor import Credentials, free_port
from tests.conftest import REPO, wait_for
from tests.e2e.conftest import Cell

pytestmark = pytest.mark.e2e
COMPOSE = REPO / "docker" / "compose.yaml"
SCHEMA = REPO.parent / "shared" / "schemas" / "compose-spec.json"


def _compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def test_compose_file_is_valid():
    jsonschema = pytest.importorskip("jsonschema")
    if not SCHEMA.exists():
        pytest.skip(f"{SCHEMA} is absent")
    schema = json.loads(SCHEMA.read_text())
    # The spec names draft-07 without the trailing "#" that jsonschema looks its metaschema up by.
    validator = jsonschema.Draft7Validator(schema)
    validator.validate(_compose())
    broken = _compose()
    broken["services"]["robot_bridge"]["restart"] = ["not", "a", "policy"]
    assert not validator.is_valid(broken), "the schema check must be able to fail"


def test_every_service_has_restart_policy_healthcheck_and_exec_form():
    services = _compose()["services"]
    assert "router" in services
    for name, service in services.items():
        assert service.get("restart") in ("unless-stopped", "always", "on-failure"), name
        assert isinstance(service["command"], list), f"{name}: exec-form command"
        assert service["healthcheck"]["test"][0] == "CMD", name
    dockerfile = (REPO / "docker" / "Dockerfile").read_text()
    assert re.search(r"^ENTRYPOINT \[", dockerfile, re.M), "exec-form ENTRYPOINT"
    for service in ("workcell_sim", "robot_bridge"):
        assert service in services, f"{service} missing from compose"


def test_the_simulator_starts_once_sensor_fusion_is_up():
    # Sensor fusion's backgrounds are of the first frames: the simulated worker (2 s in)
    # must not be in them.
    depends = _compose()["services"]["workcell_sim"]["depends_on"]
    assert depends["sensor_fusion"]["condition"] == "service_healthy"
    assert depends["router"]["condition"] == "service_healthy"


def _environment(service: dict, cell: Cell, secrets_map: dict[str, str]) -> dict[str, str]:
    env = {}
    for key, value in service.get("environment", {}).items():
        value = re.sub(r"\$\{HRC_CELL:-[^}]*\}", cell.cell, str(value))
        if key == "HRC_CONNECT":
            value = cell.endpoint
        if key == "HRC_PASSWORD_FILE":
            value = secrets_map[os.path.basename(value)]
        env[key] = value
    return env


def _command(service: dict, cell: Cell) -> list[str]:
    """Compose's command with its variables resolved and the router made local."""
    argv = [re.sub(r"\$\{HRC_CELL:-[^}]*\}", cell.cell, str(a)) for a in service["command"]]
    if "--connect" in argv:
        argv[argv.index("--connect") + 1] = cell.endpoint
    if "--background-dir" in argv:  # a container volume: here, the test's folder
        argv[argv.index("--background-dir") + 1] = str(cell.tmp / "background")
    return [sys.executable, "-m", *argv]


def test_services_start_with_the_compose_command_and_environment(tmp_path):
    compose = _compose()
    identities = [n for n in compose["services"] if n != "router"] + ["observer"]
    credentials = Credentials(tmp_path / "secrets", ("safety_fis", *identities)).write()
    cell = Cell(tmp_path, "compose", credentials)
    # The router: compose's command, with the listen endpoint and the dictionary made local.
    router = compose["services"]["router"]
    port = free_port()
    cell.endpoint = f"tcp/127.0.0.1:{port}"
    argv = [sys.executable, "-m", *router["command"]]
    argv[argv.index("--listen") + 1] = cell.endpoint
    argv[argv.index("--auth-dictionary") + 1] = str(credentials.dictionary)
    cell.start("router", argv, {k: str(v) for k, v in router.get("environment", {}).items()
                                 if not str(v).startswith("${")})  # fmt: skip
    health = ["launcher", "health", "--tcp", f"127.0.0.1:{port}"]
    wait_for(lambda: subprocess.run([sys.executable, "-m", *health], cwd=REPO).returncode == 0,
             20, "router health check")  # fmt: skip
    secrets_map = {f"{n}_password": str(credentials.password_file(n)) for n in identities}
    try:
        for name, service in compose["services"].items():
            if name == "router":
                continue
            env = _environment(service, cell, secrets_map)
            assert "--cell" in service["command"] and "--connect" in service["command"], name
            cell.start(name, _command(service, cell), env)
        observer = cell.session("observer")
        for name, service in compose["services"].items():
            if name == "router":
                continue
            selector = keys.alive_of_service(cell.cell, name)
            wait_for(lambda s=selector: any(r.ok for r in observer.liveliness().get(s, timeout=1)),
                     60, f"{name} alive")  # fmt: skip
            check = _command({"command": service["healthcheck"]["test"][3:]}, cell)
            env = {
                **os.environ,
                "PYTHONPATH": str(REPO),
                **_environment(service, cell, secrets_map),
            }
            result = subprocess.run(check, cwd=REPO, env=env, capture_output=True, timeout=30)
            assert result.returncode == 0, f"{name} health check: {result.stderr.decode()[-500:]}"
        observer.close()
        for name in compose["services"]:
            if name != "router":
                assert cell.stop(name) == 0, cell.log(name)
    finally:
        cell.close()
