"""The control loop composed in one process, the ros2_control way.

The bridge node is the hardware interface; the state estimator node's filter makes the
state from the bridge's sensors and the WBC node's controller is called with it, every
tick, as objects; the NMPC is fed at its own rate through an
:class:`~legged_density_planner.common.interfaces.MpcFeed`: solved in the loop's thread
(``inline``, lockstep: repeatable), in a worker thread (``thread``, realtime), or by an
NMPC node in another process over /odom, /joint_states, /foot_contacts and
/mpc/solution at its update ticks only (``topic``). Each node keeps its parameters,
status and topics for the outside.

``control_loop_node [--mpc topic|inline|thread] --ros-args --params-file FILE`` runs it
as one process (a params file with a section per node: mujoco_bridge, wbc,
centroidal_nmpc, state_estimator).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from rclpy.parameter import Parameter

from centroidal_nmpc.feed import InlineMpcFeed, ThreadedMpcFeed
from centroidal_nmpc.nmpc_node import CentroidalNmpcNode
from legged_density_planner.ros.spin import run_nodes
from mujoco_bridge.bridge_node import SPECS as BRIDGE_SPECS, MujocoBridgeNode
from state_estimator.estimator_node import StateEstimatorNode
from wbc_qp.wbc_node import WbcNode

MPC_MODES = ("inline", "thread", "topic")


@dataclass
class ControlLoopNodes:
    """The nodes of one control-loop process and the loop's MPC feed."""

    bridge: MujocoBridgeNode
    wbc: WbcNode
    nmpc: CentroidalNmpcNode | None
    feed: object | None
    estimator: StateEstimatorNode | None = None

    @property
    def nodes(self) -> list:
        return [n for n in (self.bridge, self.wbc, self.nmpc, self.estimator) if n is not None]

    def step(self) -> int:
        """Lockstep: the loop up to its next /clock tick (see MujocoBridgeNode.step_lockstep)."""
        return self.bridge.step_lockstep()

    def start(self) -> None:
        """Realtime: the loop's own thread starts (it waits for the first MPC output)."""
        self.bridge.start_realtime()

    def close(self) -> None:
        self.bridge.stop_realtime()
        if isinstance(self.feed, ThreadedMpcFeed):
            self.feed.close()


def _overrides(values: dict | None) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in (values or {}).items()]


def default_mpc_mode(mode: str) -> str:
    """inline in lockstep (repeatable), a worker thread in realtime."""
    return "inline" if mode == "lockstep" else "thread"


def compose(parameters: dict, mpc: str | None = None, context=None) -> ControlLoopNodes:
    """Build bridge, WBC, (unless ``mpc == 'topic'``) NMPC and (with the bridge's ``state_source``
    ``estimated``, the default) state-estimator nodes wired as one control loop.
    ``parameters``: {"bridge": {...}, "wbc": {...}, "nmpc": {...}, "estimator": {...}} overrides per node."""
    mode = (parameters.get("bridge") or {}).get("mode", "lockstep")
    mpc = mpc or default_mpc_mode(mode)
    if mpc not in MPC_MODES:
        raise ValueError(f"mpc must be one of {list(MPC_MODES)}, got {mpc!r}")
    kw = {} if context is None else {"context": context}
    wbc = WbcNode(composed=True, parameter_overrides=_overrides(parameters.get("wbc")), **kw)
    nmpc, feed = None, None
    if mpc != "topic":
        nmpc_parameters = dict({"mode": mode if mpc == "inline" else "realtime"}, **(parameters.get("nmpc") or {}))
        nmpc = CentroidalNmpcNode(composed=True, parameter_overrides=_overrides(nmpc_parameters), **kw)
        feed = InlineMpcFeed(nmpc.loop_due, nmpc.loop_solve) if mpc == "inline" \
            else ThreadedMpcFeed(nmpc.loop_due, nmpc.loop_solve)
    estimator = None
    if state_source(parameters) == "estimated":
        estimator = StateEstimatorNode(composed=True, parameter_overrides=_overrides(
            _estimator_parameters(parameters)), **kw)
    bridge = MujocoBridgeNode(controller=wbc.loop_controller, mpc=feed, remote_mpc=mpc == "topic",
                              estimator=estimator.loop_estimator if estimator else None,
                              parameter_overrides=_overrides(parameters.get("bridge")), **kw)
    return ControlLoopNodes(bridge, wbc, nmpc, feed, estimator)


def state_source(parameters: dict) -> str:
    """The bridge's ``state_source`` in ``parameters`` (its default when not given)."""
    default = next(s.default for s in BRIDGE_SPECS if s.name == "state_source")
    return (parameters.get("bridge") or {}).get("state_source", default)


def _estimator_parameters(parameters: dict) -> dict:
    """The estimator's parameters: its own, and the bridge's start pose (the filter starts there)."""
    bridge = parameters.get("bridge") or {}
    start = {k: bridge[k] for k in ("scenario", "start_from_scenario", "initial_pose") if k in bridge}
    return dict(start, **(parameters.get("estimator") or {}))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[:len(argv) - len(ros_args)]
    parser = argparse.ArgumentParser(prog="control_loop_node", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mpc", choices=MPC_MODES, default="topic",
                        help="the NMPC: another process over topics (default, as on a robot), or in this "
                             "process (inline: lockstep; thread: realtime)")
    options = parser.parse_args(own)
    loop: list[ControlLoopNodes] = []

    def make():
        composed = compose({}, options.mpc)
        loop.append(composed)
        composed.start()
        lockstep = composed.bridge.mode == "lockstep"
        return composed.nodes, composed.step if lockstep else None

    try:
        return run_nodes(make, "control_loop_node", [sys.argv[0]] + ros_args)
    finally:
        for composed in loop:
            composed.close()


if __name__ == "__main__":
    sys.exit(main())
