"""Node processes of a run: start (niced, one BLAS thread, optionally SCHED_FIFO), watch, stop."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

from legged_density_planner.ros.spin import RT_PRIORITY_ENV

PROFILER = "legged_density_planner.stack.profile"   # python -m PROFILER OUT.prof MODULE ...
# One BLAS thread per node process: the stack's matrices are small, and idle OpenBLAS
# threads spin on a core the other nodes need.
NODE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def ros_arg(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value if value else "''"
    return json.dumps(value)


def start_process(name: str, module: str, args: list, out: Path, nice: int = 0, rt_priority: int | None = None,
                  env: dict | None = None, append_log: bool = False):
    """One node process (``python -m module args``), its output in ``out/logs/NAME.log``
    (``append_log``: after the earlier run's, for a restart); at ``nice``; with
    ``rt_priority`` it runs SCHED_FIFO at that priority, where permitted, from the moment
    its nodes are built; ``env``: variables added to this process's environment."""
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    cmd = [sys.executable, "-m", module] + args
    profile_dir = os.environ.get("LEGGED_NAV_PROFILE_DIR")
    if profile_dir:   # LEGGED_NAV_PROFILE_DIR: a CPU-time cProfile of each node process
        cmd[1:3] = ["-m", PROFILER, str(Path(profile_dir) / f"{name}.prof"), module]
    log_file = open(logs / f"{name}.log", "a" if append_log else "w", encoding="utf-8")
    env = dict(NODE_ENV, **os.environ, **(env or {}))
    env.pop(RT_PRIORITY_ENV, None)
    if rt_priority:   # the node switches itself once it is up (spin.enter_realtime)
        env[RT_PRIORITY_ENV] = str(rt_priority)
    return subprocess.Popen(cmd, stdout=log_file, stderr=subprocess.STDOUT, env=env,
                            preexec_fn=(lambda: os.nice(nice)) if nice else None)


def scheduling(processes: dict) -> dict:
    """How each node process is scheduled: "fifo N" (real-time) or "nice N"."""
    out = {}
    for name, p in processes.items():
        try:
            if os.sched_getscheduler(p.pid) == os.SCHED_FIFO:
                out[name] = f"fifo {os.sched_getparam(p.pid).sched_priority}"
            else:
                out[name] = f"nice {os.getpriority(os.PRIO_PROCESS, p.pid)}"
        except OSError:
            out[name] = None
    return out


def peak_rss_mb(processes: dict) -> dict:
    """Peak resident memory (VmHWM) of each node process, or of this one process, in MB."""
    if not processes:
        return {"all_nodes_one_process": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}
    out = {}
    for name, p in processes.items():
        try:
            for line in Path(f"/proc/{p.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    out[name] = round(int(line.split()[1]) / 1024, 1)
        except OSError:
            out[name] = None
    return out


def cpu_seconds(processes: dict) -> dict:
    """CPU time (user + system, s) of each node process and of this one."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    label = "supervisor" if processes else "all_nodes_one_process"
    out = {label: ru.ru_utime + ru.ru_stime}
    tick = os.sysconf("SC_CLK_TCK")
    for name, p in processes.items():
        try:
            fields = Path(f"/proc/{p.pid}/stat").read_text().rsplit(")", 1)[1].split()
            out[name] = (int(fields[11]) + int(fields[12])) / tick   # utime, stime
        except (OSError, IndexError, ValueError):
            out[name] = None
    return out


def cpu_rates(start, end, sim_seconds: float) -> dict:
    """CPU seconds per simulated second of each process between two _cpu_seconds samples."""
    if start is None or sim_seconds <= 0:
        return {}
    return {k: round((end[k] - start[k]) / sim_seconds, 3) if end.get(k) is not None and start.get(k) is not None
            else None for k in end}


STOP_GRACE_S = 10.0       # wall s a node process has to exit after SIGINT before it is killed
LAST = ("recorder",)      # stopped after the others, each with its own grace (a bag to finish)


def stop_processes(processes: dict, grace: dict | None = None) -> list[str]:
    """SIGINT to every process, those of LAST once the others have exited (a bag recorder
    then finishes its bag with the CPU to itself); a process still running after its grace
    (``grace`` {name: s}, default STOP_GRACE_S) is killed. Returns the names killed."""
    grace = grace or {}
    killed = []
    for group in ([n for n in processes if n not in LAST], [n for n in processes if n in LAST]):
        for name in group:
            if processes[name].poll() is None:
                processes[name].send_signal(signal.SIGINT)
        for name in group:
            p = processes[name]
            try:
                p.wait(timeout=grace.get(name, STOP_GRACE_S))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                killed.append(name)
    return killed
