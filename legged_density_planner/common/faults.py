"""Fault injection specs (no rclpy): what a scenario's ``faults:`` list and ``--fault`` say.

A fault is one of

- ``shove``: a world-frame force (N) on the trunk from sim time ``t`` for ``duration`` s;
- ``kill`` / ``restart``: SIGKILL a node's process at sim time ``t`` / start it again
  (``--processes`` only; a restart needs an earlier kill of the same node);
- ``freeze``: SIGSTOP a node's process at sim time ``t``, SIGCONT ``duration`` wall seconds
  later (``--processes`` only);
- ``drop``: each message of a state topic lost with probability ``fraction`` (seeded);
- ``delay``: a state topic's messages held back by ``ms`` of their stamps' time;
- ``noise``: the bridge's sensor noise set to other values, from the start.

Every error is a ValueError naming the fault, the field and the value. The compact
command-line form is ``TYPE:key=value,key=value``, vectors with ``/``
(``shove:t=4,duration=0.1,force=0/60/0``).
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field

from legged_density_planner.common.validation import number_from_text

FAULT_TYPES = ("shove", "kill", "restart", "freeze", "drop", "delay", "noise")
STATE_TOPICS = ("/odom", "/joint_states", "/foot_contacts", "/imu")
PROCESS_NODES = ("planner", "body_planner", "nmpc", "wbc", "estimator", "bridge", "control_loop")
# noise: the sensor's keys and the bridge parameter each one sets
NOISE_PARAMETERS = {
    "imu": {"gyro_noise_density": "imu_gyro_noise_density", "accel_noise_density": "imu_accel_noise_density",
            "orientation_noise": "imu_orientation_noise"},
    "encoders": {"position": "encoder_position_noise", "velocity": "encoder_velocity_noise"},
}
MAX_SHOVE_N = 1000.0
_FIELDS = {"shove": {"t", "duration", "force"}, "kill": {"node", "t"}, "restart": {"node", "t"},
           "freeze": {"node", "t", "duration"}, "drop": {"topic", "fraction", "seed"},
           "delay": {"topic", "ms"}, "noise": {"sensor", "t"} | {k for v in NOISE_PARAMETERS.values() for k in v}}
_REQUIRED = {"shove": ("t", "duration", "force"), "kill": ("node", "t"), "restart": ("node", "t"),
             "freeze": ("node", "t", "duration"), "drop": ("topic", "fraction"), "delay": ("topic", "ms"),
             "noise": ("sensor",)}


@dataclass(frozen=True)
class Fault:
    """One fault: its type and its validated fields (``t`` in sim seconds, 0 if it has none)."""

    type: str
    t: float = 0.0
    node: str = ""
    topic: str = ""
    duration: float = 0.0
    force: tuple = ()
    fraction: float = 0.0
    seed: int = 0
    ms: float = 0.0
    sensor: str = ""
    values: dict = field(default_factory=dict)   # noise: {bridge parameter: value}

    @property
    def process_fault(self) -> bool:
        return self.type in ("kill", "restart", "freeze")

    def describe(self) -> dict:
        """The fault as a plain mapping (summary.json, the bag's custom data)."""
        keys = {"shove": ("t", "duration", "force"), "kill": ("node", "t"), "restart": ("node", "t"),
                "freeze": ("node", "t", "duration"), "drop": ("topic", "fraction", "seed"),
                "delay": ("topic", "ms"), "noise": ("sensor", "values")}[self.type]
        out = {"type": self.type}
        for k in keys:
            v = getattr(self, k)
            out[k] = list(v) if isinstance(v, tuple) else (dict(v) if isinstance(v, dict) else v)
        return out


def _number(name: str, value, *, minimum=None, maximum=None, strict_min=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if minimum is not None and (x <= minimum if strict_min else x < minimum):
        raise ValueError(f"{name} must be {'>' if strict_min else '>='} {minimum:g}, got {value!r}")
    if maximum is not None and x > maximum:
        raise ValueError(f"{name} must be <= {maximum:g}, got {value!r}")
    return x


def _choice(name: str, value, choices) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def parse_fault(raw, where: str = "fault") -> Fault:
    """One fault from its mapping (a ``faults:`` entry); ``where`` names it in errors."""
    if not isinstance(raw, dict):
        raise ValueError(f"{where} must be a mapping with a type, got {raw!r}")
    kind = _choice(f"{where}.type", raw.get("type"), FAULT_TYPES)
    unknown = sorted(set(raw) - _FIELDS[kind] - {"type"})
    if unknown:
        raise ValueError(f"{where}: unknown fields {unknown} for a {kind} fault (known: {sorted(_FIELDS[kind])})")
    missing = [k for k in _REQUIRED[kind] if k not in raw]
    if missing:
        raise ValueError(f"{where}: a {kind} fault needs {missing}")
    f = {}
    if "t" in raw:
        f["t"] = _number(f"{where}.t", raw["t"], minimum=0.0)
    if kind == "shove":
        f["duration"] = _number(f"{where}.duration", raw["duration"], minimum=0.0, strict_min=True)
        force = raw["force"]
        if not isinstance(force, (list, tuple)) or len(force) != 3:
            raise ValueError(f"{where}.force must be [fx, fy, fz] in N, got {force!r}")
        f["force"] = tuple(_number(f"{where}.force[{i}]", v, minimum=-MAX_SHOVE_N, maximum=MAX_SHOVE_N)
                           for i, v in enumerate(force))
    elif kind in ("kill", "restart", "freeze"):
        f["node"] = _choice(f"{where}.node", raw["node"], PROCESS_NODES)
        if kind == "freeze":
            f["duration"] = _number(f"{where}.duration", raw["duration"], minimum=0.0, strict_min=True, maximum=60.0)
    elif kind in ("drop", "delay"):
        f["topic"] = _choice(f"{where}.topic", raw["topic"], STATE_TOPICS)
        if kind == "drop":
            f["fraction"] = _number(f"{where}.fraction", raw["fraction"], minimum=0.0, maximum=0.99)
            seed = raw.get("seed", 0)
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise ValueError(f"{where}.seed must be an integer >= 0, got {seed!r}")
            f["seed"] = seed
        else:
            f["ms"] = _number(f"{where}.ms", raw["ms"], minimum=0.0, strict_min=True, maximum=10000.0)
    else:   # noise
        sensor = _choice(f"{where}.sensor", raw["sensor"], tuple(NOISE_PARAMETERS))
        if f.get("t", 0.0) != 0.0:
            raise ValueError(f"{where}.t: a noise fault applies from the start (t = 0), got {raw['t']!r}")
        keys = NOISE_PARAMETERS[sensor]
        wrong = sorted(k for k in raw if k not in keys and k not in ("type", "sensor", "t"))
        if wrong:
            raise ValueError(f"{where}: {wrong} are not {sensor} noise fields (known: {sorted(keys)})")
        values = {keys[k]: _number(f"{where}.{k}", raw[k], minimum=0.0, maximum=10.0) for k in keys if k in raw}
        if not values:
            raise ValueError(f"{where}: a {sensor} noise fault needs one of {sorted(keys)}")
        f.update(sensor=sensor, values=values)
    return Fault(type=kind, **f)


def parse_faults(raw, where: str = "faults") -> tuple:
    """A ``faults:`` list (None: none); restarts checked against the kills before them."""
    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise ValueError(f"{where} must be a list of faults, got {raw!r}")
    faults = tuple(parse_fault(entry, f"{where}[{k}]") for k, entry in enumerate(raw))
    check_sequence(faults, where)
    return faults


def check_sequence(faults, where: str = "faults") -> None:
    """Each restart comes after a kill of its node (in sim time) and before the next kill."""
    for k, f in enumerate(faults):
        if f.type != "restart":
            continue
        kills = [g.t for g in faults if g.type == "kill" and g.node == f.node and g.t < f.t]
        if not kills:
            raise ValueError(f"{where}[{k}]: restart of {f.node!r} at t = {f.t:g} s has no kill of "
                             f"{f.node!r} before it")


def _cli_value(text: str):
    """A number, a vector of numbers ``a/b/c``, or else the text (a topic such as /odom)."""
    if "/" in text:
        parts = [number_from_text(v) for v in text.split("/")]
        if all(isinstance(v, (int, float)) for v in parts):
            return parts
    return number_from_text(text)


def parse_cli_fault(text: str) -> Fault:
    """``TYPE:key=value,...`` (vectors ``a/b/c``), e.g. ``kill:node=nmpc,t=5``."""
    where = f"--fault {text!r}"
    kind, _, rest = text.partition(":")
    raw = {"type": kind.strip()}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"{where}: {item!r} must be key=value")
        raw[key.strip()] = _cli_value(value.strip())
    return parse_fault(raw, where)


def layout_nodes(processes: bool, separate_wbc: bool) -> tuple:
    """The node processes a layout has (what kill, restart and freeze can name)."""
    if not processes:
        return ()
    nodes = ["planner", "body_planner", "nmpc"]
    nodes += ["wbc", "estimator", "bridge"] if separate_wbc else ["control_loop"]
    return tuple(nodes)


def crossing_topics(processes: bool, separate_wbc: bool, state: str = "estimated") -> tuple:
    """The state topics that some node of the layout reads from another (where drop and delay act)."""
    if separate_wbc:
        return STATE_TOPICS if state == "estimated" else STATE_TOPICS[:3]
    return STATE_TOPICS[:3] if processes else ("/odom",)   # the NMPC process / only the planners


def check_layout(faults, processes: bool, separate_wbc: bool, state: str = "estimated") -> None:
    """Refuse the faults that the layout cannot apply (kill without --processes, a node it does
    not have as a process, a restart of the simulator, a topic nobody reads across nodes in it)."""
    nodes = layout_nodes(processes, separate_wbc)
    if not separate_wbc or state != "estimated":
        nodes = tuple(n for n in nodes if n != "estimator")
    crossing = crossing_topics(processes, separate_wbc, state)
    for f in faults:
        if f.process_fault:
            if not processes:
                raise ValueError(f"a {f.type} fault (node {f.node!r}) needs --processes: in one process there is "
                                 "no node process to signal")
            if f.node not in nodes:
                raise ValueError(f"{f.type} fault: node must be one of the layout's processes {list(nodes)}, "
                                 f"got {f.node!r}")
            if f.type == "restart" and f.node in ("control_loop", "bridge"):
                raise ValueError(f"restart of {f.node!r}: the simulator's process cannot be restarted (the world "
                                 "would start over); kill it only")
        if f.type in ("drop", "delay") and f.topic not in crossing:
            if f.topic == "/imu":
                raise ValueError(f"{f.type} fault: topic '/imu' crosses nodes only with --separate-wbc and the "
                                 "estimated state (the composed loop reads the IMU in process)")
            raise ValueError(f"{f.type} fault: topic {f.topic!r} crosses no nodes in this layout (read in the "
                             f"control loop's process); here: {list(crossing)}")
    check_sequence(faults)


class TopicFault:
    """The drop and delay faults of one topic, applied where a reader takes a message.

    ``admit(stamp, msg)`` takes one arriving message (its stamp in s) and returns the
    messages to hand on now, oldest first: none when it is dropped or still delayed.
    A delayed message goes on once a message stamped ``ms`` later has arrived (the
    stream's own time, so a lockstep run stays repeatable).
    """

    def __init__(self, fraction: float = 0.0, ms: float = 0.0, seed: int = 0):
        self.fraction, self.delay = fraction, ms * 1e-3
        self._rng = random.Random(seed)
        self._held: deque = deque()
        self.dropped = 0
        self.passed = 0

    def admit(self, stamp: float | None, msg) -> list:
        if self.fraction > 0.0 and self._rng.random() < self.fraction:
            self.dropped += 1
            return []
        if self.delay <= 0.0 or stamp is None:
            self.passed += 1
            return [msg]
        self._held.append((stamp, msg))
        out = []
        while self._held and self._held[0][0] <= stamp - self.delay + 1e-9:
            out.append(self._held.popleft()[1])
        self.passed += len(out)
        return out


def topic_faults(faults) -> dict:
    """{topic: {"fraction", "ms", "seed"}} of the drop and delay faults (JSON-able)."""
    out: dict = {}
    for f in faults:
        if f.type == "drop":
            out.setdefault(f.topic, {"fraction": 0.0, "ms": 0.0, "seed": 0}).update(fraction=f.fraction, seed=f.seed)
        elif f.type == "delay":
            out.setdefault(f.topic, {"fraction": 0.0, "ms": 0.0, "seed": 0}).update(ms=f.ms)
    return out


def noise_parameters(faults) -> dict:
    """The bridge parameters the noise faults set."""
    out = {}
    for f in faults:
        if f.type == "noise":
            out.update(f.values)
    return out


def timed_events(faults) -> list:
    """The faults that happen at a time, as (sim time, action, fault) in time order: shove_on,
    shove_off, kill, restart, freeze (its SIGCONT is timed by the wall clock)."""
    events = []
    for f in faults:
        if f.type == "shove":
            events += [(f.t, "shove_on", f), (f.t + f.duration, "shove_off", f)]
        elif f.process_fault:
            events.append((f.t, f.type, f))
    return sorted(events, key=lambda e: e[0])
