"""``legged-nav replay BAG``: a rosbag2 played back into the ROS graph, as ``ros2 bag play`` does.

The PyPI ROS 2 has no ``ros2 bag``; this player is built on rosbags (reading) and rclpy
(publishing), with the decisions in :mod:`legged_density_planner.stack.playback`:

* every message goes out as its recorded CDR bytes (rclpy publishes serialized bytes; nothing
  is deserialized), on the QoS its publishers offered when it was recorded (a topic all of
  whose publishers were transient local is re-latched, so a late RViz still gets the
  markers and the density grid);
* paced by the bag's time stamps at ``rate``; ``/clock`` from the bag, or generated at
  ``clock_rate`` Hz (and at 100 Hz when the bag has none), so that nodes with
  ``use_sim_time`` follow the replayed time;
* services of the ``bag_player`` node (std_srvs/Trigger): ``~/pause``, ``~/resume``,
  ``~/toggle_paused``, ``~/play_next`` (while paused: the next message goes out now); the
  rate is its ``rate`` parameter, set at run time through the standard parameter service
  (``ros2 param set /bag_player rate 2.0``);
* a topic of a type rclpy cannot import is skipped with a warning naming it.
"""

from __future__ import annotations

import sys
import time

import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import Trigger

from legged_density_planner.common.timing import UpdateTimer
from legged_density_planner.ros.node import StackNode
from legged_density_planner.ros.spin import spin_until_idle
from legged_density_planner.stack import bag, playback
from legged_density_planner.stack.recorder import importable, message_class

NODE_NAME = "bag_player"
#: The least history of a replayed volatile topic: a reader that lags behind a burst (a
#: player catching up, a high --rate) gets it from the writer's history instead of losing it.
MIN_DEPTH = 1000
#: s of wall time: a player behind its schedule still serves its services this often.
SERVICE_PERIOD = 0.01


def replay_qos(offered_qos) -> QoSProfile:
    """The publisher profile of a replayed topic: latched (transient local, depth the largest
    offered) if every recorded publisher was, else volatile with depth at least
    :data:`MIN_DEPTH`; reliable unless every recorded publisher was best effort."""
    latched = playback.is_latched(offered_qos)
    depth = max([int(q.depth) for q in offered_qos] + [1])
    if not latched:
        depth = max(depth, MIN_DEPTH)
    best_effort = bool(offered_qos) and all(getattr(q.reliability, "name", "") == "BEST_EFFORT" for q in offered_qos)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class BagPlayer(StackNode):
    """Plays the bag at ``path`` with ``options`` (:class:`playback.PlaybackOptions`).

    Build it, add it to an executor and call :meth:`play` (which spins that executor while
    it waits, so services and other nodes in it are served). ``published`` counts the
    messages sent per bag topic, ``clock_ticks`` the generated /clock messages, ``lateness``
    how late each went out against its due wall time (ms; median, p95, max)."""

    def __init__(self, path, options: playback.PlaybackOptions | None = None, *, log=None, **kwargs):
        self.options = options or playback.PlaybackOptions()
        self.info = playback.check_bag(path)          # BagError before a node exists
        self.path = self.info.path
        self.selection = playback.select(self.info, self.options, importable)
        kwargs.setdefault("node_name", NODE_NAME)
        super().__init__(**kwargs)
        self._log = log or (lambda text: print(text, file=sys.stderr, flush=True))
        self.declare_parameter("rate", self.options.rate, ParameterDescriptor(
            description="playback rate (bag seconds per wall second)",
            floating_point_range=[FloatingPointRange(from_value=playback.RATE_RANGE[0],
                                                     to_value=playback.RATE_RANGE[1], step=0.0)]))
        self.add_on_set_parameters_callback(self._on_parameters)
        for topic, reason in self.selection.skipped:
            self.get_logger().warning(f"{topic} skipped: {reason}")
        self.publishers_by_topic = {
            p.topic: self.create_publisher(message_class(p.msgtype), p.name, replay_qos(p.offered_qos))
            for p in self.selection.played}
        self.clock_pub = (self.create_publisher(ClockMsg, self.selection.clock_topic, 10)
                          if self.selection.clock == "generated" else None)
        self.published = {p.topic: 0 for p in self.selection.played}
        self.lateness = UpdateTimer()       # ms each message went out after its due wall time
        self.clock_ticks = 0
        self.loops = 0
        self.time = playback.TimeMap(self.info.start_ns, time.monotonic(), self.options.rate, self.options.paused)
        self._step_requested = False
        self._next_service = 0.0
        self._stop = False
        self._next_progress = 0.0
        self._bag_now = self.info.start_ns
        for name, callback in (("pause", self._srv_pause), ("resume", self._srv_resume),
                               ("toggle_paused", self._srv_toggle), ("play_next", self._srv_play_next)):
            self.create_service(Trigger, f"~/{name}", callback)
        clock = (f"generated at {self.selection.clock_rate:g} Hz" if self.selection.clock == "generated"
                 else {"bag": "from the bag", "none": "none (excluded)"}[self.selection.clock])
        self._log(f"replaying {self.path} ({self.info.storage}): {len(self.selection.played)} topics, "
                  f"{(self.info.end_ns - self.info.start_ns) * 1e-9:.3f} s, rate {self.options.rate:g}, /clock {clock}"
                  + (", paused" if self.options.paused else ""))

    # ---- controls -----------------------------------------------------------------------
    @property
    def paused(self) -> bool:
        return self.time.paused

    def pause(self) -> None:
        self.time.pause(time.monotonic())

    def resume(self) -> None:
        self.time.resume(time.monotonic())

    def set_rate(self, rate: float) -> None:
        self.time.set_rate(rate, time.monotonic())

    def play_next(self) -> bool:
        """While paused: send the next message now (False when playing)."""
        if not self.paused:
            return False
        self._step_requested = True
        return True

    def stop(self) -> None:
        self._stop = True

    def _on_parameters(self, parameters) -> SetParametersResult:
        for p in parameters:
            if p.name == "rate":
                try:
                    self.set_rate(float(p.value))
                except (TypeError, ValueError) as exc:
                    return SetParametersResult(successful=False, reason=f"rate refused: {exc}")
        return SetParametersResult(successful=True)

    def _srv_pause(self, _request, response):
        self.pause()
        response.success, response.message = True, "paused"
        return response

    def _srv_resume(self, _request, response):
        self.resume()
        response.success, response.message = True, "playing"
        return response

    def _srv_toggle(self, _request, response):
        (self.resume if self.paused else self.pause)()
        response.success, response.message = True, "paused" if self.paused else "playing"
        return response

    def _srv_play_next(self, _request, response):
        response.success = self.play_next()
        response.message = "next message sent" if response.success else "playing: pause first"
        return response

    # ---- playing ------------------------------------------------------------------------
    def play(self, executor) -> None:
        """Play the bag (again and again with ``loop``) until its end, :meth:`stop` or the
        context's shutdown; ``executor`` (holding this node) is spun while waiting.
        Raises :class:`bag.BagError` if the bag breaks off."""
        while not self._stop and self.context.ok():
            self._play_once(executor)
            self.loops += 1
            if not self.options.loop:
                break
        self._progress(force=True)

    def _play_once(self, executor) -> None:
        start = self.info.start_ns + int(round(self.options.start_offset * 1e9))
        self.time.anchor(start, time.monotonic())
        played = [p.topic for p in self.selection.played]
        for event in playback.events(self.path, played, start, self.info.end_ns, self.selection.clock_rate):
            if not self._wait_for(event, executor):
                return
            self._publish(event)

    def _wait_for(self, event, executor) -> bool:
        """Spin until ``event`` is due (or stepped to); False if playing was stopped."""
        while True:
            if self._stop or not self.context.ok():
                return False
            now = time.monotonic()
            if self._step_requested and self.paused:
                self.time.anchor(event.stamp, now)
                if event.topic is not None:
                    self._step_requested = False
                return True
            due = self.time.due(event.stamp)
            if now >= due and now < self._next_service:
                return True
            self._progress()
            spin_until_idle(executor, limit=1000)      # what is ready now (services, local subscribers)
            self._next_service = time.monotonic() + SERVICE_PERIOD
            remaining = due - time.monotonic()
            if remaining > 0.0:
                executor.spin_once(timeout_sec=min(remaining, 0.05))

    def _publish(self, event) -> None:
        self._bag_now = event.stamp
        if not self.paused:
            self.lateness.add(max(0.0, time.monotonic() - self.time.due(event.stamp)) * 1e3)
        if event.topic is None:
            self.clock_pub.publish(ClockMsg(clock=Time(sec=event.stamp // 1_000_000_000,
                                                       nanosec=event.stamp % 1_000_000_000)))
            self.clock_ticks += 1
        else:
            self.publishers_by_topic[event.topic].publish(event.raw)
            self.published[event.topic] += 1
        self._progress()

    def _progress(self, force: bool = False) -> None:
        period = self.options.progress_period
        now = time.monotonic()
        if period <= 0.0 or (not force and now < self._next_progress):
            return
        self._next_progress = now + period
        self._log(self.progress_text())

    def progress_text(self) -> str:
        """Where the replay is: bag time of the last message sent, percent, rate, paused."""
        return playback.progress_line(self._bag_now, self.info.start_ns, self.info.end_ns, self.time.rate,
                                      self.paused)


def _interrupted(player) -> None:
    if player is not None:
        print(f"\nlegged-nav replay: interrupted at {player.progress_text()}", file=sys.stderr)


def run_player(path, options: playback.PlaybackOptions, args=None) -> int:
    """The ``legged-nav replay`` process: play, then exit 0 (also on Ctrl-C, mid-bag); a
    path that is not a readable bag, or a bag that breaks off, prints why and exits 2."""
    rclpy.init(args=args)
    player, status = None, 0
    executor = SingleThreadedExecutor()
    try:
        player = BagPlayer(path, options)
        executor.add_node(player)
        player.play(executor)
    except bag.BagError as exc:
        print(f"legged-nav replay: {exc}", file=sys.stderr)
        status = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        _interrupted(player)
    except Exception:
        # rclpy's SIGINT handler shuts the context down at once: a wait set built after that
        # raises RCLError (context not valid). That is Ctrl-C too, not a crash (as run_node).
        if rclpy.ok():
            raise
        _interrupted(player)
    finally:
        if player is not None:
            player.destroy_node()
        executor.shutdown()
        if rclpy.ok():
            rclpy.shutdown()
    return status
