"""Bringup helpers that need no closed loop: how node processes are started and scheduled."""

import os
import subprocess
import sys

import pytest

from legged_density_planner import bringup

SLEEPER = ["-n", "1", "-r", "1", "import time; time.sleep(5)"]   # python -m timeit ...: a quiet 5 s


def _fifo_permitted() -> bool:
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def _start(monkeypatch, tmp_path, nice=0, rt_priority=None):
    monkeypatch.setitem(bringup.MODULES, "sleeper", "timeit")
    monkeypatch.setitem(bringup.NICENESS, "sleeper", nice)
    return bringup._start_process("sleeper", SLEEPER, tmp_path, rt_priority)


def _stop(p):
    p.kill()
    p.wait()


def test_node_processes_are_niced_and_get_one_blas_thread(monkeypatch, tmp_path):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    p = _start(monkeypatch, tmp_path, nice=7)
    try:
        assert bringup._scheduling({"sleeper": p}) == {"sleeper": "nice 7"}
        environ = (open(f"/proc/{p.pid}/environ", "rb").read().split(b"\0"))
        assert b"OPENBLAS_NUM_THREADS=1" in environ
    finally:
        _stop(p)
    assert (tmp_path / "logs" / "sleeper.log").exists()


def test_realtime_priority_where_permitted(monkeypatch, tmp_path):
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO is not permitted here: the fallback is tested below")
    p = _start(monkeypatch, tmp_path, rt_priority=12)
    try:
        assert bringup._scheduling({"sleeper": p}) == {"sleeper": "fifo 12"}
    finally:
        _stop(p)


def test_without_the_permission_the_node_runs_at_normal_priority(monkeypatch, tmp_path):
    def refuse(*_args):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)     # the forked child runs this copy
    p = _start(monkeypatch, tmp_path, nice=3, rt_priority=12)
    try:
        assert p.poll() is None
        assert bringup._scheduling({"sleeper": p}) == {"sleeper": "nice 3"}
    finally:
        _stop(p)
