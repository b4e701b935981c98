"""The bringup's fault injector: a run's timed faults applied at their sim times.

A shove goes to the bridge as a world-frame wrench on ``/bridge/base_wrench`` (and zero
when it ends); kill, restart and freeze signal the node processes the bringup owns
(SIGKILL, a fresh start, SIGSTOP then SIGCONT after ``duration`` wall seconds). What
was applied, and when, is kept for the summary.
"""

from __future__ import annotations

import os
import signal
import time

from geometry_msgs.msg import WrenchStamped

from legged_density_planner.common import faults as fault_specs
from legged_density_planner.ros import codec as ros_codec, topics
from legged_density_planner.ros.qos import RELIABLE


class FaultInjector:
    """Applies ``faults`` (faults.Fault) as the run's sim time passes them (``tick``)."""

    def __init__(self, node, faults, runner):
        self.runner = runner
        self.events = fault_specs.timed_events(faults)
        self.pub_wrench = node.create_publisher(WrenchStamped, topics.BASE_WRENCH, RELIABLE) \
            if any(f.type == "shove" for f in faults) else None
        self.applied: list = []      # {"t": sim time, "action": ..., the fault's fields}
        self.frozen: dict = {}       # node -> (wall time of its SIGCONT, the fault)
        self.killed: set = set()     # nodes killed and not restarted (not a crash)

    def tick(self, t: float) -> None:
        """Apply every event due at sim time ``t``, and end the freezes whose time is up."""
        while self.events and t >= self.events[0][0] - 1e-9:
            _, action, fault = self.events.pop(0)
            getattr(self, f"_{action}")(fault, t)
        now = time.monotonic()
        for name, (until, fault) in list(self.frozen.items()):
            if now >= until:
                self._signal(name, signal.SIGCONT)
                del self.frozen[name]
                self._record(t, "thaw", fault)

    def finish(self, t: float) -> None:
        """The run ends: no node stays frozen."""
        for name, (_, fault) in list(self.frozen.items()):
            self._signal(name, signal.SIGCONT)
            self._record(t, "thaw", fault)
        self.frozen.clear()

    def _record(self, t: float, action: str, fault) -> None:
        entry = dict(fault.describe(), action=action, at_sim_time_s=round(t, 4))
        self.applied.append(entry)

    def _wrench(self, t: float, force) -> None:
        msg = WrenchStamped(header=ros_codec.header(t, "world"))
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in force)
        self.pub_wrench.publish(msg)

    def _shove_on(self, fault, t: float) -> None:
        self._wrench(t, fault.force)
        self._record(t, "shove_on", fault)

    def _shove_off(self, fault, t: float) -> None:
        self._wrench(t, (0.0, 0.0, 0.0))
        self._record(t, "shove_off", fault)

    def _signal(self, name: str, sig) -> None:
        p = self.runner.processes.get(name)
        if p is not None and p.poll() is None:
            os.kill(p.pid, sig)

    def _kill(self, fault, t: float) -> None:
        self.frozen.pop(fault.node, None)
        self._signal(fault.node, signal.SIGKILL)
        self.killed.add(fault.node)
        self.runner.processes[fault.node].wait()
        self._record(t, "kill", fault)

    def _restart(self, fault, t: float) -> None:
        self.runner.restart_process(fault.node)
        self.killed.discard(fault.node)
        self._record(t, "restart", fault)

    def _freeze(self, fault, t: float) -> None:
        self._signal(fault.node, signal.SIGSTOP)
        self.frozen[fault.node] = (time.monotonic() + fault.duration, fault)
        self._record(t, "freeze", fault)
