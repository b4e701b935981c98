"""The ``main()`` of every node executable: init, spin, and a clean shutdown."""

from __future__ import annotations

import gc
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, TimeoutException

from legged_density_planner.ros.params import ParameterError


EXECUTORS = ("events", "single")


def make_executor(kind: str | None = None):
    """The executor of a node process: ``LEGGED_NAV_EXECUTOR`` (``single``, the default,
    or ``events``). The SingleThreadedExecutor rebuilds its wait set in Python on every
    wake-up, which a profile of the WBC node put at half of its CPU time at 500 Hz;
    rclpy's EventsExecutor (rclpy.experimental, C++) runs callbacks as their events come
    in and cut the stack's CPU use by a fifth, but once in about twenty multi-process runs
    here the NMPC never ran its first update and the lockstep stack stood still at t = 0
    (rclpy 7.1.5), so it is opt-in."""
    import os

    kind = kind or os.environ.get("LEGGED_NAV_EXECUTOR", "single")
    if kind not in EXECUTORS:
        raise ValueError(f"LEGGED_NAV_EXECUTOR must be one of {list(EXECUTORS)}, got {kind!r}")
    if kind == "events":
        import contextlib

        from rclpy.experimental import EventsExecutor

        # it enables faulthandler on sys.stderr, which needs a file descriptor (pytest's
        # captured stderr has none): the process's own stderr
        with contextlib.redirect_stderr(sys.__stderr__ or sys.stderr):
            return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


RT_PRIORITY_ENV = "LEGGED_NAV_RT_PRIORITY"


def enter_realtime(priority: int) -> tuple[int, list[str]]:
    """Switch every thread of this process (rclpy's, Fast DDS's, the interpreter's) to
    SCHED_FIFO at ``priority``; threads started later inherit it. Returns (threads
    switched, errors). Done once the node is built: start-up (imports, models) at
    real-time priority would starve every other process for seconds and use up the
    kernel's real-time budget (sched_rt_runtime_us), which then stalls the loop."""
    import os

    switched, errors = 0, []
    for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            switched += 1
        except OSError as exc:      # not permitted, or the thread just ended
            errors.append(f"thread {tid}: {exc.strerror}")
    return switched, errors


def _realtime_from_environment(node) -> None:
    import os

    value = os.environ.get(RT_PRIORITY_ENV, "")
    if not value:
        return
    try:
        priority = int(value)
    except ValueError:
        node.get_logger().error(f"{RT_PRIORITY_ENV}={value!r} is not an integer: normal priority")
        return
    switched, errors = enter_realtime(priority)
    if errors and not switched:
        node.get_logger().warning(f"SCHED_FIFO {priority} not permitted ({errors[0]}; needs root, CAP_SYS_NICE or "
                                  "RLIMIT_RTPRIO): running at normal priority")
    else:
        node.get_logger().info(f"SCHED_FIFO {priority}: {switched} threads")


def settle_heap() -> None:
    """Collect, then freeze every object alive now (``gc.freeze``): the modules, models and
    compiled kernels of a built process are never scanned again. A full collection of a
    built node process otherwise walks all of them with the GIL held (``bench_gc.py``, README
    "Kernels"), which in a realtime run stalls the control loop for as long; the objects a
    tick makes are collected as before. Called once the nodes are built."""
    gc.collect()
    gc.freeze()


def run_node(make_node, executable: str, args=None) -> int:
    """Spin the node that ``make_node()`` builds until Ctrl-C or an external shutdown
    (:func:`run_nodes` with one node)."""
    return run_nodes(lambda: ([make_node()], None), executable, args)


def run_nodes(make, executable: str, args=None) -> int:
    """Build the nodes of one process (``make() -> (nodes, step)``) and spin them until
    Ctrl-C or an external shutdown. ``step`` is None, or the step of a lockstep control
    loop that this process drives (:func:`drive_lockstep`).

    A bad parameter exits with status 2 and a line naming it. An exception raised by
    rclpy while the context is already shutting down (a SIGINT landing inside
    ``take_message`` raises RuntimeError in rclpy 7.1) is a clean exit, not a crash.
    The executor spins in short slices, so that SIGINT and SIGTERM (which shut the
    context down) end the loop with either executor. ``LEGGED_NAV_RT_PRIORITY=N``
    switches the process to SCHED_FIFO N once the nodes are built (:func:`enter_realtime`),
    after the heap is frozen (:func:`settle_heap`).
    """
    rclpy.init(args=args)
    nodes = []
    status = 0
    try:
        executor = make_executor()
        nodes, step = make()
        for node in nodes:
            executor.add_node(node)
        settle_heap()
        _realtime_from_environment(nodes[0])
        if step is not None:
            drive_lockstep(executor, step, ok=rclpy.ok)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ParameterError as exc:
        print(f"{executable}: {exc}", file=sys.stderr)
        status = 2
    except Exception:
        if rclpy.ok():
            raise
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status


def spin_until_idle(executor, limit: int = 10000) -> int:
    """Run every callback that is ready now, and those they make ready, without waiting;
    returns how many ran. In one process Fast DDS hands a published message to the
    subscribers before ``publish`` returns, so after a lockstep tick's /clock and state
    this runs everything they trigger before the next tick: a repeatable order.

    rclpy's ``wait_for_ready_callbacks(timeout_sec=0)`` yields each ready entity once per
    wait set (one message per subscription) and then raises TimeoutException, so passes
    are repeated until one finds nothing ready."""
    ran = ran_this_pass = 0
    while ran < limit:
        try:
            handler, _entity, _node = executor.wait_for_ready_callbacks(timeout_sec=0.0)
        except TimeoutException:
            if ran_this_pass == 0:
                break
            ran_this_pass = 0
            continue
        handler()
        ran += 1
        ran_this_pass += 1
    return ran


def drive_lockstep(executor, step, ok=None, idle_wait: float = 0.002) -> None:
    """The lockstep driver of a process that holds the control loop: ``step()`` advances the
    loop up to its next /clock tick and returns the ticks stepped (0 while it waits for
    something from outside); after each step everything it triggered runs to completion."""
    ok = ok or (lambda: executor.context.ok())
    while ok():
        lockstep_slice(executor, step, idle_wait)


def lockstep_slice(executor, step, idle_wait: float = 0.002) -> int:
    """One slice of a lockstep driver: ``step()``, waiting up to ``idle_wait`` for input from
    outside if it stepped nothing, then every callback that became ready; returns the ticks."""
    stepped = step()
    if not stepped:
        executor.spin_once(timeout_sec=idle_wait)
    spin_until_idle(executor)
    return stepped
