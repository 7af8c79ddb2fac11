"""Settings of the workcell simulator."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from common.settings import EndpointList, ServiceSettings


class WorkcellSimSettings(ServiceSettings):
    clock: Literal["realtime", "lockstep"] = Field(
        "realtime",
        description="realtime: cameras at their rates; lockstep: one step after the robot "
        "bridge (and, if asked, the override) answered, deterministic for a seed.",
    )
    seed: int = Field(1, description="Seed of the worker's motion and of the sensor noise.")
    frame_rate_hz: float = Field(30.0, gt=0, le=120, description="Camera frame rate (Hz).")
    motion: Literal["procedural", "mocap"] = Field(
        "procedural",
        description="Worker motion: procedural reaches to the boxes, or replayed UE ADL capture.",
    )
    mocap_path: Path = Field(
        Path("../shared/data/ue_adl"),
        description="Folder of the UE ADL database (ADL0NN/ folders of trial CSVs); a relative "
        "path is taken from the working directory (the default from the repository root).",
    )
    mocap_participants: EndpointList = Field(
        default_factory=lambda: ["ADL001"],
        description="Participants whose trials are replayed in turn, comma-separated.",
    )
    decoys: bool = Field(True, description="Place the mannequin and the coat rack in the cell.")
    worker: bool = Field(True, description="Put a worker in the cell (off: an empty cell).")
    worker_delay_s: float = Field(
        2.0,
        ge=0,
        description="The cell stays empty this long at the start (s), so that "
        "perception can capture its background model.",
    )
    lockstep_await_override: bool = Field(
        False, description="In lockstep, also wait for the override computed from each frame set."
    )
    lockstep_timeout_s: float = Field(
        5.0,
        gt=0,
        description="In lockstep, give up waiting for an answer after this long (s); the tick "
        "is sent again every 0.5 s meanwhile.",
    )
    max_steps: int = Field(
        0, ge=0, description="Stop after this many frame sets (0: run until stopped)."
    )
