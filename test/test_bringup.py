"""Bringup helpers that need no closed loop: how node processes are started and scheduled."""

import os
import shutil
import subprocess
import sys

import pytest

from legged_density_planner.stack import bringup, processes
from ros_helpers import fifo_permitted

SLEEPER = ["-n", "1", "-r", "1", "import time; time.sleep(5)"]   # python -m timeit ...: a quiet 5 s


def _start(monkeypatch, tmp_path, nice=0, rt_priority=None):
    return processes.start_process("sleeper", "timeit", SLEEPER, tmp_path, nice=nice, rt_priority=rt_priority)


def _stop(p):
    p.kill()
    p.wait()


def test_node_processes_are_niced_and_get_one_blas_thread(monkeypatch, tmp_path):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    p = _start(monkeypatch, tmp_path, nice=7)
    try:
        assert processes.scheduling({"sleeper": p}) == {"sleeper": "nice 7"}
        environ = (open(f"/proc/{p.pid}/environ", "rb").read().split(b"\0"))
        assert b"OPENBLAS_NUM_THREADS=1" in environ
    finally:
        _stop(p)
    assert (tmp_path / "logs" / "sleeper.log").exists()


def test_a_profiled_node_process_profiles_each_thread_on_its_own_cpu_clock(monkeypatch, tmp_path):
    """LEGGED_NAV_PROFILE_DIR: the main thread in NAME.prof, each other thread in
    NAME-<thread>.prof, each charged its own CPU only (the process's clock charged a main thread
    that waited the CPU a busy thread beside it used)."""
    import pstats

    (tmp_path / "two_threads.py").write_text(
        "import threading, time\n"
        "def spin():\n"
        "    end = time.thread_time() + 0.3\n"
        "    while time.thread_time() < end:\n"
        "        pass\n"
        "def waiting():\n"
        "    worker.join()\n"
        "worker = threading.Thread(target=spin, name='busy loop')\n"
        "worker.start()\n"
        "waiting()\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("LEGGED_NAV_PROFILE_DIR", str(tmp_path))
    p = processes.start_process("probe", "two_threads", [], tmp_path)
    assert p.wait(timeout=60) == 0, (tmp_path / "logs" / "probe.log").read_text()

    def cpu_of(prof, function):
        stats = pstats.Stats(str(tmp_path / prof)).stats
        return max(cum for (_, _, name), (_, _, _, cum, _) in stats.items() if name == function)

    assert cpu_of("probe-busy_loop.prof", "spin") >= 0.25
    assert cpu_of("probe.prof", "waiting") < 0.1


def test_realtime_priority_is_passed_to_the_node_process(monkeypatch, tmp_path):
    monkeypatch.setenv("LEGGED_NAV_RT_PRIORITY", "77")     # never inherited from the caller
    p = _start(monkeypatch, tmp_path, rt_priority=12)
    q = _start(monkeypatch, tmp_path)
    try:
        assert b"LEGGED_NAV_RT_PRIORITY=12" in open(f"/proc/{p.pid}/environ", "rb").read().split(b"\0")
        assert not any(v.startswith(b"LEGGED_NAV_RT_PRIORITY=")
                       for v in open(f"/proc/{q.pid}/environ", "rb").read().split(b"\0"))
        assert processes.scheduling({"sleeper": p}) == {"sleeper": "nice 0"}   # until its node is up
    finally:
        _stop(p)
        _stop(q)


ENTER = """
import os, threading, time
from legged_density_planner.ros.spin import enter_realtime
threading.Thread(target=time.sleep, args=(2,), daemon=True).start()
switched, errors = enter_realtime(11)
tasks = os.listdir("/proc/self/task")
policies = {os.sched_getscheduler(int(t)) for t in tasks}
print(len(tasks), switched, len(errors), policies == {os.SCHED_FIFO}, os.sched_getparam(0).sched_priority)
"""


def test_enter_realtime_switches_every_thread():
    if not fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here: the refusal is tested below")
    out = subprocess.run([sys.executable, "-c", ENTER], capture_output=True, text=True, check=True).stdout
    threads, switched, errors, all_fifo, priority = out.split()
    assert int(threads) >= 2 and switched == threads and errors == "0" and all_fifo == "True" and priority == "11"


def test_enter_realtime_without_the_permission_reports_and_keeps_running():
    cmd = [sys.executable, "-c", "import resource\nresource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))\n" + ENTER]
    if os.geteuid() == 0:   # root may always, unless the capability is gone
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv (util-linux) to drop CAP_SYS_NICE")
        cmd = ["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"] + cmd
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    threads, switched, errors, all_fifo, _ = out.split()
    assert switched == "0" and errors == threads and all_fifo == "False"


def test_node_processes_executor_is_chosen_by_environment(monkeypatch):
    from rclpy.executors import SingleThreadedExecutor

    from legged_density_planner.ros.spin import make_executor

    import rclpy

    monkeypatch.setenv("LEGGED_NAV_EXECUTOR", "multi")
    with pytest.raises(ValueError, match="LEGGED_NAV_EXECUTOR.*'multi'"):
        make_executor()
    rclpy.init()    # run_node's order: the default context first
    try:
        monkeypatch.setenv("LEGGED_NAV_EXECUTOR", "single")
        single = make_executor()
        assert isinstance(single, SingleThreadedExecutor)
        single.shutdown()
        monkeypatch.setenv("LEGGED_NAV_EXECUTOR", "events")
        events = make_executor()
        assert type(events).__name__ == "EventsExecutor"
        events.shutdown()
    finally:
        rclpy.shutdown()


def test_settle_heap_freezes_what_is_alive_and_a_node_process_settles_once_its_nodes_are_built(monkeypatch):
    import gc

    import rclpy

    from legged_density_planner.ros import spin

    try:
        spin.settle_heap()
        assert gc.get_freeze_count() > 1000       # the modules and models of this process
    finally:
        gc.unfreeze()
    order = []

    def make():
        order.append("make")
        return [rclpy.create_node("heap_probe")], None

    def settle():
        order.append("settle")
        raise KeyboardInterrupt                   # stop there: run_nodes exits cleanly

    monkeypatch.setattr(spin, "settle_heap", settle)
    assert spin.run_nodes(make, "heap_probe") == 0
    assert order == ["make", "settle"]


def test_legged_nav_stand_runs_the_stand_controller_in_the_loop(tmp_path, capsys, monkeypatch):
    import gc
    import json

    from legged_density_planner.ros import spin
    from legged_density_planner.stack import bringup, cli

    frozen = []

    def settle():
        spin.settle_heap()
        frozen.append(gc.get_freeze_count())

    monkeypatch.setattr(bringup, "settle_heap", settle)
    assert cli.main(["stand", "--out", str(tmp_path), "--seconds", "1.0", "--scenario", "paper_single_obstacle"]) == 0
    # the heap frozen once the run's nodes were built, and collectable again after it
    assert len(frozen) == 1 and frozen[0] > 1000 and gc.get_freeze_count() == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["sim_time_s"] >= 1.0 and not summary["fell"]
    assert summary["max_height_error_m"] < 0.02 and summary["counters"]["clipped_steps"] == 0
    assert summary["scenario"] == "paper_single_obstacle"
    assert "max_height_error_m" in capsys.readouterr().out


_ON_SIGINT = """
import signal, sys, time
path, ignore = sys.argv[1], sys.argv[2] == "ignore"
def on_sigint(*_):
    open(path, "a").write(f"sigint {time.monotonic()}\\n")
    if not ignore:
        time.sleep(0.3)            # a bag to finish
        open(path, "a").write(f"exit {time.monotonic()}\\n")
        sys.exit(0)
signal.signal(signal.SIGINT, on_sigint)
open(path, "w").write("ready\\n")
while True:
    time.sleep(0.05)
"""


def test_stop_processes_stops_the_recorder_last_and_kills_what_outlives_its_grace(tmp_path):
    """SIGINT to the node processes first; the recorder only once they have exited (it then
    finishes its bag with the CPU to itself); one that ignores SIGINT is killed after its grace."""
    import time

    files = {name: tmp_path / f"{name}.txt" for name in ("nmpc", "stubborn", "recorder")}
    started = {name: subprocess.Popen([sys.executable, "-c", _ON_SIGINT, str(path),
                                       "ignore" if name == "stubborn" else "exit"])
               for name, path in files.items()}
    deadline = time.monotonic() + 30
    while not all(p.exists() and p.read_text().startswith("ready") for p in files.values()):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    killed = processes.stop_processes(started, {"stubborn": 0.5, "recorder": 10.0})
    assert killed == ["stubborn"] and started["stubborn"].returncode == -9
    events = {name: dict(line.split() for line in path.read_text().splitlines()[1:]) for name, path in files.items()}
    assert float(events["recorder"]["sigint"]) >= float(events["nmpc"]["exit"])     # after the others
    assert "exit" in events["recorder"] and started["recorder"].returncode == 0


@pytest.mark.parametrize("argv, processes", [
    ([], False),                                            # lockstep: one process
    (["--mode", "realtime"], True),                         # realtime: the layout that measured faster
    (["--mode", "realtime", "--one-process"], False),
    (["--mode", "realtime", "--mpc", "thread"], False),     # an option of one process
    (["--mode", "realtime", "--visible"], False),
    (["--processes"], True),
    (["--mode", "realtime", "--separate-wbc"], True),
])
def test_legged_nav_run_starts_node_processes_by_default_in_realtime(argv, processes):
    """Issue 23: `legged-nav run --mode realtime` with no flags is the --processes layout
    (benchmarks/results/stack_realtime.json); --one-process, --mpc or --visible keep one."""
    from legged_density_planner.stack import cli

    args = cli.build_parser().parse_args(["run", "paper_two_obstacles", "--out", "out", *argv])
    assert cli.run_processes(args) is processes


def test_the_last_of_processes_and_one_process_wins():
    """The last of --processes / --one-process wins (argparse's store to one destination)."""
    from legged_density_planner.stack import cli

    parse = cli.build_parser().parse_args
    assert cli.run_processes(parse(["run", "s", "--out", "o", "--processes", "--one-process"])) is False
    assert cli.run_processes(parse(["run", "s", "--out", "o", "--one-process", "--processes"])) is True


@pytest.mark.parametrize("separate_wbc, record, lidar", [(False, True, False), (True, True, False), (False, False, True)])
def test_a_multi_process_runs_clock_waits_for_every_stage_process(tmp_path, separate_wbc, record, lidar):
    """The bridge's start_after_any of a --processes run: the node of every stage process,
    each subscribed to /clock, and the supervisor's reader of the truth, so that the clock does
    not leave t = 0 before the control loop's participant has matched them all (a planner
    process not yet discovered had stayed at t = 0 for the 2 s of sim to its kill: no plan in a
    loaded suite); the recorder stays in start_after_nodes (matched on every state topic) when
    the run records."""
    options = bringup.RunOptions(scenario="paper_two_obstacles", out=tmp_path, processes=True,
                                 separate_wbc=separate_wbc, record=record)
    stages = ("planner", "body_planner") + (("mapper",) if lidar else ())
    runner = bringup.Runner(options, {n: {} for n in ("bridge", "planner", "body_planner", "mapper", "nmpc", "wbc",
                                                      "estimator")}, stages)
    try:
        expected = {"density_planner_node", "body_planner", "centroidal_nmpc"}
        expected |= {"obstacle_mapper"} if lidar else set()
        expected |= {"wbc", "state_estimator"} if separate_wbc else set()
        assert set(runner._clock_waits()) == expected
        runner.supervisor_reader = "_supervisor_ground_truth_odom"       # a run's supervisor
        assert set(runner._clock_waits()) == expected | {"_supervisor_ground_truth_odom"}
        assert "mujoco_bridge" not in runner._clock_waits() and "bag_recorder" not in runner._clock_waits()
        assert runner._nice("planner") == runner._nice("recorder") == 0          # lockstep: one priority
    finally:
        runner.shutdown()
    realtime = bringup.RunOptions(scenario="paper_two_obstacles", out=tmp_path, processes=True, mode="realtime")
    runner = bringup.Runner(realtime, {n: {} for n in ("bridge", "nmpc")}, ("planner",))
    try:
        assert (runner._nice("planner"), runner._nice("recorder"), runner._nice("nmpc")) == (10, 10, 0)
    finally:
        runner.shutdown()
