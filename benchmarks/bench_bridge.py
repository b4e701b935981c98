#!/usr/bin/env python3
"""How fast the MuJoCo Go1 bridge runs: bare physics, the driver, and lockstep through ROS 2.

Measured, and written to benchmarks/results/bridge.json:

1. physics steps per second of the bare MuJoCo model (``mujoco.mj_step`` in a Python loop on
   Go1Sim's model/data, replaying the controls the driver produced, so the robot follows the
   same standing trajectory with the same contacts; plus the same replay inside MuJoCo's C
   ``rollout`` without the Python loop), and of ``Go1Sim.step_physics`` (the actuators' PD law,
   the torque clipping, contact and fall checks of every step: mujoco_bridge.kernels);
   also ``Go1Sim.step_control`` (2 physics steps + the state read-out = one control tick, no ROS);
2. lockstep control ticks per second through ROS with the bridge node and a command echo node
   (StandNode) in this process on one SingleThreadedExecutor;
3. the same with ``mujoco_bridge_node`` and ``stand_node`` as two separate processes over
   Fast DDS (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, a free ROS_DOMAIN_ID), measured from
   /bridge/status (sim time and physics steps) received by a probe node in this process,
   then cross-checked from /clock stamps.

Real-time factor = ticks per second / control rate (500 Hz). Run from the repository root:

    .venv/bin/python benchmarks/bench_bridge.py [--quick] [--profile]

Exits non-zero if a measurement fails (the JSON then has "ok": false and the errors).
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.dont_write_bytecode = True   # no __pycache__ next to the scripts
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

import _common  # noqa: E402

PHYSICS_RATE = 1000.0
CONTROL_RATE = 500.0
BIN = Path(sys.executable).parent           # .venv/bin: the console scripts live next to python
OUT_JSON = _common.RESULTS_DIR / "bridge.json"


class MeasurementError(RuntimeError):
    pass


# ---- CPU use during a measurement (the machine may be shared: others' load shows here) -------
def _proc_ticks(pid) -> int:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return int(fields[11]) + int(fields[12])   # utime + stime
    except (OSError, IndexError, ValueError):
        return 0


def cpu_snapshot(pids=()):
    """(wall, busy ticks of the whole machine, ticks of this process and ``pids``)."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            vals = [int(v) for v in f.readline().split()[1:9]]
        busy = sum(vals) - vals[3] - vals[4]   # minus idle and iowait
    except (OSError, ValueError):
        return None
    return time.monotonic(), busy, sum(_proc_ticks(p) for p in (os.getpid(), *pids))


def cpu_use(a, b) -> dict | None:
    """Cores busy between two snapshots: in total, by the benchmark's processes, by the others."""
    if a is None or b is None or b[0] <= a[0]:
        return None
    hz, dt = os.sysconf("SC_CLK_TCK"), b[0] - a[0]
    total, ours = (b[1] - a[1]) / hz / dt, (b[2] - a[2]) / hz / dt
    return {"busy_cores": round(total, 2), "benchmark_cores": round(ours, 2),
            "other_processes_cores": round(max(0.0, total - ours), 2)}


# ---- 1. physics without ROS ------------------------------------------------------------
def _stand_command():
    from legged_density_planner.common import robot
    from legged_density_planner.common.interfaces import JointCommand

    _, q_stand = robot.nominal_stand()
    return JointCommand(q_stand, np.zeros(robot.NUM_JOINTS), robot.static_stand_torques(), 0.0)


def _driver_run(sim, cmd, steps, record=None):
    """``steps`` driver physics steps, a fresh command every control tick (as the bridge gets)."""
    sub = sim.settings.substeps
    t0 = time.perf_counter()
    for i in range(steps):
        if i % sub == 0:
            sim.set_command(cmd)
        sim.step_physics()
        if record is not None:
            record[i] = sim.data.ctrl
    return time.perf_counter() - t0


def bench_physics(steps: int, repeats: int) -> dict:
    import mujoco
    from mujoco import rollout

    from mujoco_bridge.sim import DriverSettings, Go1Sim

    sim = Go1Sim(settings=DriverSettings(physics_dt=1.0 / PHYSICS_RATE, control_dt=1.0 / CONTROL_RATE))
    m, d = sim.model, sim.data
    cmd = _stand_command()

    # the controls of a standing run: the bare loops replay them open loop, so they integrate
    # exactly the trajectory (and contact set) the driver integrates
    ctrls = np.zeros((steps, m.nu))
    sim.reset()
    _driver_run(sim, cmd, steps, record=ctrls)
    final_driver = np.concatenate([d.qpos, d.qvel])
    if sim.fallen or sim.damping_mode:
        raise MeasurementError(f"the stand run used for the replay fell or timed out: {sim.counters}")

    cpu0 = cpu_snapshot()
    driver, bare, c_rollout, ncon = [], [], [], []
    for _ in range(repeats):
        sim.reset()
        driver.append(steps / _driver_run(sim, cmd, steps))

        sim.reset()
        n = 0
        t0 = time.perf_counter()
        for i in range(steps):
            d.ctrl[:] = ctrls[i]
            mujoco.mj_step(m, d)
            n += d.ncon
        bare.append(steps / (time.perf_counter() - t0))
        ncon.append(n / steps)
        final_bare = np.concatenate([d.qpos, d.qvel])

        sim.reset()
        state0 = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
        mujoco.mj_getState(m, d, state0, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        t0 = time.perf_counter()
        states, _ = rollout.rollout(m, d, state0[None], ctrls[None])
        c_rollout.append(steps / (time.perf_counter() - t0))

    # the same work: both replays must end where the driver ended (full-physics state: time, qpos, qvel, ...)
    final_rollout = states[0, -1, 1:1 + m.nq + m.nv]
    replay_error = float(max(np.max(np.abs(final_bare - final_driver)),
                             np.max(np.abs(final_rollout - final_driver))))
    if replay_error > 1e-6:
        raise MeasurementError(f"the bare replay diverged from the driver run (max error {replay_error:.2e})")

    # one control tick without ROS: step_control = substeps x step_physics + state()
    sim.reset()
    ticks = steps // sim.settings.substeps
    tick_rates, state_us = [], []
    for _ in range(repeats):
        sim.reset()
        t0 = time.perf_counter()
        for _ in range(ticks):
            sim.set_command(cmd)
            sim.step_control()
        tick_rates.append(ticks / (time.perf_counter() - t0))
        t0 = time.perf_counter()
        for _ in range(2000):
            sim.state()
        state_us.append((time.perf_counter() - t0) / 2000 * 1e6)
    if sim.fallen:
        raise MeasurementError("the robot fell during the step_control benchmark")

    bare_rate = statistics.median(bare)
    driver_rate = statistics.median(driver)
    return {
        "bare_physics_steps_per_s": bare_rate,
        "bare_physics_steps_per_s_c_rollout": statistics.median(c_rollout),
        "driver_physics_steps_per_s": driver_rate,
        "driver_overhead_us_per_step": 1e6 / driver_rate - 1e6 / bare_rate,
        "driver_overhead_fraction_of_step": 1.0 - driver_rate / bare_rate,
        "sim_step_control_ticks_per_s": statistics.median(tick_rates),
        "sim_state_us": statistics.median(state_us),
        "physics_mean_contacts": statistics.median(ncon),
        "physics_steps_per_repeat": steps,
        "physics_repeats": repeats,
        "physics_replay_max_abs_state_error": replay_error,
        "cpu_use_physics": cpu_use(cpu0, cpu_snapshot()),
        "physics_all_repeats": {"bare": bare, "c_rollout": c_rollout, "driver": driver,
                                "step_control_ticks": tick_rates},
    }


# ---- 2. lockstep through ROS, one process --------------------------------------------------
def _spin_until(executor, predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise MeasurementError(f"timed out after {timeout} s waiting for {what}")
        executor.spin_once(timeout_sec=0.1)


def bench_one_process(ticks: int, repeats: int, warmup: int, profile: bool, result: dict) -> dict:
    """Fills ``result`` as it goes (what was measured before a failure is kept)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from mujoco_bridge.bridge_node import MujocoBridgeNode
    from mujoco_bridge.stand_node import StandNode

    # hermetic: the nodes of this process only (DDS intra-host traffic still goes through Fast DDS)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        bridge = MujocoBridgeNode(context=context, parameter_overrides=[
            Parameter("mode", value="lockstep"), Parameter("physics_rate", value=PHYSICS_RATE),
            Parameter("control_rate", value=CONTROL_RATE)])
        executor.add_node(bridge)
        stand = StandNode(context=context)
        executor.add_node(stand)
        dt = bridge.sim.settings.control_dt

        def tick():
            return int(round(bridge.sim.time / dt))

        _spin_until(executor, lambda: tick() >= warmup, 60, f"{warmup} warm-up ticks")
        rates = []
        cpu0 = cpu_snapshot()
        for _ in range(repeats):
            start = tick()
            t0 = time.perf_counter()
            _spin_until(executor, lambda: tick() >= start + ticks, 120, f"{ticks} ticks")
            rates.append((tick() - start) / (time.perf_counter() - t0))
        result["cpu_use_one_process"] = cpu_use(cpu0, cpu_snapshot())
        if profile:
            prof = cProfile.Profile()
            start = tick()
            t0 = time.perf_counter()
            prof.enable()
            _spin_until(executor, lambda: tick() >= start + ticks, 120, f"{ticks} profiled ticks")
            prof.disable()
            result["profiled_ticks_per_s_one_process"] = (tick() - start) / (time.perf_counter() - t0)
            result["profile_top"] = _profile_summary(prof, tick() - start)
            result["profile_breakdown"] = _profile_breakdown(prof, tick() - start)
        if bridge.sim.fallen or bridge.lockstep_timeouts or bridge.sim.counters["rejected_commands"]:
            raise MeasurementError(f"one-process run not clean: fallen={bridge.sim.fallen}, "
                                   f"lockstep_timeouts={bridge.lockstep_timeouts}, {bridge.sim.counters}")
        result.update({
            "lockstep_ticks_per_s_one_process": statistics.median(rates),
            "lockstep_ticks_per_repeat_one_process": ticks,
            "lockstep_all_repeats_one_process": rates,
        })
    finally:
        for node in list(executor.get_nodes()):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        if context.ok():
            rclpy.shutdown(context=context)
    return result


def _profile_summary(prof, ticks, top=15):
    stats = pstats.Stats(prof)
    rows = []
    for (filename, line, func), (_cc, ncalls, tottime, cumtime, _callers) in stats.stats.items():
        name = f"{Path(filename).name}:{line}({func})" if line else func
        rows.append((name, ncalls, tottime, cumtime))
    rows.sort(key=lambda r: r[2], reverse=True)
    return [{"function": name, "calls_per_tick": ncalls / ticks, "tottime_us_per_tick": tt / ticks * 1e6,
             "cumtime_us_per_tick": ct / ticks * 1e6} for name, ncalls, tt, ct in rows[:top]]


# where a lockstep tick goes, as cumulative time of a few functions (they nest: see the labels)
BREAKDOWN = [
    ("executor: build wait set + rcl_wait (_wait_for_ready_callbacks)", "executors.py",
     "_wait_for_ready_callbacks"),
    ("bridge callback _on_command (all below)", "bridge_node.py", "_on_command"),
    ("  command_from_named (validate + reorder)", "sim.py", "command_from_named"),
    ("  Go1Sim.step_control (2 x step_physics + state)", "sim.py", "step_control"),
    ("    mj_step", "~", "<built-in method mujoco._functions.mj_step>"),
    ("  _publish_state (state + 4 messages + publish)", "bridge_node.py", "_publish_state"),
    ("Go1Sim.state (2 per tick: step_control's is unused)", "sim.py", "state"),
    ("echo callback StandNode._on_state", "stand_node.py", "_on_state"),
    ("rclpy publish (5 per tick)", "~", "<built-in method rclpy._rclpy_pybind11.publish>"),
    ("rclpy take_message (2 per tick)", "~", "<built-in method rclpy._rclpy_pybind11.take_message>"),
]


def _profile_breakdown(prof, ticks):
    stats = pstats.Stats(prof).stats
    out = []
    for label, file, func in BREAKDOWN:
        calls = cum = 0.0
        for (filename, _line, name), (_cc, ncalls, _tt, cumtime, _callers) in stats.items():
            if name == func and (file == "~" or Path(filename).name == file):
                calls += ncalls
                cum += cumtime
        out.append({"what": label, "calls_per_tick": calls / ticks, "cumtime_us_per_tick": cum / ticks * 1e6})
    return out


# ---- 3. lockstep through ROS, two processes over DDS ---------------------------------------
class _Probe:
    """A node on its own Context in a given domain, recording /bridge/status (and /clock on demand)."""

    def __init__(self, domain: int):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from legged_density_planner.ros import codec as ros_codec, topics
        from legged_density_planner.ros.qos import RELIABLE

        self.rclpy, self.codec, self.topics, self.qos = rclpy, ros_codec, topics, RELIABLE
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("bench_bridge_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status = []   # (wall, values)
        self.clock = []    # (wall, sim time)
        self.node.create_subscription(DiagnosticArray, topics.BRIDGE_STATUS, self._on_status, RELIABLE)
        self._clock_sub = None

    def _on_status(self, msg):
        self.status.append((time.perf_counter(), self.codec.status_values(msg)))

    def _on_clock(self, msg):
        self.clock.append((time.perf_counter(), self.codec.from_time(msg.clock)))

    def listen_to_clock(self, on: bool):
        from rosgraph_msgs.msg import Clock

        if on and self._clock_sub is None:
            self._clock_sub = self.node.create_subscription(Clock, self.topics.CLOCK, self._on_clock,
                                                            self.qos)
        elif not on and self._clock_sub is not None:
            self.node.destroy_subscription(self._clock_sub)
            self._clock_sub = None

    def spin_for(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.1, max(0.0, end - time.monotonic())))

    def graph(self) -> dict:
        t = self.topics
        return {"clock_publishers": self.node.count_publishers(t.CLOCK),
                "status_publishers": self.node.count_publishers(t.BRIDGE_STATUS),
                "command_publishers": self.node.count_publishers(t.JOINT_COMMAND),
                "joint_state_subscribers": self.node.count_subscribers(t.JOINT_STATES)}

    def close(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        if self.context.ok():
            self.rclpy.shutdown(context=self.context)


def _free_domain() -> tuple[int, "_Probe"]:
    """A ROS_DOMAIN_ID with nobody on /clock or /joint_states on this host (the tests use 100-199)."""
    if os.environ.get("BENCH_ROS_DOMAIN_ID"):
        domain = int(os.environ["BENCH_ROS_DOMAIN_ID"])
        return domain, _Probe(domain)
    first = 20 + os.getpid() % 80
    for k in range(5):
        domain = 20 + (first - 20 + 17 * k) % 80
        probe = _Probe(domain)
        probe.spin_for(1.0)   # long enough for Fast DDS to discover participants on this host
        g = probe.graph()
        if g["clock_publishers"] == 0 and g["joint_state_subscribers"] == 0 and not probe.status:
            return domain, probe
        probe.close()
    raise MeasurementError("no free ROS_DOMAIN_ID found in 5 tries (set BENCH_ROS_DOMAIN_ID)")


def _stop(proc, name, log) -> int | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)   # rclpy's handler: clean shutdown, exit code 0
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            log.append(f"{name} ignored SIGINT for 10 s: terminated")
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                log.append(f"{name} ignored SIGTERM: killed")
                proc.kill()
                proc.wait()
    return proc.returncode


def _tail(path: Path, n=30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no output)"


def bench_two_processes(window: float, clock_window: float, warmup_sim: float, result: dict) -> dict:
    """Fills ``result`` as it goes (what was measured before a failure is kept)."""
    for exe in ("mujoco_bridge_node", "stand_node"):
        if not (BIN / exe).is_file():
            raise MeasurementError(f"{BIN / exe} is missing: run `.venv/bin/pip install -q --no-deps "
                                   "--no-build-isolation -e .` in the repository root")
    domain, probe = _free_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    logdir = Path(tempfile.mkdtemp(prefix="bench_bridge_"))
    notes, procs = [], {}
    result["ros_domain_id_two_processes"] = domain
    result["two_process_logs"] = str(logdir)
    try:
        t_launch = time.perf_counter()
        for name, cmd in (
                ("bridge", [str(BIN / "mujoco_bridge_node"), "--ros-args",
                            "-p", "mode:=lockstep", "-p", f"physics_rate:={PHYSICS_RATE}",
                            "-p", f"control_rate:={CONTROL_RATE}", "-p", "status_rate:=10.0"]),
                ("stand", [str(BIN / "stand_node")])):
            out = open(logdir / f"{name}.log", "w")
            procs[name] = (subprocess.Popen(cmd, env=env, cwd=REPO, stdout=out, stderr=subprocess.STDOUT),
                           out, logdir / f"{name}.log")

        def running():
            for name, (p, _, log) in procs.items():
                if p.poll() is not None:
                    raise MeasurementError(f"{name} exited with {p.returncode}:\n{_tail(log)}")

        def last():
            return probe.status[-1][1] if probe.status else {}

        deadline = time.monotonic() + 60
        while not (last() and last().get("waiting_for_first_command") == "False"
                   and float(last()["sim_time"]) >= warmup_sim):
            running()
            if time.monotonic() > deadline:
                raise MeasurementError(f"the bridge did not reach sim time {warmup_sim} s within 60 s; "
                                       f"last status {last()}\nbridge:\n{_tail(procs['bridge'][2])}\n"
                                       f"stand:\n{_tail(procs['stand'][2])}")
            probe.spin_for(0.05)
        result["startup_to_warm_s_two_processes"] = time.perf_counter() - t_launch
        graph_deadline = time.monotonic() + 5.0   # the probe may discover the echo node a bit later
        while probe.graph()["command_publishers"] == 0 and time.monotonic() < graph_deadline:
            probe.spin_for(0.1)
        graph = probe.graph()
        result["ros_graph_two_processes"] = graph
        if graph["status_publishers"] != 1 or graph["command_publishers"] != 1:
            raise MeasurementError(f"someone else is on ROS_DOMAIN_ID {domain}: {graph}")

        # main window: /bridge/status at 10 Hz (sim_time, physics_steps), receipt time in this process
        substeps = int(round(PHYSICS_RATE / CONTROL_RATE))
        i0 = len(probe.status) - 1
        pids = [p.pid for p, _, _ in procs.values()]
        cpu0 = cpu_snapshot(pids)
        probe.spin_for(window)
        result["cpu_use_two_processes"] = cpu_use(cpu0, cpu_snapshot(pids))
        running()
        (w0, v0), (w1, v1) = probe.status[i0], probe.status[-1]
        steps = int(v1["physics_steps"]) - int(v0["physics_steps"])
        if w1 - w0 < 0.8 * window or steps <= 0:
            raise MeasurementError(f"too few status messages in the window: {probe.status[i0:]}")
        rate = steps / substeps / (w1 - w0)
        reported = [float(v["realtime_factor"]) for _, v in probe.status[i0 + 1:]]
        window_msgs = probe.status[i0:]
        interval_rates = [(int(b["physics_steps"]) - int(a["physics_steps"])) / substeps / (wb - wa)
                          for (wa, a), (wb, b) in zip(window_msgs, window_msgs[1:]) if wb > wa]
        for _, v in probe.status[i0:]:
            if v["fallen"] != "False" or v["lockstep_timeouts"] != "0" or v["rejected_commands"] != "0":
                raise MeasurementError(f"two-process run not clean: {v}")
        result.update({
            "lockstep_ticks_per_s_two_processes": rate,
            "two_process_window_wall_s": w1 - w0,
            "two_process_window_ticks": steps // substeps,
            "bridge_reported_realtime_factor_two_processes": statistics.median(reported) if reported else None,
            "two_process_status_interval_ticks_per_s_min_median_max": [
                min(interval_rates), statistics.median(interval_rates), max(interval_rates)],
        })

        # cross-check from /clock stamps (this probe then takes every tick's message, a bit of CPU)
        probe.listen_to_clock(True)
        probe.spin_for(0.5)
        probe.clock.clear()
        cpu0 = cpu_snapshot(pids)
        probe.spin_for(clock_window)
        result["cpu_use_two_processes_clock_probe"] = cpu_use(cpu0, cpu_snapshot(pids))
        probe.listen_to_clock(False)
        running()
        if len(probe.clock) < 2:
            raise MeasurementError("no /clock messages reached the probe")
        (c0w, c0t), (c1w, c1t) = probe.clock[0], probe.clock[-1]
        result.update({
            "lockstep_ticks_per_s_two_processes_from_clock": (c1t - c0t) * CONTROL_RATE / (c1w - c0w),
            "clock_messages_seen": len(probe.clock),
            "clock_messages_expected": int(round((c1t - c0t) * CONTROL_RATE)) + 1,
        })
    finally:
        # the echo node first: the bridge then idles in rcl_wait (no command, no tick), so its SIGINT
        # cannot land in the middle of a take (rclpy shutdown race, see _stop_note)
        for name in ("stand", "bridge"):
            if name in procs:
                p, out, log = procs[name]
                rc = _stop(p, name, notes)
                out.close()
                result[f"{name}_exit_code"] = rc
                if rc != 0:
                    notes.append(_stop_note(name, rc, log))
        probe.close()
        result["shutdown_notes"] = notes
    if notes:   # the measurement is valid; an unclean exit after it is reported, not a failure
        print("WARNING: " + "; ".join(notes), flush=True)
    else:
        shutil.rmtree(logdir, ignore_errors=True)   # the logs are kept (path in the JSON) if not clean
        del result["two_process_logs"]
    return result


def _stop_note(name, rc, log: Path) -> str:
    """Why a node exited non-zero after SIGINT (the last line of its traceback, if any)."""
    lines = [ln for ln in _tail(log, 200).splitlines() if ln.strip()]
    last = lines[-1].strip() if lines else "(no output)"
    return f"{name} exited with code {rc} after SIGINT: {last}"


# ---- main ---------------------------------------------------------------------------------
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps and shorter windows (smoke test)")
    ap.add_argument("--profile", action="store_true",
                    help="also run the one-process lockstep loop under cProfile and print the top costs")
    ap.add_argument("--out", default=str(OUT_JSON), help="JSON file to write")
    args = ap.parse_args(argv)
    q = args.quick
    steps, repeats = (4000, 3) if q else (20000, 5)
    ticks, ros_repeats, warmup = (500, 2, 100) if q else (2000, 3, 250)
    window, clock_window = (2.0, 1.0) if q else (6.0, 3.0)

    import mujoco

    started = time.perf_counter()
    data = {"benchmark": "bridge", "ok": True, "quick": q}
    data.update(_common.machine_info(mujoco=mujoco.__version__,
                                     rmw=os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)")))
    data.update(physics_rate_hz=PHYSICS_RATE, control_rate_hz=CONTROL_RATE)
    errors = {}
    for label, fn in (("physics", lambda: data.update(bench_physics(steps, repeats))),
                      ("one_process", lambda: bench_one_process(ticks, ros_repeats, warmup, args.profile, data)),
                      ("two_processes", lambda: bench_two_processes(window, clock_window, 0.5, data))):
        t0 = time.perf_counter()
        print(f"[bench_bridge] {label} ...", flush=True)
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - every failure is reported, the run goes on
            errors[label] = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
        print(f"[bench_bridge] {label} done in {time.perf_counter() - t0:.1f} s", flush=True)

    for key in ("one_process", "two_processes"):
        rate = data.get(f"lockstep_ticks_per_s_{key}")
        data[f"realtime_factor_{key}"] = rate / CONTROL_RATE if rate else None
    if data.get("lockstep_ticks_per_s_two_processes_from_clock"):
        data["realtime_factor_two_processes_from_clock"] = \
            data["lockstep_ticks_per_s_two_processes_from_clock"] / CONTROL_RATE
    if hasattr(os, "getloadavg"):
        data["loadavg_1_5_15_at_end"] = [round(x, 2) for x in os.getloadavg()]
    data["total_wall_s"] = time.perf_counter() - started
    if errors:
        data["ok"] = False
        data["errors"] = errors

    def us(rate):
        return 1e6 / rate if rate else None

    def rtf(rate):
        return rate / CONTROL_RATE if rate else None

    g = data.get
    rows = [
        ("bare MuJoCo mj_step (Python loop, replayed ctrl)", g("bare_physics_steps_per_s"), "steps/s",
         us(g("bare_physics_steps_per_s")), None),
        ("bare MuJoCo, C rollout (no Python loop)", g("bare_physics_steps_per_s_c_rollout"), "steps/s",
         us(g("bare_physics_steps_per_s_c_rollout")), None),
        ("Go1Sim.step_physics (PD + checks)", g("driver_physics_steps_per_s"), "steps/s",
         us(g("driver_physics_steps_per_s")), None),
        ("Go1Sim.step_control (2 steps + state), no ROS", g("sim_step_control_ticks_per_s"), "ticks/s",
         us(g("sim_step_control_ticks_per_s")), rtf(g("sim_step_control_ticks_per_s"))),
        ("lockstep ROS, bridge + echo, 1 process", g("lockstep_ticks_per_s_one_process"), "ticks/s",
         us(g("lockstep_ticks_per_s_one_process")), g("realtime_factor_one_process")),
        ("lockstep ROS, 2 processes (DDS), /bridge/status", g("lockstep_ticks_per_s_two_processes"),
         "ticks/s", us(g("lockstep_ticks_per_s_two_processes")), g("realtime_factor_two_processes")),
        ("lockstep ROS, 2 processes, /clock probe", g("lockstep_ticks_per_s_two_processes_from_clock"),
         "ticks/s", us(g("lockstep_ticks_per_s_two_processes_from_clock")),
         g("realtime_factor_two_processes_from_clock")),
    ]
    print()
    _common.print_table(["measurement", "rate", "unit", "us each", "RTF @500Hz"], rows,
                        title=f"bench_bridge  ({data['date']}, nproc {data['nproc']}, "
                              f"Python {data['python']}, MuJoCo {data['mujoco']}, "
                              f"load {data.get('loadavg_1_5_15_at_start')})")
    if g("driver_overhead_us_per_step") is not None:
        print(f"driver overhead: {g('driver_overhead_us_per_step'):.1f} us/step "
              f"({100 * g('driver_overhead_fraction_of_step'):.0f}% of a driver step); "
              f"Go1Sim.state(): {g('sim_state_us'):.1f} us; "
              f"mean contacts {g('physics_mean_contacts'):.1f}; replay error "
              f"{g('physics_replay_max_abs_state_error'):.1e}")
    use = {k: g(f"cpu_use_{k}") for k in ("physics", "one_process", "two_processes",
                                            "two_processes_clock_probe") if g(f"cpu_use_{k}")}
    if use:
        print("CPU cores busy (benchmark's processes / other processes on the machine): " + ", ".join(
            f"{k} {u['benchmark_cores']:.2f} / {u['other_processes_cores']:.2f}" for k, u in use.items()))
        if any(u["other_processes_cores"] > 0.3 for u in use.values()):
            print("WARNING: other processes used CPU during the measurements; the rates are lower bounds")
    if g("clock_messages_seen") is not None:
        print(f"/clock probe saw {g('clock_messages_seen')} of {g('clock_messages_expected')} ticks; "
              f"bridge's own realtime_factor (status) {g('bridge_reported_realtime_factor_two_processes')}")
    if g("profile_top"):
        print(f"\ncProfile of the one-process loop ({g('profiled_ticks_per_s_one_process'):.0f} ticks/s "
              "under the profiler), top by own time, per tick:")
        _common.print_table(["function", "calls/tick", "own us/tick", "cum us/tick"],
                            [(r["function"], r["calls_per_tick"], r["tottime_us_per_tick"],
                              r["cumtime_us_per_tick"]) for r in g("profile_top")])
        print()
        _common.print_table(["where a tick goes (cumulative, nested)", "calls/tick", "cum us/tick"],
                            [(r["what"], r["calls_per_tick"], r["cumtime_us_per_tick"])
                             for r in g("profile_breakdown")])
    path = _common.write_json(args.out, data)
    print(f"\nwrote {path} in {data['total_wall_s']:.0f} s total")
    if errors:
        for label, err in errors.items():
            print(f"FAILED {label}: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
