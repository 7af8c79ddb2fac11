"""python -m services.workcell_sim: the simulated cell that the cameras see.

Consumes the robot state on hrc/{cell}/robot/state (to render the robot where it is).
Produces depth frames (kinect, realsense), thermal frames (thermal), camera info and the
ground truth on hrc/{cell}/sim/truth. Clocks: realtime (cameras at --frame-rate-hz) or
lockstep (one frame set after the robot bridge answered the sim/clock tick; deterministic
for --seed).
"""

from __future__ import annotations

from common.signals import exit_cleanly_on_signals

exit_cleanly_on_signals()

from collections.abc import Sequence  # noqa: E402

from common.runtime import run_service  # noqa: E402
from common.settings import exit_with_error, load_settings  # noqa: E402
from services.workcell_sim.motion import MotionSourceError, motion_source  # noqa: E402
from services.workcell_sim.service import SERVICE, WorkcellSim  # noqa: E402
from services.workcell_sim.settings import WorkcellSimSettings  # noqa: E402

PROG = "python -m services.workcell_sim"


def main(argv: Sequence[str] | None = None) -> int:
    settings = load_settings(WorkcellSimSettings, argv, PROG, __doc__ or "")
    try:
        # Built before connecting, so a bad motion source fails at once with exit code 2.
        motion = motion_source(settings) if settings.worker else None
    except MotionSourceError as exc:
        exit_with_error(PROG, str(exc))
    return run_service(SERVICE, settings, lambda rt, s: WorkcellSim(rt, s, motion))


if __name__ == "__main__":
    raise SystemExit(main())
