"""Runs that cannot hear each other (stack.isolation): leased ROS domains, one-process runs
with discovery off, and two whole runs at once on this machine, each reaching its own goal."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from legged_density_planner.stack import isolation
from stack_helpers import WALK_TEMPLATE

LEGGED_NAV = Path(sys.executable).parent / "legged-nav"
HOLD = "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_CREAT | os.O_RDWR); " \
       "fcntl.flock(fd, fcntl.LOCK_EX); print('held', flush=True); time.sleep(60)"


def test_leases_are_exclusive_released_and_skip_another_process(tmp_path):
    domains = range(5, 9)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path / "5.lock")], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        a = isolation.DomainLease(domains, tmp_path)
        b = isolation.DomainLease(domains, tmp_path)
        assert (a.domain, b.domain) == (6, 7)          # 5 is held by the other process
        a.release()
        c = isolation.DomainLease(domains, tmp_path)
        assert c.domain == 6                           # released: free again
        d = isolation.DomainLease(domains, tmp_path)
        assert d.domain == 8
        with pytest.raises(RuntimeError, match="every ROS domain id of 5-8 is leased"):
            isolation.DomainLease(domains, tmp_path)
    finally:
        holder.kill()
        holder.wait()
    e = isolation.DomainLease(domains, tmp_path)       # the holder died: the kernel dropped its lock
    assert e.domain == 5
    for lease in (b, c, d, e):
        lease.release()


def test_run_scope_sets_and_restores_the_environment(monkeypatch):
    monkeypatch.setenv(isolation.DISCOVERY, "SUBNET")
    monkeypatch.delenv(isolation.DOMAIN, raising=False)
    with isolation.run_scope(processes=False) as scope:
        assert os.environ[isolation.DISCOVERY] == "OFF" and scope.domain is None
    assert os.environ[isolation.DISCOVERY] == "SUBNET"
    with isolation.run_scope(processes=True) as one, isolation.run_scope(processes=True) as two:
        assert os.environ[isolation.DISCOVERY] == "LOCALHOST"
        assert one.domain != two.domain and os.environ[isolation.DOMAIN] == str(two.domain)
    assert isolation.DOMAIN not in os.environ and os.environ[isolation.DISCOVERY] == "SUBNET"
    with isolation.run_scope(processes=False, visible=True) as scope:
        assert os.environ[isolation.DISCOVERY] == "SUBNET" and "visible" in scope.text
    with isolation.run_scope(processes=True, domain=42) as scope:
        assert scope.domain == 42 and os.environ[isolation.DOMAIN] == "42"




# Sim: two 1 m walks to their goals (WALK_TEMPLATE), at once.
@pytest.mark.slow
def test_two_runs_at_once_each_reach_their_own_goal(tmp_path):
    """Two default (one-process, lockstep) runs started together with goals at right angles:
    a run that heard the other's /goal_pose or joint commands would walk off or fall."""
    procs = []
    env = {k: v for k, v in os.environ.items() if k not in (isolation.DISCOVERY, isolation.DOMAIN)}
    for name, gx, gy in (("east", 1.0, 0.0), ("north", 0.0, 1.0)):
        world = tmp_path / f"{name}.yaml"
        world.write_text(WALK_TEMPLATE.format(name=name, gx=gx, gy=gy))
        procs.append(subprocess.Popen([str(LEGGED_NAV), "run", str(world), "--out", str(tmp_path / name), "--no-bag"],
                                      env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    outputs = [p.communicate(timeout=600)[0] for p in procs]
    for name, goal, proc, out in zip(("east", "north"), ([1.0, 0.0], [0.0, 1.0]), procs, outputs):
        assert proc.returncode == 0, out[-3000:]
        assert "discovery OFF" in out
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["goal"] == goal and summary["reached_goal"] and not summary["fell"], summary
        assert summary["ros"] == {"discovery": "OFF", "domain_id": None, "namespace": "/"}
