"""The suite's own machinery (test/run_suite.py): the closing line, and Ctrl-C during a
closed-loop test ending the suite within 10 s with pytest's summary."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import run_suite

HERE = Path(__file__).resolve().parent
JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest" errors="1" failures="2"
skipped="3" tests="20"></testsuite></testsuites>"""


def test_the_closing_counts_come_from_the_junit_report(tmp_path):
    (tmp_path / "a.xml").write_text(JUNIT)
    assert run_suite._counts(tmp_path / "a.xml") == {"passed": 14, "failed": 3, "skipped": 3}
    assert run_suite._counts(tmp_path / "missing.xml") == {"passed": 0, "failed": 0, "skipped": 0}


@pytest.mark.slow       # ordered with the closed-loop tests, so that it runs before the trot below
def test_an_init_of_rclpys_default_context_installs_rclpys_sigint_handler():
    """And it stays installed for the rest of the process: the Ctrl-C test below runs this
    first, on the same worker, to show that the suite still stops (rclpy's handler shuts its
    Contexts down, then calls the interpreter's)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions, get_current_signal_handlers_options

    rclpy.init()
    try:
        assert get_current_signal_handlers_options() == SignalHandlerOptions.ALL
    finally:
        rclpy.shutdown()


# Sim: about 3 s of a trot, then Ctrl-C.
@pytest.mark.slow
def test_ctrl_c_in_a_closed_loop_test_ends_the_suite_within_ten_seconds_with_its_summary(tmp_path):
    """`make test`'s runner in a session of its own (as a terminal's foreground group), a
    closed-loop test under way on an xdist worker (rclpy nodes spinning, MuJoCo stepping):
    SIGINT to the group, as Ctrl-C sends it. One worker, which first runs a test that inits
    rclpy's default Context (rclpy's own SIGINT handler is then installed in that worker)."""
    started = tmp_path / "started"
    first = "test/test_suite.py::test_an_init_of_rclpys_default_context_installs_rclpys_sigint_handler"
    target = "test/test_locomotion.py::test_speed_steps_to_one_metre_per_second_and_back"
    env = dict(os.environ, LEGGED_NAV_TEST_STARTED=str(started))
    proc = subprocess.Popen([sys.executable, str(HERE / "run_suite.py"), "--workers", "1", first, target,
                             "-p", "no:cacheprovider"],
                            cwd=HERE.parent, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not (started.exists() and "test_speed_steps" in started.read_text()):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
            time.sleep(0.2)
        time.sleep(3.0)                     # into the loop: the nodes are built, the robot trots
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)
        t0 = time.monotonic()
        out, _ = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert took < 10.0, (took, out[-3000:])
    assert proc.returncode == 130, out[-3000:]
    assert "KeyboardInterrupt" in out and "suite: interrupted during the parallel phase" in out, out[-3000:]
    assert first in started.read_text()
    assert "1 passed" in out or "no tests ran" in out, out[-3000:]        # pytest's closing summary
