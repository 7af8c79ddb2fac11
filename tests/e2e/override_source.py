"""A stand-in override publisher for the e2e tests: constant k at a fixed rate until killed.

Not part of the system: the real override source is the safety FIS (issue 4). Reads the
endpoint, cell, identity, password file and k from argv.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import zenoh

from common import keys
from common.codec import encode
from common.messages import SpeedOverride


def main() -> None:
    endpoint, cell, user, password_file, k = sys.argv[1:6]
    config = {"mode": "client", "connect": {"endpoints": [endpoint]},
              "scouting": {"multicast": {"enabled": False}}}  # fmt: skip
    if user != "-":
        password = Path(password_file).read_text().strip()
        config["transport"] = {"auth": {"usrpwd": {"user": user, "password": password}}}
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))) as session:
        publisher = session.declare_publisher(keys.override(cell))
        seq = 0
        while True:
            seq += 1
            now = time.time_ns()
            publisher.put(encode(SpeedOverride(
                cell=cell, seq=seq, stamp_ns=now, source_stamp_ns=now, k=float(k),
                separation_m=1.0, warning_m=2.0, distance_m=3.0, alpha=1.0, v_h=1.6, v_r=0.5,
                t_r=0.1, t_s=0.3, b=0.07, c=0.2, z_s=0.1, z_r=0.02, mode="constant",
                reason="e2e test source",
            )))  # fmt: skip
            time.sleep(0.02)


if __name__ == "__main__":
    main()
