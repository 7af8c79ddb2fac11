"""python -m services.robot_bridge: the simulated robot and its speed-override safety logic.

Consumes speed overrides on hrc/{cell}/safety/override; produces the robot state on
hrc/{cell}/robot/state at the control rate. With no valid override within the watchdog
timeout the robot stops, and stays stopped: no safety input, no motion.
"""

from __future__ import annotations

from collections.abc import Sequence

from common.runtime import run_service
from common.settings import load_settings
from services.robot_bridge.service import SERVICE, RobotBridge
from services.robot_bridge.settings import RobotBridgeSettings


def main(argv: Sequence[str] | None = None) -> int:
    settings = load_settings(
        RobotBridgeSettings, argv, "python -m services.robot_bridge", __doc__ or ""
    )
    return run_service(SERVICE, settings, RobotBridge)


if __name__ == "__main__":
    raise SystemExit(main())
