"""Gait schedule and the swing/stance finite-state machine (no rclpy).

A :class:`GaitSchedule` is a sequence of gait segments in time. Each periodic gait
gives every leg a phase offset; a leg is in stance while its phase is below the
duty factor. Switching gaits happens at a clean instant: stand -> trot at once
(the first pair lifts), trot -> stand at the next touchdown of the swinging pair.
The :class:`ContactFSM` corrects the schedule with the measured foot contacts:
an early touchdown ends the swing, a late one extends it until contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from legged_density_planner.common import contact
from legged_density_planner.common.contact import LATE, STANCE, SWING  # noqa: F401 (gait.SWING, ...)
from legged_density_planner.common.robot import LEGS


@dataclass(frozen=True)
class Gait:
    name: str
    period: float                 # s (ignored by stand)
    duty: float                   # fraction of the period in stance
    offsets: tuple                # phase offset per leg (FL, FR, RL, RR), in [0, 1)

    def __post_init__(self):
        if self.name != "stand":
            if not (0.1 <= self.period <= 5.0):
                raise ValueError(f"gait {self.name}: period must be in [0.1, 5] s, got {self.period}")
            if not (0.0 < self.duty < 1.0):
                raise ValueError(f"gait {self.name}: duty must be in (0, 1), got {self.duty}")
        if len(self.offsets) != len(LEGS):
            raise ValueError(f"gait {self.name}: needs {len(LEGS)} offsets, got {len(self.offsets)}")

    @property
    def is_stand(self) -> bool:
        return self.name == "stand"

    @property
    def stance_time(self) -> float:
        return math.inf if self.is_stand else self.duty * self.period

    @property
    def swing_time(self) -> float:
        return 0.0 if self.is_stand else (1.0 - self.duty) * self.period


STAND = Gait("stand", 1.0, 1.0 - 1e-9, (0.0, 0.0, 0.0, 0.0))


def make_gait(name: str, period: float = 0.5, duty: float = 0.5) -> Gait:
    """stand, trot (diagonal pairs), pace (lateral pairs), walk (one leg at a time)."""
    offsets = {
        "stand": (0.0, 0.0, 0.0, 0.0),
        "trot": (0.0, 0.5, 0.5, 0.0),     # FL+RR, then FR+RL
        "pace": (0.0, 0.5, 0.0, 0.5),     # FL+RL, then FR+RR
        "walk": (0.0, 0.5, 0.75, 0.25),   # FL, RR, FR, RL
    }
    if name not in offsets:
        raise ValueError(f"gait must be one of {sorted(offsets)}, got {name!r}")
    if name == "stand":
        return STAND
    # A leg's cycle starts with its swing (see GaitSchedule.phase): legs with offset 0 lift first.
    return Gait(name, period, duty, offsets[name])


@dataclass
class _Segment:
    start: float
    gait: Gait


@dataclass
class GaitSchedule:
    """Piecewise gaits in time; ``contact(t)`` tells which legs are scheduled in stance."""

    segments: list = field(default_factory=lambda: [_Segment(0.0, STAND)])

    @property
    def current(self) -> Gait:
        return self.segments[-1].gait

    def _segment_at(self, t: float) -> _Segment:
        seg = self.segments[0]
        for s in self.segments:
            if s.start <= t + 1e-12:
                seg = s
        return seg

    def gait_at(self, t: float) -> Gait:
        return self._segment_at(t).gait

    def phase(self, t: float) -> np.ndarray:
        """Per leg phase in [0, 1) of the gait cycle.

        A leg's cycle starts with its swing (liftoff at phase 0), then it is in
        stance from phase (1 - duty) to 1. Legs with offset 0 lift first.
        """
        seg = self._segment_at(t)
        if seg.gait.is_stand:
            return np.zeros(len(LEGS))
        cycles = (t - seg.start) / seg.gait.period
        return np.mod(cycles - np.asarray(seg.gait.offsets), 1.0)

    def contact(self, t: float) -> np.ndarray:
        seg = self._segment_at(t)
        if seg.gait.is_stand:
            return np.ones(len(LEGS), dtype=bool)
        return self.phase(t) >= 1.0 - seg.gait.duty - 1e-12

    def contact_table(self, t0: float, dt: float, n: int) -> np.ndarray:
        """(n, 4) scheduled contacts at the midpoints of n intervals of length dt: :meth:`contact`
        at each, a segment's nodes at once."""
        times = t0 + (np.arange(n) + 0.5) * dt
        table = np.ones((n, len(LEGS)), dtype=bool)
        starts = np.array([s.start for s in self.segments])
        index = np.maximum(np.searchsorted(starts, times + 1e-12, side="right") - 1, 0)   # as _segment_at
        for i in np.unique(index):
            seg, rows = self.segments[i], index == i
            if seg.gait.is_stand:
                continue
            phase = np.mod((times[rows, None] - seg.start) / seg.gait.period - np.asarray(seg.gait.offsets), 1.0)
            table[rows] = phase >= 1.0 - seg.gait.duty - 1e-12
        return table

    def swing_window(self, leg: int, t: float) -> tuple[float, float] | None:
        """(liftoff, touchdown) times of the swing containing t for ``leg``, or None in stance."""
        seg = self._segment_at(t)
        g = seg.gait
        if g.is_stand or self.contact(t)[leg]:
            return None
        ph = self.phase(t)[leg]
        liftoff = t - ph * g.period
        return liftoff, liftoff + g.swing_time

    def next_liftoff(self, leg: int, t: float, horizon: float = 5.0) -> float:
        """First time after t at which ``leg`` lifts (in contact just before, swinging from then on),
        within ``horizon`` (inf if none): within a gait segment the leg lifts at phase 0, at
        start + (offset + k) period; at a segment's start it lifts if the segment before had it
        in contact and this one has it swinging."""
        end = t + horizon + 1e-12
        for i, seg in enumerate(self.segments):
            seg_end = self.segments[i + 1].start if i + 1 < len(self.segments) else math.inf
            if seg_end <= t + 1e-12:
                continue
            if seg.start > end:
                break
            if i > 0 and seg.start > t + 1e-12 and self.contact(seg.start - 1e-9)[leg] \
                    and not self.contact(seg.start)[leg]:
                return seg.start
            g = seg.gait
            if g.is_stand:
                continue
            # the phase as contact() computes it, and its boundary as contact() draws it (a leg whose
            # phase is a hair below 1 stands and lifts at once: a tolerance here had it lift a period
            # later, and a last-bit difference in t moved a planned swing by that)
            lo, offset = max(t, seg.start), g.offsets[leg]
            k = math.floor((lo - seg.start) / g.period - offset) + 1
            lift = seg.start + (offset + k) * g.period
            if lift < seg_end - 1e-12:
                return lift if lift <= end else math.inf
        return math.inf

    def switch_to(self, gait: Gait, t: float) -> float:
        """Schedule ``gait`` at the first clean instant >= t; return that instant."""
        cur = self._segment_at(t)
        if cur.gait == gait:
            return t
        if cur.gait.is_stand:
            start = t
        else:
            # next instant when the legs that swing now have touched down: a multiple of
            # (1 - duty) * period since the segment start for the trot family
            g = cur.gait
            half = g.swing_time if g.duty >= 0.5 else g.period * (1.0 - g.duty)
            k = math.ceil((t - cur.start) / half - 1e-9)
            start = cur.start + k * half
            # all legs must be in stance right after the switch for a stand; ensure so
            while gait.is_stand and not self._all_stance_after(cur, start):
                start += half
        self.segments = [s for s in self.segments if s.start < start - 1e-12]
        self.segments.append(_Segment(start, gait))
        return start

    def _all_stance_after(self, seg: _Segment, t: float) -> bool:
        g = seg.gait
        ph = np.mod((t + 1e-6 - seg.start) / g.period - np.asarray(g.offsets), 1.0)
        swing = ph < 1.0 - g.duty
        # a leg just starting its swing is fine to keep down: only mid-swing legs are not
        return not np.any(swing & (ph > 1e-3))

    def prune(self, t: float) -> None:
        """Forget segments that ended before t (keeps the schedule short)."""
        keep = [s for s in self.segments if s.start > t]
        current = self._segment_at(t)
        self.segments = [current] + keep


@dataclass
class ContactFSM:
    """The paper's swing/stance state machine on top of the schedule, per leg.

    Each leg follows :func:`legged_density_planner.common.contact.leg_step`:
    - scheduled stance and contact -> STANCE
    - scheduled swing -> SWING, unless the foot touched down after ``early_fraction``
      of the swing: then STANCE (early touchdown ends the swing)
    - scheduled stance but no contact yet -> LATE: the swing is extended downward
      until contact
    """

    early_fraction: float = contact.EARLY_TOUCHDOWN_FRACTION
    state: list = field(default_factory=lambda: [STANCE] * len(LEGS))
    early: list = field(default_factory=lambda: [False] * len(LEGS))

    def update(self, schedule: GaitSchedule, t: float, contact_measured) -> list:
        scheduled = schedule.contact(t)
        for i in range(len(LEGS)):
            progress = 0.0
            if not scheduled[i]:
                window = schedule.swing_window(i, t)
                if window is not None:
                    progress = contact.swing_progress(t, window[0], window[1])
            self.state[i], self.early[i] = contact.leg_step(
                self.state[i], self.early[i], bool(scheduled[i]), bool(contact_measured[i]), progress,
                self.early_fraction)
        return list(self.state)

    def in_stance(self) -> np.ndarray:
        return np.array([s == STANCE for s in self.state])
