"""Safety behaviour of the robot bridge: override gate, watchdog and speed governor.

Data flow each control period: incoming speed overrides pass :class:`OverrideGate`; only
accepted ones feed the :class:`Watchdog`; :class:`SpeedGovernor` turns the latest accepted
override and the watchdog verdict into the speed scale actually written to the controller.

Everything here is pure: the caller passes the current time in (seconds as float for the
watchdog and governor, integer nanoseconds for message stamps), and it must come from a
monotonic clock.  Nothing reads a clock, sleeps or logs.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from numbers import Integral, Real

DEFAULT_WATCHDOG_TIMEOUT_S = 0.1
# Stamps up to this far ahead of the bridge clock are tolerated (clock granularity and skew
# between processes on one host); anything further is a broken or foreign clock.
DEFAULT_FUTURE_TOLERANCE_NS = 5_000_000


class Watchdog:
    """Grants full speed only while valid overrides keep arriving.

    ``k_watchdog`` is 0.0 when nothing has been fed within ``timeout_s`` (including never) and
    1.0 otherwise.
    """

    def __init__(self, timeout_s: float = DEFAULT_WATCHDOG_TIMEOUT_S) -> None:
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ValueError(f"timeout_s must be finite and > 0, got {timeout_s}")
        self._timeout_s = timeout_s
        self._last_feed: float | None = None

    @property
    def timeout_s(self) -> float:
        return self._timeout_s

    @property
    def last_feed(self) -> float | None:
        return self._last_feed

    def feed(self, now: float) -> None:
        """Record that a valid override arrived at ``now``."""
        if not math.isfinite(now):
            raise ValueError("feed time must be finite")
        # Feeds only ever push the deadline later; an older time than recorded changes nothing.
        if self._last_feed is None or now > self._last_feed:
            self._last_feed = now

    def expired(self, now: float) -> bool:
        return self._last_feed is None or now - self._last_feed > self._timeout_s

    def k_watchdog(self, now: float) -> float:
        return 0.0 if self.expired(now) else 1.0


class GovernorMode(enum.Enum):
    """What the governed speed scale is doing."""

    STOPPED = "stopped"  # applied k == 0
    STOPPING = "stopping"  # decelerating towards a lower target (not necessarily zero)
    REDUCED = "reduced"  # 0 < k < 1, steady or rising
    FULL = "full"  # applied k == 1


class SpeedGovernor:
    """Rate-limits the speed scale written to the controller.

    The target is ``min(k_override, k_watchdog)`` clipped to [0, 1] (a non-finite override
    counts as 0).  A lower target takes effect in the same step and the scale then falls at
    ``1 / stop_time_s`` per second, the braking model the safety distance assumes: a stop from
    full speed takes ``stop_time_s`` at constant deceleration.  A higher target is approached at
    ``rise_rate_per_s``.  The governor starts stopped.
    """

    def __init__(self, stop_time_s: float, rise_rate_per_s: float, initial_k: float = 0.0) -> None:
        for name, value in (("stop_time_s", stop_time_s), ("rise_rate_per_s", rise_rate_per_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if not (math.isfinite(initial_k) and 0.0 <= initial_k <= 1.0):
            raise ValueError(f"initial_k must lie in [0, 1], got {initial_k}")
        self._stop_time_s = stop_time_s
        self._rise_rate = rise_rate_per_s
        self._applied = initial_k
        self._target = initial_k

    @property
    def stop_time_s(self) -> float:
        return self._stop_time_s

    @property
    def applied(self) -> float:
        """The speed scale produced by the last step."""
        return self._applied

    @property
    def target(self) -> float:
        return self._target

    @property
    def mode(self) -> GovernorMode:
        if self._applied == 0.0:
            return GovernorMode.STOPPED
        if self._target < self._applied:
            return GovernorMode.STOPPING
        if self._applied == 1.0:
            return GovernorMode.FULL
        return GovernorMode.REDUCED

    def step(self, k_override: float, k_watchdog: float, dt: float) -> float:
        """Advance one control period of ``dt`` seconds and return the applied scale."""
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt must be finite and >= 0, got {dt}")
        self._target = _safe_target(k_override, k_watchdog)
        if self._target < self._applied:
            self._applied = max(self._target, self._applied - dt / self._stop_time_s)
        else:
            self._applied = min(self._target, self._applied + dt * self._rise_rate)
        return self._applied

    def reset(self) -> None:
        """Stopped at once: after a fault zeroed the controller's register, speed rises
        again from 0 at the rise rate."""
        self._applied = self._target = 0.0

    def stopping_time(self, k: float = 1.0) -> float:
        """Time to stop from speed scale ``k`` under the braking model."""
        return k * self._stop_time_s

    def stopping_distance(self, v: float, k: float = 1.0) -> float:
        """Distance travelled while stopping from speed ``v`` reached at scale ``k``.

        The scale, hence the speed, ramps linearly to zero over ``k * stop_time_s``, so the
        distance is ``v * k * stop_time_s / 2``.  The default k = 1 is the worst case
        ``v * stop_time_s / 2`` used for the protective separation distance.
        """
        return v * self.stopping_time(k) / 2.0


def _safe_target(k_override: float, k_watchdog: float) -> float:
    return min(_unit_interval(k_override), _unit_interval(k_watchdog))


def _unit_interval(k: float) -> float:
    # NaN would slip through min()/max() (its comparisons are all false) and +inf would
    # clip to full speed: any non-finite k means "stop".
    return min(max(k, 0.0), 1.0) if math.isfinite(k) else 0.0


@dataclass(frozen=True)
class _Accepted:
    seq: int
    stamp_ns: int


class OverrideGate:
    """Rejects malformed, stale, future-dated, duplicate or out-of-order speed overrides.

    Ordering is tracked per publisher ``source``.  The publisher's stamp is the authority on
    recency: a message is accepted only if its stamp is newer than the last accepted one from
    that source, or equal to it with a higher sequence number.  This covers a publisher restart:
    its sequence numbers start again from zero, but its stamps keep increasing, so the first
    message after the restart is accepted and becomes the new baseline; whereas a delayed or
    replayed message carries an old stamp and is rejected whatever its sequence number.  A
    higher sequence number with an older stamp is rejected too (applying it would move the
    command back in time).
    """

    def __init__(
        self,
        max_age_ns: int = int(DEFAULT_WATCHDOG_TIMEOUT_S * 1e9),
        future_tolerance_ns: int = DEFAULT_FUTURE_TOLERANCE_NS,
    ) -> None:
        if max_age_ns <= 0 or future_tolerance_ns < 0:
            raise ValueError("need max_age_ns > 0 and future_tolerance_ns >= 0")
        self._max_age_ns = int(max_age_ns)
        self._future_tolerance_ns = int(future_tolerance_ns)
        self._last: dict[str, _Accepted] = {}

    def accept(
        self, seq: int, stamp_ns: int, k: float, now_ns: int, source: str = ""
    ) -> tuple[bool, str]:
        """Whether to act on an override, and why (the reason is meant for logs and metrics)."""
        malformed = _malformed(seq, stamp_ns, k, now_ns)
        if malformed:
            return False, malformed
        age_ns = now_ns - stamp_ns
        if age_ns > self._max_age_ns:
            return False, f"stale: stamp {age_ns / 1e6:.1f} ms old"
        if -age_ns > self._future_tolerance_ns:
            return False, f"stamp {-age_ns / 1e6:.1f} ms in the future"
        last = self._last.get(source)
        reason = "accepted"
        if last is not None:
            if stamp_ns == last.stamp_ns and seq == last.seq:
                return False, f"duplicate of seq {seq}"
            if stamp_ns < last.stamp_ns or (stamp_ns == last.stamp_ns and seq < last.seq):
                return False, f"out of order: seq {seq} is older than accepted seq {last.seq}"
            if seq <= last.seq:
                reason = "accepted: source restarted (sequence reset, newer stamp)"
        self._last[source] = _Accepted(int(seq), int(stamp_ns))
        return True, reason

    def forget(self, source: str) -> None:
        """Drop a source's ordering: only once its last accepted stamp is older than the
        stale age, or a replay of that override would be taken as new."""
        self._last.pop(source, None)


# int64 nanoseconds, as `common.messages.Stamp` bounds them: beyond, arithmetic on the
# stamp (a float age for a log line) overflows.
_MAX_STAMP_NS = 2**63 - 1


def _is_int(value: object) -> bool:
    return isinstance(value, Integral) and not isinstance(value, bool)


def _malformed(seq: int, stamp_ns: int, k: float, now_ns: int) -> str:
    """Why the fields are unusable, or the empty string when they are well formed."""
    # Fields come off the wire, so the annotated types are checked rather than trusted.
    if not _is_int(seq) or seq < 0:
        return f"malformed: seq {seq!r} is not a non-negative integer"
    if not _is_int(stamp_ns) or not _is_int(now_ns):
        return "malformed: stamps must be integer nanoseconds"
    if not -_MAX_STAMP_NS <= stamp_ns <= _MAX_STAMP_NS:
        return f"malformed: stamp {stamp_ns} is beyond int64 nanoseconds"
    if not isinstance(k, Real) or isinstance(k, bool) or not math.isfinite(k):
        return f"malformed: k {k!r} is not a finite number"
    if not 0.0 <= k <= 1.0:
        return f"malformed: k {k} outside [0, 1]"
    return ""
