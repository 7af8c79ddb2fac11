"""Every zenoh key expression of the system, built in one place.

No other module writes a key string: services ask this module for the key of a stream, so a
change of layout is one edit here and the tests of this module check all of it.
"""

from __future__ import annotations

import re

ROOT = "hrc"
SERVICES = ("workcell_sim", "sensor_fusion", "predictor", "safety_fis", "robot_bridge")

# A chunk must not contain key-expression syntax, or one cell could subscribe to another's data.
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


class InvalidKeyChunk(ValueError):
    """A cell, camera, service or instance name that cannot be a key chunk."""


def _chunk(kind: str, value: str) -> str:
    if not isinstance(value, str) or not _CHUNK.match(value):
        raise InvalidKeyChunk(
            f"{kind} {value!r} is not a valid key chunk (letters, digits, '_', '-')"
        )
    return value


def depth(cell: str, camera: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sensors/{_chunk('camera', camera)}/depth"


def thermal(cell: str, camera: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sensors/{_chunk('camera', camera)}/thermal"


def camera_info(cell: str, camera: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sensors/{_chunk('camera', camera)}/info"


def all_camera_info(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sensors/*/info"


def all_depth(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sensors/*/depth"


def all_thermal(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sensors/*/thermal"


def robot_state(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/robot/state"


def humans(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/perception/humans"


def closest(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/perception/closest"


def region_prediction(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/prediction/region"


def next_part(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/prediction/next_part"


def override(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/safety/override"


def any_cell_override() -> str:
    """The override key of every cell: what the router's access control guards."""
    return f"{ROOT}/*/safety/override"


def truth(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/sim/truth"


def reach_start(cell: str) -> str:
    """The worker's start mark of a reach (the simulator's worker marks its own)."""
    return f"{ROOT}/{_chunk('cell', cell)}/sim/reach_start"


def sim_clock(cell: str) -> str:
    """Lockstep tick of the simulator: the robot bridge advances its clock on it."""
    return f"{ROOT}/{_chunk('cell', cell)}/sim/clock"


def alive(cell: str, service: str, instance: str) -> str:
    return (
        f"{ROOT}/{_chunk('cell', cell)}/@alive/{_chunk('service', service)}/"
        f"{_chunk('instance', instance)}"
    )


def alive_of_service(cell: str, service: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/@alive/{_chunk('service', service)}/*"


def alive_all() -> str:
    # '@alive' is a verbatim chunk: 'hrc/**' does not match it, this selector does.
    return f"{ROOT}/*/@alive/**"


def status(cell: str, service: str, instance: str) -> str:
    return (
        f"{ROOT}/{_chunk('cell', cell)}/{_chunk('service', service)}/"
        f"{_chunk('instance', instance)}/status"
    )


def all_status(cell: str) -> str:
    return f"{ROOT}/{_chunk('cell', cell)}/*/*/status"


def parse_alive(key: str) -> tuple[str, str, str]:
    """(cell, service, instance) of a liveliness token key."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "@alive":
        raise InvalidKeyChunk(f"{key!r} is not a liveliness key")
    return parts[1], parts[3], parts[4]


def camera_of(key: str) -> str:
    """The camera chunk of a sensors key."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "sensors":
        raise InvalidKeyChunk(f"{key!r} is not a sensors key")
    return parts[3]


# -- selectors over every cell, for the router's access control --------------------------------

# The streams each service publishes, as key expressions over every cell.
OUTPUTS: dict[str, tuple[str, ...]] = {
    "workcell_sim": (f"{ROOT}/*/sensors/**", f"{ROOT}/*/sim/**"),
    "robot_bridge": (f"{ROOT}/*/robot/**",),
    "sensor_fusion": (f"{ROOT}/*/perception/**",),
    "predictor": (f"{ROOT}/*/prediction/**",),
}
# Every key of the bus: '@alive' is verbatim, so 'hrc/**' alone does not cover it.
EVERYTHING: tuple[str, ...] = (f"{ROOT}/**", f"{ROOT}/*/@alive/**")


def any_cell_alive(service: str) -> str:
    return f"{ROOT}/*/@alive/{_chunk('service', service)}/*"


def any_cell_status(service: str) -> str:
    return f"{ROOT}/*/{_chunk('service', service)}/*/status"


def alive_on_host(cell: str, service: str, host_prefix: str) -> str:
    """Liveliness tokens of the instances of `service` named `{host_prefix}-...`."""
    return alive_of_service(cell, service)[:-1] + f"{_chunk('host', host_prefix)}-$*"
