"""python -m services.safety_fis: the speed override from the ISO/TS 15066 separation distance.

Consumes hrc/{cell}/perception/closest, hrc/{cell}/robot/state and, when a predictor runs,
hrc/{cell}/prediction/region (k is then also at most k(d) of the gap between the predicted
region and the robot's path over T_R + T_S); produces hrc/{cell}/safety/override: k in
[0, 1] with S, nu*S, d, alpha and every term of S, the mode and the reason. A missing,
stale or invalid input makes k = 0 with the reason published.
The router lets only the safety identity publish overrides: start it with that user.
"""

from __future__ import annotations

from common.signals import exit_cleanly_on_signals

exit_cleanly_on_signals()

from collections.abc import Sequence  # noqa: E402

from common.runtime import run_service  # noqa: E402
from common.settings import load_settings  # noqa: E402
from services.safety_fis.service import SERVICE, SafetyFis  # noqa: E402
from services.safety_fis.settings import SafetyFisSettings  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    settings = load_settings(SafetyFisSettings, argv, "python -m services.safety_fis", __doc__)
    return run_service(SERVICE, settings, SafetyFis)


if __name__ == "__main__":
    raise SystemExit(main())
