"""Which speed override is in force when one or more safety sources publish.

Pure: times are passed in. Each source (a safety FIS instance) has its own gate (stale,
future-dated, out-of-order and malformed overrides are rejected) and its own watchdog. The
override in force is the minimum k of the sources that are fresh; when none is, k_watchdog is
0 and the robot stops. Two rules keep errors on the safe side:

- a source's watchdog is fed at the time its override was *made* (receipt time minus the
  override's age), so an override that arrives already 90 ms old keeps the robot going only
  10 ms more, not a full timeout;
- an override that is rejected but well formed and asks for *less* speed than its source's
  current one still lowers that source's k (it does not feed the watchdog);
- an override holds only while the measurement it was decided on is younger than the time
  its S allowed for (its T_R plus one control period): a safety FIS that keeps re-deciding
  on an old measurement, or an override that is slow to arrive, stops its source at k = 0;
- a source that is not fresh (never accepted, or its watchdog expired: a replica whose
  clock is off, or which lags, so that every override it sends is stale) still holds k at
  most at the k of its newest well-formed override for one watchdog timeout from receipt.
  Such a hold only ever lowers k: it never makes the robot move, and the source's next
  accepted override ends it.

Watchdog times are monotonic seconds (a wall-clock step must not extend them); stamps are
compared with the bridge's stamp clock (wall clock in realtime, simulation time in lockstep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.robot_bridge.speed_governor import OverrideGate, Watchdog


@dataclass
class _Source:
    watchdog: Watchdog
    k: float = 0.0
    fed_at: float = -math.inf
    source_stamp_ns: int | None = None
    measurement_expires_at: float = -math.inf  # monotonic: after it, k counts as 0

    def k_at(self, now_s: float) -> float:
        return self.k if now_s <= self.measurement_expires_at else 0.0


@dataclass
class _Hold:
    """The k of a rejected override from a source that is not fresh, from its receipt."""

    k: float
    received_s: float
    source_stamp_ns: int
    reason: str


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str
    lowered: bool = False  # a rejected override that lowered a fresh source's k
    held: bool = False  # a rejected override from a source not fresh, held for a timeout


class OverrideArbiter:
    def __init__(self, watchdog_timeout_s: float, max_age_ns: int) -> None:
        self._timeout_s = watchdog_timeout_s
        self._gate = OverrideGate(max_age_ns=max_age_ns)
        self._sources: dict[str, _Source] = {}
        self._holds: dict[str, _Hold] = {}

    def offer(
        self, source: str, seq: int, stamp_ns: int, k: float, source_stamp_ns: int,
        now_stamp_ns: int, now_s: float, *, measurement_valid_s: float,
    ) -> Verdict:  # fmt: skip
        """Pass one override through the gate; `now_s` is the monotonic time of receipt.

        `measurement_valid_s`: how long after `source_stamp_ns` (its capture) the override's
        measurement may still move the robot, the T_R its S assumed plus one control period.
        """
        accepted, reason = self._gate.accept(seq, stamp_ns, k, now_stamp_ns, source)
        entry = self._sources.get(source)
        if not accepted:
            if reason.startswith("malformed"):
                return Verdict(False, reason)
            if entry is None or entry.watchdog.expired(now_s):
                self._holds[source] = _Hold(k, now_s, source_stamp_ns, reason)
                return Verdict(False, reason, held=True)
            lowered = 0.0 <= k < entry.k
            if lowered:
                entry.k = k
            return Verdict(False, reason, lowered)
        self._holds.pop(source, None)
        if entry is None:
            entry = self._sources[source] = _Source(Watchdog(self._timeout_s))
        made_at = now_s - max(0, now_stamp_ns - stamp_ns) / 1e9
        entry.watchdog.feed(made_at)
        entry.fed_at = max(entry.fed_at, made_at)
        entry.k = k
        entry.source_stamp_ns = source_stamp_ns
        valid_ns = measurement_valid_s * 1e9 if math.isfinite(measurement_valid_s) else 0.0
        # A capture stamped after the override, or after now, is not trusted to be newer.
        capture_ns = min(source_stamp_ns, stamp_ns, now_stamp_ns)
        entry.measurement_expires_at = now_s + (capture_ns + valid_ns - now_stamp_ns) / 1e9
        return Verdict(True, reason)

    def _fresh_by_name(self, now_s: float) -> dict[str, _Source]:
        # A snapshot: the status thread reads while the control thread may add a source.
        items = tuple(self._sources.items())
        return {name: s for name, s in items if not s.watchdog.expired(now_s)}

    def _fresh(self, now_s: float) -> list[_Source]:
        return list(self._fresh_by_name(now_s).values())

    def _holding(self, now_s: float) -> dict[str, _Hold]:
        items = tuple(self._holds.items())
        return {name: h for name, h in items if now_s - h.received_s <= self._timeout_s}

    def _limits(self, now_s: float) -> dict[str, tuple[float, float]]:
        """Per source that limits k now: (its k, when it was fed or its hold received)."""
        limits = {n: (s.k_at(now_s), s.fed_at) for n, s in self._fresh_by_name(now_s).items()}
        for name, hold in self._holding(now_s).items():
            limits[name] = (hold.k, hold.received_s)
        return limits

    def k_watchdog(self, now_s: float) -> float:
        return 1.0 if self._fresh(now_s) else 0.0

    def k_override(self, now_s: float) -> float:
        """The minimum k of the fresh sources (0 for one whose measurement has expired) and
        of the holds; 0 when no source is fresh."""
        if not self._fresh(now_s):
            return 0.0
        return min(k for k, _ in self._limits(now_s).values())

    def measurement_expired(self, now_s: float) -> bool:
        """Whether a fresh source is held at 0 because its measurement is too old."""
        return any(s.k > 0.0 and s.k_at(now_s) == 0.0 for s in self._fresh(now_s))

    def age_s(self, now_s: float) -> float | None:
        """Age of the newest accepted override (from when it was made), None before any."""
        newest = max((s.fed_at for s in tuple(self._sources.values())), default=-math.inf)
        return None if newest == -math.inf else max(0.0, now_s - newest)

    def source_in_force(self, now_s: float) -> str | None:
        """The source whose override is in force: of the fresh ones and the holds, the one
        with the least k (of those, the one fed last); None when none is fresh."""
        if not self._fresh(now_s):
            return None
        limits = self._limits(now_s)
        return min(limits, key=lambda n: (limits[n][0], -limits[n][1]))

    def hold_in_force(self, now_s: float) -> str | None:
        """Why the source in force holds k, when a rejected override of its does: else None."""
        hold = self._holding(now_s).get(self.source_in_force(now_s) or "")
        return None if hold is None else hold.reason

    def source_stamp_ns(self, now_s: float) -> int | None:
        """Capture stamp behind the override in force."""
        source = self.source_in_force(now_s)
        if source is None:
            return None
        hold = self._holding(now_s).get(source)
        return hold.source_stamp_ns if hold is not None else self._sources[source].source_stamp_ns

    @property
    def sources(self) -> tuple[str, ...]:
        return tuple(self._sources)
