"""python -m services.robot_bridge: the simulated robot and its speed-override safety logic.

Consumes speed overrides on hrc/{cell}/safety/override; produces the robot state on
hrc/{cell}/robot/state at the control rate. With no valid override within the watchdog
timeout the robot stops, and stays stopped: no safety input, no motion.
"""

from __future__ import annotations

from common.signals import exit_cleanly_on_signals

exit_cleanly_on_signals()

from collections.abc import Sequence  # noqa: E402

from common.runtime import run_service  # noqa: E402
from common.settings import load_settings  # noqa: E402
from services.robot_bridge.service import SERVICE, RobotBridge  # noqa: E402
from services.robot_bridge.settings import RobotBridgeSettings  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    settings = load_settings(
        RobotBridgeSettings, argv, "python -m services.robot_bridge", __doc__ or ""
    )
    return run_service(SERVICE, settings, RobotBridge)


if __name__ == "__main__":
    raise SystemExit(main())
