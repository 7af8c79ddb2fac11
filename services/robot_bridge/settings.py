"""Settings of the robot bridge."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from common.settings import ServiceSettings


class RobotBridgeSettings(ServiceSettings):
    rate_hz: float = Field(125.0, gt=0, le=1000, description="Control and state rate (Hz).")
    clock: Literal["realtime", "lockstep"] = Field(
        "realtime", description="realtime: own timer; lockstep: advance on the simulator's clock."
    )
    watchdog_timeout_s: float = Field(
        0.1, gt=0, le=1.0, description="No valid override for this long stops the robot (s)."
    )
    override_max_age_s: float = Field(
        0.1,
        gt=0,
        le=1.0,
        description="Overrides older than this are rejected (s); at most the watchdog timeout.",
    )
    stop_time_s: float = Field(
        0.3, gt=0, description="T_S: time to stop from full speed at constant deceleration (s)."
    )
    rise_rate_per_s: float = Field(
        2.0, gt=0, description="Fastest increase of the applied speed scaling k (1/s)."
    )
    base_x: float = Field(0.0, description="Robot base position in the cell frame, x (m).")
    base_y: float = Field(0.0, description="Robot base position in the cell frame, y (m).")
    base_z: float = Field(0.0, description="Robot base position in the cell frame, z (m).")
    base_yaw: float = Field(0.0, description="Robot base rotation about z in the cell (rad).")

    @model_validator(mode="after")
    def _age_within_timeout(self) -> RobotBridgeSettings:
        if self.override_max_age_s > self.watchdog_timeout_s:
            raise ValueError("override_max_age_s must not exceed watchdog_timeout_s")
        if 1.0 / self.rate_hz > self.watchdog_timeout_s / 2:
            # The gate and the watchdog act once a period: a longer one moves the robot that
            # long on an override the watchdog should have dropped.
            raise ValueError(
                f"a control period of {1e3 / self.rate_hz:.0f} ms is over half the watchdog "
                f"timeout ({self.watchdog_timeout_s * 1e3:.0f} ms): raise rate_hz"
            )
        return self
