"""The lost-person hold: somebody who slowed the robot and then vanished holds it stopped.

Consumes, for each valid closest-point measurement, its capture time, the closest track and
distance, every track in view with its distance to the robot (the clusters the closest pair
was taken over and the tracks merged into them), and afterwards whether the decision on the
closest track slowed the robot (k < 1). Produces the reason the robot is held, or None. Pure.

A worker does not vanish beside the robot: perception lost them. Every track that slowed
the robot is a sighting: when, how near, and who else was in view then (they are somebody
else, whatever they do later). Sightings are kept while the robot is held, so a second
person who comes near during one hold and then vanishes holds it in turn.

A sighting is in view again when a track within the reach the person could have covered
since (2.0 m/s, plus Z_S) is their own (closest or not) or one that was not in view beside
them (perception finding them again under a new id); one track is one person. No track is
taken nearer than the closest point, so a sighting is found only where going by the closest
distance alone would also find it. A person found again is sighted where they could be at
most, so the reach never grows faster than 2.0 m/s. People in view who did not slow the
robot keep their sightings within the widest nu*S anybody could have. A sighting lost for
`hold_s` of measurements is dropped; a gap in the measurements (perception silent: the
robot is stopped on the stale input meanwhile) counts as at most `gap_credit_s`, so the
hold needs measurements to end, and yet always ends.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass


@dataclass
class Sighting:
    capture_s: float
    distance_m: float
    track: int
    others: frozenset[int]
    lost_since_s: float | None = None  # None: in view
    last_lost_s: float = -math.inf


class LostPersonHold:
    def __init__(
        self, hold_s: float, gap_credit_s: float, human_speed_m_s: float, z_s_m: float
    ) -> None:
        self.hold_s = hold_s
        self.gap_credit_s = gap_credit_s
        self.human_speed_m_s = human_speed_m_s
        self.z_s_m = z_s_m
        self._lost: list[Sighting] = []
        self._seen: dict[int, Sighting] = {}

    @property
    def sightings(self) -> tuple[Sighting, ...]:
        return (*self._lost, *self._seen.values())

    def update(
        self, capture_s: float, closest_distance_m: float, tracks: Mapping[int, float]
    ) -> str | None:
        """Account one measurement (`tracks` empty: nobody present); why the robot is held,
        or None."""
        sightings = self.sightings
        found = self._assign(sightings, capture_s, closest_distance_m, tracks)
        lost: list[Sighting] = []
        seen: dict[int, Sighting] = {}
        for index, sighting in enumerate(sightings):
            if index not in found:
                if self._still_held(sighting, capture_s):
                    lost.append(sighting)
                continue
            track, distance = found[index]
            # Where they could be at most, not where the track is: Z_S is added once.
            elapsed = max(capture_s - sighting.capture_s, 0.0)
            distance = min(distance, sighting.distance_m + self.human_speed_m_s * elapsed)
            seen[track] = Sighting(capture_s, distance, track, frozenset(tracks) - {track})
        self._lost, self._seen = lost, seen
        if not lost:
            return None
        nearest = min(lost, key=lambda s: s.distance_m)
        return (f"person lost from view {nearest.distance_m:.2f} m from the robot "
                f"{capture_s - nearest.capture_s:.2f} s ago")  # fmt: skip

    def record(
        self, capture_s: float, closest_track: int, closest_distance_m: float,
        tracks: Mapping[int, float], slowed: bool, near_m: float,
    ) -> None:  # fmt: skip
        """The decision on the closest track of the measurement just updated: slowing (or
        stopping, whatever the reason) makes it a sighting. Otherwise the people in view keep
        their sightings only within `near_m`, the widest nu*S anybody could have (S is the
        closest person's only)."""
        if slowed:
            # A person just found again on this track stays where they could be at most.
            found = self._seen.get(closest_track)
            distance = min(closest_distance_m, found.distance_m if found else math.inf)
            others = frozenset(tracks) - {closest_track}
            self._seen[closest_track] = Sighting(capture_s, distance, closest_track, others)
        else:
            self._seen = {t: s for t, s in self._seen.items() if s.distance_m < near_m}

    def _assign(
        self, sightings: tuple[Sighting, ...], capture_s: float, closest_distance_m: float,
        tracks: Mapping[int, float],
    ) -> dict[int, tuple[int, float]]:  # fmt: skip
        """Sighting index -> (track, distance) of those in view: one person per track, their
        own track first, then the nearest."""
        pairs = []
        for index, sighting in enumerate(sightings):
            elapsed = max(capture_s - sighting.capture_s, 0.0)
            reach = sighting.distance_m + self.human_speed_m_s * elapsed + self.z_s_m
            for track, distance in tracks.items():
                distance = max(distance, closest_distance_m)  # none nearer than the closest
                if track not in sighting.others and distance <= reach:
                    pairs.append((track != sighting.track, distance, index, track))
        found: dict[int, tuple[int, float]] = {}
        taken: set[int] = set()
        for _, distance, index, track in sorted(pairs):
            if index not in found and track not in taken:
                found[index] = (track, distance)
                taken.add(track)
        return found

    def _still_held(self, sighting: Sighting, capture_s: float) -> bool:
        if sighting.lost_since_s is None:
            sighting.lost_since_s = capture_s
        elif capture_s - sighting.last_lost_s > self.gap_credit_s:
            sighting.lost_since_s += capture_s - sighting.last_lost_s - self.gap_credit_s
        sighting.last_lost_s = max(sighting.last_lost_s, capture_s)
        return capture_s - sighting.lost_since_s <= self.hold_s
