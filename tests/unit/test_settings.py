import math

import pytest
from pydantic import Field, ValidationError

from common.settings import ServiceSettings, build_parser, load_settings
from services.robot_bridge.settings import RobotBridgeSettings
from services.router.settings import RouterSettings
from services.safety_fis.settings import SafetyFisSettings
from services.workcell_sim.settings import WorkcellSimSettings

ALL = (ServiceSettings, RobotBridgeSettings, WorkcellSimSettings, RouterSettings)


class Demo(ServiceSettings):
    rate_hz: float = Field(125.0, gt=0, description="Rate.")
    hold: bool = Field(False, description="Hold.")


@pytest.mark.parametrize("model", ALL, ids=lambda m: m.__name__)
def test_help_documents_every_field_with_its_variable(model):
    text = build_parser(model, "prog", "desc").format_help()
    for name in model.model_fields:
        assert "--" + name.replace("_", "-") in text
        assert "HRC_" + name.upper() in text


def test_precedence_flag_over_environment_over_file(tmp_path, monkeypatch):
    config = tmp_path / "c.yaml"
    config.write_text("rate_hz: 5\ncell: from-file\nhold: true\n")
    monkeypatch.setenv("HRC_RATE_HZ", "50")
    settings = load_settings(Demo, ["--config", str(config), "--rate-hz", "500"], "p", "d")
    assert settings.rate_hz == 500 and settings.cell == "from-file" and settings.hold
    settings = load_settings(Demo, ["--config", str(config)], "p", "d")
    assert settings.rate_hz == 50


def test_lists_from_commas_in_flags_and_variables(monkeypatch):
    monkeypatch.setenv("HRC_LISTEN", "tcp/127.0.0.1:1, tcp/127.0.0.1:2")
    settings = load_settings(Demo, ["--connect", "tcp/a:1,tcp/b:2"], "p", "d")
    assert settings.connect == ["tcp/a:1", "tcp/b:2"]
    assert settings.listen == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--rate-hz", "-1"], "--rate-hz"),
        (["--no-such-option"], "unrecognized"),
        (["--mode", "router"], "invalid choice"),
        (["--cell", "a/b"], "--cell"),
    ],
)
def test_bad_options_exit_2_naming_the_option(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        load_settings(Demo, argv, "p", "d")
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    "data, message",
    [
        (b"rate_hz: [1", "not valid"),
        (b"- 1\n- 2\n", "mapping"),
        (b"bogus: 1\n", "--bogus"),
        (b"rate_hz: \xff\n", "not UTF-8"),
        (b"[" * 10_000 + b"]" * 10_000, "nests too deeply"),
    ],
)
def test_bad_config_files_exit_2(tmp_path, capsys, data, message):
    path = tmp_path / "bad.yaml"
    path.write_bytes(data)
    with pytest.raises(SystemExit) as exit_info:
        load_settings(Demo, ["--config", str(path)], "p", "d")
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_a_missing_config_file_exits_2():
    with pytest.raises(SystemExit) as exit_info:
        load_settings(Demo, ["--config", "missing.yaml"], "p", "d")
    assert exit_info.value.code == 2


@pytest.mark.parametrize("value", ["inf", "nan"])
def test_no_setting_takes_inf_or_nan(value, capsys):
    with pytest.raises(SystemExit) as exit_info:
        load_settings(Demo, ["--rate-hz", value], "p", "d")
    assert exit_info.value.code == 2
    assert "finite" in capsys.readouterr().err


@pytest.mark.parametrize(
    "values",
    [
        {"voxel_m": 0.5},  # a person merged with all around them
        {"eps_worker": 100_000},  # nobody a big enough cluster
        {"cluster_tolerance_m": 1e-9},  # no two voxels connect
        {"robot_padding_m": 1.0},  # the self-filter erasing whoever is beside the robot
    ],
)
def test_no_sensor_fusion_setting_hides_a_person(values):
    from services.sensor_fusion.settings import SensorFusionSettings

    with pytest.raises(ValidationError):
        SensorFusionSettings(**values)


def test_instance_default_is_a_valid_unique_chunk():
    a = ServiceSettings()
    assert a.instance.rsplit("-", 1)[1].isdigit()


def test_variables_that_more_than_one_service_reads_are_found():
    from launcher.supervisor import shared_variables

    environ = {"HRC_ROBOT_STATE_TIMEOUT_S": "0.5", "HRC_CELL": "c", "HRC_SEED": "3",
               "HRC_CLOCK": "lockstep"}  # fmt: skip
    shared = shared_variables(environ, ("safety_fis", "predictor", "workcell_sim"))
    # The connection settings and the clock are everyone's alike by design (one default);
    # the simulator alone reads its seed.
    assert shared == {"HRC_ROBOT_STATE_TIMEOUT_S": ["safety_fis", "predictor"]}


@pytest.mark.parametrize(
    "values",
    [
        {"robot_state_timeout_s": math.inf},
        {"robot_state_timeout_s": 5.0},
        {"max_velocity_sigma": 1.6},
        {"lost_person_hold_s": 0.0},
        {"lost_person_hold_s": 0.1, "closest_timeout_s": 0.15},
        {"b": 0.0, "c": 0.0, "z_s": 0.0, "z_r": 0.0},
    ],
)
def test_no_fis_setting_turns_a_protection_off(values):
    with pytest.raises(ValidationError):
        SafetyFisSettings(**values)


def test_the_bridge_checks_its_watchdog_at_least_twice_per_timeout():
    with pytest.raises(ValidationError, match="over half the watchdog timeout"):
        RobotBridgeSettings(rate_hz=1.25)  # 800 ms periods against a 100 ms watchdog
    assert RobotBridgeSettings(rate_hz=20.0).watchdog_timeout_s == 0.1
