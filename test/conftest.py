"""Shared fixtures: a hermetic rclpy Context per test, closed-loop runs made once and shared,
and how the suite is scheduled on two cores (README, "Tests").

Scheduling (pytest-xdist ``--dist loadgroup``, see test/run_suite.py): a closed-loop test is a
work unit of its own unless it shares a run (then its ``xdist_group`` keeps the tests of that
run on one worker, where the session fixture ``closed_loop`` makes the run once); the tests of
one unit-test module are one unit (their module fixtures are built once). The closed-loop
units go first, the heaviest first, so that the short unit tests fill the end of both workers.
Tests marked ``serial`` (realtime: they need the machine to themselves) run in a phase of
their own after the parallel one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

# In-process tests must not discover (or be discovered by) anything else on the machine.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy loads (see the packages' __init__)
os.environ.setdefault("MUJOCO_GL", "osmesa")         # offscreen rendering (Debian libosmesa6, make deps)

# pytest-timeout: a hang fails with a traceback instead of eating CI's time. pytest.ini's
# ``timeout`` holds for every test; a closed-loop test (marked slow) gets this one. The
# slowest closed-loop test takes about two minutes here with the other core busy: this
# covers a machine three times slower, loaded the same way.
SLOW_TIMEOUT_S = 900

# The closed-loop modules, heaviest first (their tests start the workers; the unit tests follow).
HEAVY_FIRST = ("test_fault_runs", "test_stack", "test_perception", "test_namespace", "test_sweep", "test_wbc", "test_suite",
               "test_locomotion", "test_isolation", "test_estimator", "test_regression", "test_ros2_run")


def pytest_collection_modifyitems(config, items):
    def rank(item):
        module = item.module.__name__
        if item.get_closest_marker("slow") is None:
            return (1, 0)
        return (0, HEAVY_FIRST.index(module) if module in HEAVY_FIRST else len(HEAVY_FIRST))

    for item in items:
        slow = item.get_closest_marker("slow") is not None
        if slow and item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(SLOW_TIMEOUT_S))
        if not slow and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    items.sort(key=rank)      # stable: within a rank, the order of collection


STARTED_FILE = "LEGGED_NAV_TEST_STARTED"     # test_suite.py: where a test's start is written


def pytest_runtest_call(item):
    """With $LEGGED_NAV_TEST_STARTED set, append the node id of each test as its body starts
    (how test_suite.py knows that a child pytest is inside a closed-loop test)."""
    path = os.environ.get(STARTED_FILE)
    if path:
        with open(path, "a") as f:
            f.write(item.nodeid + "\n")


@pytest.fixture
def ros_context():
    """A fresh, initialised rclpy Context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


@pytest.fixture
def executor(ros_context):
    """A SingleThreadedExecutor on the test's Context; nodes added to it are destroyed after."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        for node in list(ex.get_nodes()):
            ex.remove_node(node)
            node.destroy_node()
        ex.shutdown()


@dataclass(frozen=True)
class Run:
    """A closed-loop run made once: its live summary and its output folder (summary.json,
    bag/, the plots)."""

    summary: dict
    out: Path

    @property
    def bag(self) -> Path:
        return self.out / "bag"


@pytest.fixture(scope="session")
def closed_loop(tmp_path_factory):
    """``closed_loop(scenario, **RunOptions fields)``: the run of ``bringup.run_scenario``
    with these arguments, made the first time it is asked for in this pytest process and
    handed to every test that asks again (the tests that share it carry one xdist_group, so
    they run in this process). A run that raised raises the same error for each of them."""
    from legged_density_planner.stack.bringup import RunOptions, run_scenario

    runs: dict = {}

    def run(scenario: str, **options) -> Run:
        options.setdefault("plots", False)     # drawn only where a test looks at them (4 s a run)
        key = (scenario, tuple(sorted((k, repr(v)) for k, v in options.items())))
        if key not in runs:
            out = tmp_path_factory.mktemp("run")
            try:
                runs[key] = Run(run_scenario(RunOptions(scenario=scenario, out=out, quiet=True, **options)), out)
            except Exception as exc:       # noqa: BLE001 - handed on to each test of the run
                runs[key] = exc
        if isinstance(runs[key], Exception):
            raise runs[key]
        return runs[key]

    return run
