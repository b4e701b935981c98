"""What a bag player decides, without rclpy: which topics, in what order, at which wall time.

:mod:`legged_density_planner.stack.player` (``legged-nav replay``) puts these on the ROS
graph. The time map of a replay is

    b(w) = b_a + rate * (w - w_a)       bag time b (ns) at wall time w (s)

re-anchored (b_a, w_a) whenever the rate changes, playback resumes, or a message is
stepped through while paused; while paused b stays at b_a. A message stamped s is due at
w(s) = w_a + (s - b_a) / rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, NamedTuple

from legged_density_planner.common.validation import nonnegative_number, number_in_range, positive_number
from legged_density_planner.ros import topics as stack_topics
from legged_density_planner.stack import bag

DEFAULT_CLOCK_RATE = 100.0      # Hz of the generated /clock when the bag has none
RATE_RANGE = (1e-3, 1e3)        # bag seconds per wall second


def parse_remap(text: str) -> tuple[str, str]:
    """``"/from:=/to"`` -> ("/from", "/to"); names without a leading slash get one."""
    if ":=" not in text:
        raise ValueError(f"--remap needs FROM:=TO, got {text!r}")
    src, dst = (part.strip() for part in text.split(":=", 1))
    if not src or not dst:
        raise ValueError(f"--remap needs FROM:=TO with both names, got {text!r}")
    return ("/" + src.lstrip("/"), "/" + dst.lstrip("/"))


@dataclass(frozen=True)
class PlaybackOptions:
    """The player's options (``legged-nav replay --help`` explains each)."""

    rate: float = 1.0
    loop: bool = False
    topics: tuple = ()              # only these (empty: all)
    exclude: tuple = ()
    start_offset: float = 0.0       # s of bag time skipped from its start
    paused: bool = False
    remap: tuple = ()               # ((from, to), ...)
    clock_rate: float | None = None  # generate /clock at this rate (Hz) instead of the bag's
    progress_period: float = 1.0    # s of wall time between progress lines (0: none)

    def __post_init__(self):
        number_in_range("rate", self.rate, *RATE_RANGE)
        nonnegative_number("start_offset", self.start_offset)
        if self.clock_rate is not None:
            positive_number("clock_rate", self.clock_rate)
        nonnegative_number("progress_period", self.progress_period)
        for name in self.topics + self.exclude:
            if not isinstance(name, str) or not name.startswith("/"):
                raise ValueError(f"topic names must start with '/', got {name!r}")
        targets = [dst for _, dst in self.remap]
        if len(set(targets)) != len(targets):
            raise ValueError(f"two topics remapped to one name: {targets!r}")


class PlayedTopic(NamedTuple):
    """A bag topic the player publishes: its bag name, the name it goes out on, type and QoS."""

    topic: str
    name: str
    msgtype: str
    offered_qos: tuple


@dataclass
class Selection:
    """The bag's topics split into the played ones and the skipped ones (with why)."""

    played: list
    skipped: list                 # [(topic, reason)]
    clock: str                    # "bag" (its /clock is played), "generated" or "none"
    clock_rate: float | None
    clock_topic: str = "/clock"   # the bag's clock (in its namespace), played or generated


def select(info: bag.BagInfo, options: PlaybackOptions, known_type=lambda msgtype: True) -> Selection:
    """Which of the bag's topics are played (``--topics``, ``--exclude``, ``known_type``:
    a type the player can publish) and where /clock comes from (the bag's clock topic: ``/NS/clock`` for a run under a namespace)."""
    remap = dict(options.remap)
    clock = bag.resolve_in(info, stack_topics.CLOCK)
    missing = [t for t in options.topics if t not in info.topics]
    played, skipped = [], [(t, "not in the bag") for t in missing]
    for topic, ti in sorted(info.topics.items()):
        if options.topics and topic not in options.topics:
            continue
        if topic in options.exclude:
            skipped.append((topic, "excluded"))
            continue
        if topic == clock and options.clock_rate is not None:
            skipped.append((topic, f"{clock} generated at {options.clock_rate:g} Hz instead"))
            continue
        if not known_type(ti.msgtype):
            skipped.append((topic, f"unknown message type {ti.msgtype}"))
            continue
        played.append(PlayedTopic(topic, remap.get(topic, topic), ti.msgtype, ti.offered_qos))
    if any(p.topic == clock for p in played):
        return Selection(played, skipped, "bag", None, clock)
    if clock in options.exclude:
        return Selection(played, skipped, "none", None, clock)
    return Selection(played, skipped, "generated", options.clock_rate or DEFAULT_CLOCK_RATE,
                     remap.get(clock, clock))


def is_latched(offered_qos) -> bool:
    """A topic re-latched on replay: every offered profile is transient local (rosbag2's rule)."""
    return bool(offered_qos) and all(getattr(q.durability, "name", "") == "TRANSIENT_LOCAL" for q in offered_qos)


class TimeMap:
    """Bag time <-> wall time of a replay at ``rate``, with pause (module docstring)."""

    def __init__(self, bag_ns: int, wall: float, rate: float = 1.0, paused: bool = False):
        self.rate = positive_number("rate", rate)
        self.bag_anchor, self.wall_anchor, self.paused = int(bag_ns), float(wall), bool(paused)

    def bag_now(self, wall: float) -> int:
        if self.paused:
            return self.bag_anchor
        return self.bag_anchor + int(round((wall - self.wall_anchor) * self.rate * 1e9))

    def due(self, stamp_ns: int) -> float:
        """Wall time at which bag time ``stamp_ns`` comes (inf while paused)."""
        if self.paused:
            return math.inf
        return self.wall_anchor + (stamp_ns - self.bag_anchor) * 1e-9 / self.rate

    def anchor(self, bag_ns: int, wall: float) -> None:
        self.bag_anchor, self.wall_anchor = int(bag_ns), float(wall)

    def pause(self, wall: float) -> None:
        if not self.paused:
            self.anchor(self.bag_now(wall), wall)
            self.paused = True

    def resume(self, wall: float) -> None:
        if self.paused:
            self.wall_anchor = float(wall)
            self.paused = False

    def set_rate(self, rate: float, wall: float) -> None:
        rate = number_in_range("rate", rate, *RATE_RANGE)
        self.anchor(self.bag_now(wall), wall)
        self.rate = rate


class Event(NamedTuple):
    """One thing to publish at bag time ``stamp`` (ns): a recorded message (raw CDR) or a
    generated /clock (``topic`` is None, ``raw`` empty)."""

    stamp: int
    topic: str | None
    raw: bytes


def events(path, played_topics, start_ns: int, end_ns: int, clock_rate: float | None) -> Iterator[Event]:
    """The bag's messages of ``played_topics`` from ``start_ns`` on, in time order, merged
    with /clock ticks every 1/clock_rate s from ``start_ns`` (if ``clock_rate``).
    Raises :class:`bag.BagError` for a bag that breaks off (truncated or corrupt)."""
    period = None if clock_rate is None else int(round(1e9 / clock_rate))
    next_clock = start_ns
    for stamp, topic, raw in bag.iter_raw(path, played_topics, start_ns):
        while period is not None and next_clock <= stamp:
            yield Event(next_clock, None, b"")
            next_clock += period
        yield Event(stamp, topic, raw)
    while period is not None and next_clock <= end_ns:
        yield Event(next_clock, None, b"")
        next_clock += period


def progress_line(bag_ns: int, start_ns: int, end_ns: int, rate: float, paused: bool) -> str:
    """``bag time 12.345 s / 29.070 s (42.5 %)  rate 1.00  playing``: times from the bag's start."""
    span = max(end_ns - start_ns, 1)
    done = min(max(bag_ns - start_ns, 0), span)
    return (f"bag time {done * 1e-9:8.3f} s / {span * 1e-9:.3f} s ({100.0 * done / span:5.1f} %)  "
            f"rate {rate:.2f}  {'paused' if paused else 'playing'}")


def check_bag(path) -> bag.BagInfo:
    """The bag's metadata, or :class:`bag.BagError` naming what is wrong with ``path``."""
    path = Path(path)
    info = bag.bag_info(path)
    if not info.topics:
        raise bag.BagError(f"{path}: a rosbag2 without topics")
    return info
