"""The command-line contract of every service: --help, and exit code 2 on bad options."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from launcher.supervisor import free_port
from tests.conftest import REPO, interrupt_when, wait_for

pytestmark = pytest.mark.e2e
MODULES = ("services.router", "services.robot_bridge", "services.workcell_sim",
           "services.predictor", "launcher")  # fmt: skip


def _run(*argv: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *argv], cwd=REPO, capture_output=True,
                          text=True, timeout=60, env=env)  # fmt: skip


@pytest.mark.parametrize("module", MODULES)
def test_help(module):
    result = _run(module, "--help")
    assert result.returncode == 0
    assert "usage:" in result.stdout
    if module.startswith("services.") and module != "services.router":
        assert "HRC_CELL" in result.stdout and "HRC_CONNECT" in result.stdout


@pytest.mark.parametrize("module", MODULES[:3])
def test_bad_option_exits_2(module):
    result = _run(module, "--definitely-not-an-option")
    assert result.returncode == 2
    assert "error" in result.stderr


def test_bad_environment_exits_2():
    import os

    result = _run("services.robot_bridge", env={**os.environ, "HRC_RATE_HZ": "fast"})
    assert result.returncode == 2
    assert "HRC_RATE_HZ" in result.stderr


def test_mocap_without_data_exits_2(tmp_path):
    result = _run("services.workcell_sim", "--mode", "peer", "--motion", "mocap",
                  "--mocap-path", str(tmp_path / "nowhere"))  # fmt: skip
    assert result.returncode == 2
    assert "motion capture folder" in result.stderr


def _run_train(tmp_path) -> Path:
    from tests.reach_fixtures import synthetic_recording

    recording = synthetic_recording(7, 20.0).save(tmp_path / "session.npz")
    result = _run("services.predictor", "train", str(recording), "--out",
                  str(tmp_path / "m.npz"), "--trees", "5", "--jobs", "1")  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert '"frames"' in result.stdout and "model written" in result.stdout
    return tmp_path / "m.npz"


def test_predictor_trains_a_model_from_a_recording_file(tmp_path):
    from services.predictor.model import RegionModel

    assert RegionModel.load(_run_train(tmp_path)).forest.n_trees == 5


def test_default_model_if_missing_keeps_a_usable_model_and_remakes_another(tmp_path):
    from dataclasses import replace

    from services.predictor.features import FeatureConfig
    from services.predictor.model import RegionModel

    model = RegionModel.load(_run_train(tmp_path))
    usable = model.save(tmp_path / "usable.npz")
    result = _run("services.predictor", "default-model", "--if-missing", "--out", str(usable))
    assert result.returncode == 0 and "suits the predictor's settings" in result.stdout
    assert "episodes" not in result.stdout  # not one default-model made
    older = replace(model, info={"command": "default-model", "episodes": 3})
    result = _run("services.predictor", "default-model", "--if-missing", "--out",
                  str(older.save(tmp_path / "older.npz")))  # fmt: skip
    assert result.returncode == 0
    assert "made from 3 episodes, where 40 are asked for" in result.stdout
    stale = replace(model, features=FeatureConfig(kappa0=2)).save(tmp_path / "stale.npz")
    # Zero episodes: the remaking fails at once, after saying why it was needed.
    result = _run("services.predictor", "default-model", "--if-missing", "--out", str(stale),
                  "--episodes", "0")  # fmt: skip
    assert "is not usable" in result.stdout and "kappa0: model 2" in result.stdout
    assert result.returncode == 2


def test_predictor_commands_fail_clearly(tmp_path):
    result = _run("services.predictor", "evaluate", "--ue-adl", str(tmp_path), "--no-sweep")
    assert result.returncode == 2 and "no UE ADL trials" in result.stderr
    (tmp_path / "bad.npz").write_bytes(b"x")
    result = _run("services.predictor", "train", str(tmp_path / "bad.npz"))
    assert result.returncode == 2 and "cannot read a reach recording" in result.stderr
    result = _run("services.predictor", "train", str(tmp_path / "bad.npz"), "--log-level", "LOUD")
    assert result.returncode == 2 and "invalid choice" in result.stderr
    result = _run("services.predictor", "score", "--model", str(tmp_path / "none.npz"))
    assert result.returncode == 2 and "default-model makes one" in result.stderr
    result = _run("services.predictor", "score", "--model", str(tmp_path / "bad.npz"))
    assert result.returncode == 2 and "cannot read a region model" in result.stderr
    out = str(tmp_path / "r.npz")
    result = _run("services.predictor", "record", "--out", out, "--duration", "-1")
    assert result.returncode == 2 and "seconds above 0" in result.stderr
    nowhere = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    result = _run("services.predictor", "record", "--out", out, "--duration", "1",
                  "--connect", nowhere)  # fmt: skip
    assert result.returncode == 1 and "cannot reach the router" in result.stderr
    assert "Traceback" not in result.stderr


def test_health_refuses_an_address_without_a_port():
    result = _run("launcher", "health", "--tcp", "nonsense")
    assert result.returncode == 2 and "not HOST:PORT" in result.stderr


@pytest.mark.parametrize(
    ("argv", "code", "message"),
    [(("--service", "nope"), 2, "no service 'nope': one of workcell_sim"),
     (("--service", "robot_bridge"), 2, "client mode needs --connect"),
     (("--service", "robot_bridge", "--connect", "tcp/127.0.0.1:{port}"), 1,
      "unhealthy: cannot reach the router at tcp/127.0.0.1:"),
     (("--tcp", "127.0.0.1:{port}"), 1, "unhealthy: nothing accepts connections")],
)  # fmt: skip
def test_health_says_why_it_fails(argv, code, message):
    port = str(free_port())  # nothing listens there
    environ = {k: v for k, v in os.environ.items() if not k.startswith("HRC_")}
    result = _run("launcher", "health", *(a.format(port=port) for a in argv), env=environ)
    assert result.returncode == code and message in result.stderr
    assert "Traceback" not in result.stderr


def test_the_launcher_names_a_port_in_use_and_a_folder_it_cannot_write(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = str(taken.getsockname()[1])
        result = _run("launcher", "run", "--port", port, "--out", str(tmp_path))
    assert result.returncode == 1 and f"cannot listen on 127.0.0.1:{port}" in result.stderr
    assert not (tmp_path / "logs").exists()  # nothing started
    (tmp_path / "file").write_text("")
    result = _run("launcher", "secrets", str(tmp_path / "file" / "secrets"))
    assert result.returncode == 1 and "cannot write to" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("option", "value"),
    [("--min-samples-leaf", "0"), ("--min-samples-leaf", "x"), ("--max-features", "0")],
)
def test_predictor_training_counts_must_be_whole_and_positive(tmp_path, option, value):
    result = _run("services.predictor", "train", str(tmp_path / "r.npz"), option, value)
    assert result.returncode == 2
    assert f"argument {option}" in result.stderr and "at least 1" in result.stderr


@pytest.mark.parametrize(
    ("option", "value", "message"),
    [("--duration", "-5", "number > 0.0"), ("--latency", "-1", "number >= 0.0"),
     ("--jobs", "0", "number >= 1"), ("--seeds", "0", "number >= 1"),
     ("--duration", "soon", "not a number"), ("--duration", "inf", "finite number")],
)  # fmt: skip
def test_scenarios_refuse_what_would_simulate_nothing(tmp_path, option, value, message):
    result = _run("tools.scenarios", option, value, "--out", str(tmp_path))
    assert result.returncode == 2 and message in result.stderr
    assert not (tmp_path / "runs.jsonl").exists()


def test_scenarios_take_no_abbreviated_option(tmp_path):
    # "--seed 3" (meaning seed number 3) once ran 3 seeds, as --seeds.
    result = _run("tools.scenarios", "--seed", "3", "--out", str(tmp_path))
    assert result.returncode == 2 and "unrecognized arguments: --seed 3" in result.stderr
    assert not (tmp_path / "runs.jsonl").exists()


@pytest.mark.parametrize("value", ["0", "-5", "nan"])
def test_the_demo_refuses_a_duration_that_runs_nothing(tmp_path, value):
    result = _run("launcher", "demo", "--duration", value, "--out", str(tmp_path))
    assert result.returncode == 2 and "above 0 s" in result.stderr
    assert not any(tmp_path.iterdir())  # nothing started, nothing overwritten


def test_the_predictor_names_its_commands_for_a_mistyped_one():
    result = _run("services.predictor", "trian")
    assert result.returncode == 2 and "no command 'trian': one of record, train" in result.stderr


def test_the_closed_loop_benchmark_shows_its_own_defaults():
    result = subprocess.run([sys.executable, "benchmarks/bench_closed_loop.py", "--help"],
                            cwd=REPO, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 0 and "usage: python benchmarks/bench_closed_loop.py" in (
        result.stdout
    )
    assert "(default: 1000)" in result.stdout and "(default: out/closed_loop)" in result.stdout


def test_the_predict_mode_names_the_model_it_lacks_and_how_to_make_one(tmp_path):
    missing = tmp_path / "no_model.npz"
    result = _run("tools.scenarios", "--modes", "fis,predict", "--predictor-model",
                  str(missing), "--out", str(tmp_path))  # fmt: skip
    assert result.returncode == 2 and f"no file {missing}" in result.stderr
    assert "services.predictor default-model" in result.stderr
    assert not (tmp_path / "runs.jsonl").exists()


def test_scenarios_reproduce_needs_runs_to_run_again(tmp_path):
    result = _run("tools.scenarios", "--reproduce", "2", "--out", str(tmp_path))
    assert result.returncode == 2 and "no runs with these settings" in result.stderr


def _sigint_at_default() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_scenarios_stopped_with_ctrl_c_keep_their_journal_and_print_no_traceback(tmp_path):
    journal = tmp_path / "runs.jsonl"
    # A session of its own, so the interrupt reaches the runner and its workers as Ctrl-C
    # in a terminal reaches the foreground process group, and nothing else.
    # SIGINT at its default too: a shell's background job (a CI started with `&`) hands
    # its children SIGINT ignored, and Python then keeps it so, as a terminal's job would.
    process = subprocess.Popen(
        [sys.executable, "-m", "tools.scenarios", "--seeds", "40", "--jobs", "2",
         "--duration", "1", "--modes", "fis", "--out", str(tmp_path)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=_sigint_at_default,
    )  # fmt: skip
    _, stderr = interrupt_when(
        process, lambda: journal.exists() and journal.read_text().count("\n") >= 1, 120,
        "a journaled run",
    )  # fmt: skip
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    lines = journal.read_text().splitlines()
    assert 1 <= len(lines) < 40
    assert f"stopped: {journal} holds {len(lines)} runs" in stderr
    assert all(json.loads(line)["result"]["mode"] == "fis" for line in lines)


def test_sensor_fusion_refuses_missing_detector_weights(tmp_path):
    result = _run("services.sensor_fusion", "--detector-weights", str(tmp_path / "none.pt"))
    assert result.returncode == 2 and "no weights file at" in result.stderr


_THREADS_PROBE = """
import sys
from threadpoolctl import threadpool_info
from common.runtime import run_service
from common.settings import ServiceSettings

def blas_threads():
    return [pool["num_threads"] for pool in threadpool_info() if pool["user_api"] == "blas"]

class Probe:
    def run(self):
        print("inside", blas_threads(), flush=True)

print("outside", blas_threads(), flush=True)
settings = ServiceSettings(mode="peer", listen=[sys.argv[1]])
sys.exit(run_service("probe", settings, lambda runtime, settings: Probe()))
"""


@pytest.mark.parametrize(("variables", "expected"), [({}, 1), ({"HRC_COMPUTE_THREADS": "2"}, 2)])
def test_a_service_computes_on_the_threads_it_is_configured_for(variables, expected):
    # Started as users start it (no thread variables), the process has numpy's default pools,
    # a BLAS thread per core, until run_service limits them to the service's setting.
    env = {k: v for k, v in os.environ.items() if not k.endswith("NUM_THREADS")} | variables
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = subprocess.run([sys.executable, "-c", _THREADS_PROBE, endpoint], cwd=REPO,
                            capture_output=True, text=True, timeout=60, env=env)  # fmt: skip
    assert result.returncode == 0, result.stderr
    lines = dict(line.split(" ", 1) for line in result.stdout.splitlines())
    if set(json.loads(lines["outside"])) == {expected}:
        pytest.skip(f"numpy starts with {expected} BLAS thread(s) here: the limit is not seen")
    assert set(json.loads(lines["inside"])) == {expected}


def test_sigusr1_writes_every_threads_stack_and_the_service_goes_on(tmp_path):
    """A service that seems wedged says where it is; then SIGTERM still stops it cleanly."""
    log_path = tmp_path / "bridge.log"
    with open(log_path, "wb") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "services.robot_bridge", "--cell", "usr1",
             "--connect", f"tcp/127.0.0.1:{free_port()}"],  # nobody there: it waits
            cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        wait_for(lambda: "cannot reach" in log_path.read_text(), 30, "the wait for a router")
        process.send_signal(signal.SIGUSR1)
        wait_for(lambda: "most recent call first" in log_path.read_text(), 10, "the stacks")
        assert process.poll() is None
        process.send_signal(signal.SIGTERM)
        assert process.wait(15) == 0
    finally:
        if process.poll() is None:
            process.kill()
