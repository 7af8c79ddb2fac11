"""Which speed override is in force when one or more safety sources publish.

Pure: times are passed in. Each source (a safety FIS instance) has its own gate (stale,
future-dated, out-of-order and malformed overrides are rejected) and its own watchdog. A
source *permits* motion while its watchdog is fresh, and *limits* k for as long as its last
word is recent. The override in force is the minimum k of the sources that limit it; when
no source is fresh, k_watchdog is 0 and the robot stops. The rules keep errors on the safe
side:

- a source's watchdog is fed at the time its override was *made* (receipt time minus the
  override's age), so an override that arrives already 90 ms old keeps the robot going only
  10 ms more, not a full timeout;
- but its k limits for one watchdog timeout from *receipt*: a replica that lags by just
  under the stale age, fresh for a few ms after each override, stops the robot between its
  overrides as it does on them;
- an override that is rejected but well formed limits its source's k to its k for one
  watchdog timeout from receipt too, until the source's next accepted override: a replica
  whose every override is stale (a lagging clock) or out of order still stops the robot,
  and never moves it (a later rejected one asking for more does not lift the limit, nor
  does an accepted one stamped before it: a future-dated k = 0 is the source's newest word);
- an override holds only while the measurement it was decided on is younger than the time
  its S allowed for (its T_R plus one control period): a safety FIS that keeps re-deciding
  on an old measurement, or an override that is slow to arrive, stops its source at k = 0.

Watchdog times are monotonic seconds (a wall-clock step must not extend them); stamps are
compared with the bridge's stamp clock (wall clock in realtime, simulation time in lockstep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.robot_bridge.speed_governor import OverrideGate, Watchdog

# More safety sources than this heard at once is a fault (a flood of source names, a FIS
# restarting in a loop): every period scans them all, so the robot stops instead.
MAX_SOURCES = 16


@dataclass(frozen=True)
class Rejection:
    """A rejected, well-formed override: it limits its source's k for a watchdog timeout
    from receipt, until the source's next accepted override."""

    k: float
    received_s: float
    stamp_ns: int  # when the override was made, by its source's clock
    source_stamp_ns: int
    reason: str
    override: object = None  # the caller's message, to explain a stop with


@dataclass(frozen=True)
class InForce:
    """The source whose override is in force, and the rejection that sets it, if one does."""

    source: str
    rejection: Rejection | None


@dataclass
class _Source:
    watchdog: Watchdog
    k: float = 0.0
    received_at: float = -math.inf  # when its last accepted override was received
    source_stamp_ns: int | None = None
    measurement_expires_at: float = -math.inf  # monotonic: after it, k counts as 0
    rejections: tuple[Rejection, ...] = ()  # since the last accepted override

    def k_at(self, now_s: float) -> float:
        return self.k if now_s <= self.measurement_expires_at else 0.0


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str
    held: bool = False  # rejected, and limiting its source's k for a watchdog timeout


class OverrideArbiter:
    def __init__(self, watchdog_timeout_s: float, max_age_ns: int) -> None:
        self._timeout_s = watchdog_timeout_s
        self._gate = OverrideGate(max_age_ns=max_age_ns)
        self._sources: dict[str, _Source] = {}
        self._newest_fed_at = -math.inf  # of any source, forgotten ones included
        self._crowded_at = -math.inf  # when a source beyond MAX_SOURCES was turned away

    def offer(
        self, source: str, seq: int, stamp_ns: int, k: float, source_stamp_ns: int,
        now_stamp_ns: int, now_s: float, *, measurement_valid_s: float,
        override: object = None,
    ) -> Verdict:  # fmt: skip
        """Pass one override through the gate; `now_s` is the monotonic time of receipt.

        `measurement_valid_s`: how long after `source_stamp_ns` (its capture) the override's
        measurement may still move the robot, the T_R its S assumed plus one control period.
        `override`: the message itself, kept with a rejection that limits k (see `in_force`).
        """
        entry = self._sources.get(source)
        if entry is None:
            self._forget_silent(now_s)
            if len(self._sources) >= MAX_SOURCES:
                self._crowded_at = now_s
                return Verdict(False, f"a source beyond {MAX_SOURCES} heard at once")
        accepted, reason = self._gate.accept(seq, stamp_ns, k, now_stamp_ns, source)
        if not accepted and reason.startswith("malformed"):
            return Verdict(False, reason)
        if entry is None:
            entry = self._sources[source] = _Source(Watchdog(self._timeout_s))
        if not accepted:
            # This one, newer and no higher, outlasts those asking for as much or more.
            live = tuple(r for r in entry.rejections
                         if self._within_timeout(r.received_s, now_s) and r.k < k)  # fmt: skip
            rejection = Rejection(k, now_s, stamp_ns, source_stamp_ns, reason, override)
            entry.rejections = (*live, rejection)
            return Verdict(False, reason, held=True)
        made_at = now_s - max(0, now_stamp_ns - stamp_ns) / 1e9
        entry.watchdog.feed(made_at)
        self._newest_fed_at = max(self._newest_fed_at, made_at)
        entry.received_at = now_s
        entry.k = k
        # Only the rejections it is newer than are answered by it.
        entry.rejections = tuple(r for r in entry.rejections if r.stamp_ns > stamp_ns)
        entry.source_stamp_ns = source_stamp_ns
        valid_ns = measurement_valid_s * 1e9 if math.isfinite(measurement_valid_s) else 0.0
        # A capture stamped after the override, or after now, is not trusted to be newer.
        capture_ns = min(source_stamp_ns, stamp_ns, now_stamp_ns)
        entry.measurement_expires_at = now_s + (capture_ns + valid_ns - now_stamp_ns) / 1e9
        return Verdict(True, reason)

    def _within_timeout(self, since_s: float, now_s: float) -> bool:
        return now_s - since_s <= self._timeout_s

    def _forget_silent(self, now_s: float) -> None:
        """Drop the sources unheard for two watchdog timeouts: they neither let the robot
        move nor limit it any more, and each new source name (every restart of a FIS) would
        otherwise be scanned every period. After two timeouts any override the gate last
        accepted from one (stamped at most its future tolerance ahead) is stale, so its
        ordering goes with it."""

        def silent(s: _Source) -> bool:
            heard = max((s.received_at, *(r.received_s for r in s.rejections)))
            return now_s - heard > 2 * self._timeout_s and s.watchdog.expired(now_s)

        kept = {name: s for name, s in self._sources.items() if not silent(s)}
        for name in self._sources.keys() - kept.keys():
            self._gate.forget(name)
        # A new dict, not deletions: the status thread may be reading the old one.
        self._sources = kept

    def crowded(self, now_s: float) -> bool:
        """Whether a source beyond MAX_SOURCES was turned away within a watchdog timeout:
        the robot stops meanwhile."""
        return self._within_timeout(self._crowded_at, now_s)

    def _snapshot(self) -> tuple[tuple[str, _Source], ...]:
        # The status thread reads while the control thread may add a source.
        return tuple(self._sources.items())

    def _any_fresh(self, now_s: float) -> bool:
        if self.crowded(now_s):
            return False
        return any(not s.watchdog.expired(now_s) for _, s in self._snapshot())

    def _limits(self, now_s: float) -> dict[str, tuple[float, float, Rejection | None]]:
        """Per source that limits k now: (its k, when it was heard, the rejection that sets
        it or None for its accepted override)."""
        limits = {}
        for name, s in self._snapshot():
            candidates = [(r.k, r.received_s, r) for r in s.rejections
                          if self._within_timeout(r.received_s, now_s)]  # fmt: skip
            if not s.watchdog.expired(now_s) or self._within_timeout(s.received_at, now_s):
                candidates.append((s.k_at(now_s), s.received_at, None))
            if candidates:
                limits[name] = min(candidates, key=lambda c: (c[0], -c[1]))
        return limits

    def k_watchdog(self, now_s: float) -> float:
        return 1.0 if self._any_fresh(now_s) else 0.0

    def k_override(self, now_s: float) -> float:
        """The minimum k of the sources that limit it (0 for one whose measurement has
        expired); 0 when no source is fresh."""
        if not self._any_fresh(now_s):
            return 0.0
        return min(k for k, _, _ in self._limits(now_s).values())

    def measurement_expired(self, now_s: float) -> bool:
        """Whether a source that limits k holds it at 0 because its measurement is too old
        (False when no source is fresh: the watchdog stops the robot then)."""
        limits = self._limits(now_s) if self._any_fresh(now_s) else {}
        return any(
            rejection is None and k == 0.0 and self._sources[name].k > 0.0
            for name, (k, _, rejection) in limits.items()
        )

    def age_s(self, now_s: float) -> float | None:
        """Age of the newest accepted override (from when it was made), None before any."""
        newest = self._newest_fed_at
        return None if newest == -math.inf else max(0.0, now_s - newest)

    def in_force(self, now_s: float) -> InForce | None:
        """The source whose override is in force: of those that limit k, the one with the
        least k (of those, the one heard last); None when no source is fresh."""
        if not self._any_fresh(now_s):
            return None
        limits = self._limits(now_s)
        source = min(limits, key=lambda n: (limits[n][0], -limits[n][1]))
        return InForce(source, limits[source][2])

    def source_stamp_ns(self, now_s: float) -> int | None:
        """Capture stamp behind the override in force."""
        in_force = self.in_force(now_s)
        if in_force is None:
            return None
        if in_force.rejection is not None:
            return in_force.rejection.source_stamp_ns
        return self._sources[in_force.source].source_stamp_ns
