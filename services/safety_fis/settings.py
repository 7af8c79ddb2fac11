"""Settings of the safety FIS service."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from common.settings import ServiceSettings
from services.safety_fis.monitor import MonitorConfig
from services.safety_fis.separation import SeparationParameters

# A new Kalman track's velocity standard deviation (m/s): a --max-velocity-sigma at or above
# it would take a new track's velocity of 0 as measured.
NEW_TRACK_VELOCITY_SIGMA = 1.6
# The defaults are the pure modules' own, so the service and the scenarios agree.
TERMS = SeparationParameters()
MONITOR = MonitorConfig()


class SafetyFisSettings(ServiceSettings):
    clock: Literal["realtime", "lockstep"] = Field(
        "realtime",
        description="realtime: decide on every closest-point message and at least every "
        "--heartbeat-s; lockstep: decide on every closest-point message, stamped with its "
        "capture time (the simulator's clock), each override waiting on congestion rather "
        "than dropped (the simulator awaits it).",
    )
    fis_mode: Literal["fis", "constant"] = Field(
        "fis",
        description="fis: S scaled by the fuzzy risk factor alpha (Costanzo eq. 2); constant: "
        "the ISO/TS 15066 baseline with the constant human speed (eq. 1).",
    )
    t_r: float = Field(TERMS.t_r, gt=0, description="T_R, robot reaction time (s).")
    t_s: float = Field(
        TERMS.t_s, ge=0, description="T_S, robot stopping time (s); the robot's own, if longer."
    )
    b: float = Field(
        TERMS.b,
        ge=0,
        description="B, stopping distance (m); at run time at least the robot's travel while "
        "it brakes, from the speed it may reach by then.",
    )
    c: float = Field(TERMS.c, ge=0, description="C, intrusion distance (m).")
    z_s: float = Field(TERMS.z_s, ge=0, description="Z_S, human position uncertainty (m).")
    z_r: float = Field(TERMS.z_r, ge=0, description="Z_R, robot position uncertainty (m).")
    nu: float = Field(TERMS.nu, gt=1, description="Full speed from nu * S on (warning distance).")
    closest_timeout_s: float = Field(
        MONITOR.closest_timeout_s,
        gt=0,
        description="No closest-point message this recent stops the robot (s); one older "
        "than T_R stops it too.",
    )
    robot_state_timeout_s: float = Field(
        MONITOR.robot_state_timeout_s,
        gt=0,
        le=0.5,
        description="A robot state older than this stops the robot (s); at most 0.5 s, so that "
        "no setting turns the check off.",
    )
    lost_person_hold_s: float = Field(
        MONITOR.lost_person_hold_s,
        gt=0,
        allow_inf_nan=False,
        description="A person lost from view within nu * S of the robot keeps it stopped this "
        "long (s); at least --closest-timeout-s.",
    )
    max_velocity_sigma: float = Field(
        MONITOR.max_velocity_sigma,
        gt=0,
        lt=NEW_TRACK_VELOCITY_SIGMA,
        allow_inf_nan=False,
        description="fis mode: a tracked human velocity less certain than this (standard "
        "deviation, m/s; a new track's is 1.6) is not yet a measurement, and S takes the ISO "
        "constant human speed (eq. 1) instead.",
    )
    robot_max_speed_m_s: float = Field(
        MONITOR.robot_max_speed_m_s,
        gt=0,
        allow_inf_nan=False,
        description="The fastest any point of the robot moves at full speed (k = 1), m/s: "
        "S's robot terms assume no more, whatever k and the path do (the demo cell's task: "
        "0.89 m/s). Set it to the robot's safety-rated speed limit.",
    )
    robot_max_acceleration_m_s2: float = Field(
        MONITOR.robot_max_acceleration_m_s2,
        gt=0,
        allow_inf_nan=False,
        description="The fastest any point's velocity changes along the robot's path at k = 1 "
        "(m/s^2): how much faster than measured the robot may approach before it stops (the "
        "demo cell's task: 3.7 m/s^2).",
    )
    measured_latency: bool = Field(
        False,
        description="Use the measured p99 reaction time as T_R when it is larger than --t-r "
        "(never smaller): capture to when the robot stops acting on the measurement, i.e. the "
        "next one's capture-to-apply latency plus the time between the two.",
    )
    max_clock_skew_s: float = Field(
        MONITOR.max_clock_skew_s,
        ge=0,
        le=0.1,
        description="An input stamped further ahead of this host's clock stops the robot (s): "
        "hosts must be synchronised (NTP/PTP) to within it.",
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
        if self.b + self.c + self.z_s + self.z_r <= 0:
            raise ValueError(
                "b + c + z_s + z_r is 0: S would be 0 for a person standing still, and the "
                "robot would run at full speed beside them"
            )
        if self.lost_person_hold_s < self.closest_timeout_s:
            raise ValueError(
                "lost_person_hold_s below closest_timeout_s would end the hold for a person "
                "lost beside the robot before a silent stream would have stopped it"
            )
        return self
