"""Settings of the safety FIS service."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from common.settings import ServiceSettings


class SafetyFisSettings(ServiceSettings):
    clock: Literal["realtime", "lockstep"] = Field(
        "realtime",
        description="realtime: decide on every closest-point message and at least every "
        "--heartbeat-s; lockstep: decide on every closest-point message, stamped with its "
        "capture time (the simulator's clock).",
    )
    fis_mode: Literal["fis", "constant"] = Field(
        "fis",
        description="fis: S scaled by the fuzzy risk factor alpha (Costanzo eq. 2); constant: "
        "the ISO/TS 15066 baseline with the constant human speed (eq. 1).",
    )
    t_r: float = Field(0.15, ge=0, description="T_R, robot reaction time (s).")
    t_s: float = Field(
        0.30, ge=0, description="T_S, robot stopping time (s); the robot's own, if longer."
    )
    b: float = Field(
        0.075, ge=0, description="B, stopping distance (m); at least v_R T_S / 2 at run time."
    )
    c: float = Field(0.208, ge=0, description="C, intrusion distance (m).")
    z_s: float = Field(0.10, ge=0, description="Z_S, human position uncertainty (m).")
    z_r: float = Field(0.02, ge=0, description="Z_R, robot position uncertainty (m).")
    nu: float = Field(2.0, gt=1, description="Full speed from nu * S on (warning distance).")
    closest_timeout_s: float = Field(
        0.15, gt=0, description="No closest-point message this recent stops the robot (s)."
    )
    robot_state_timeout_s: float = Field(
        0.05, gt=0, description="A robot state older than this stops the robot (s)."
    )
    lost_person_hold_s: float = Field(
        1.0,
        ge=0,
        description="A person lost from view within nu * S of the robot keeps it stopped this "
        "long (s).",
    )
    measured_latency: bool = Field(
        False,
        description="Use the measured p99 capture-to-apply latency as T_R when it is larger "
        "than --t-r (never smaller).",
    )
    heartbeat_s: float = Field(
        0.02,
        gt=0,
        le=0.05,
        description="Realtime: publish at least this often, so the bridge's watchdog hears a "
        "decision (with its reason) even when perception goes quiet (s).",
    )

    @model_validator(mode="after")
    def _timeouts(self) -> SafetyFisSettings:
        if self.closest_timeout_s > 1.0:
            raise ValueError("closest_timeout_s above 1 s would let the robot run blind")
        return self
