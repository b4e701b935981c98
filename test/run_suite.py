"""The suite as `make test` runs it (README, "Tests"): two phases and one closing line.

1. parallel: pytest-xdist on both cores (``-n 2 --dist loadgroup``), every test not marked
   ``serial``; the tests that share a closed-loop run carry one ``xdist_group`` and stay on
   one worker (test/conftest.py orders the units, heaviest first);
2. serial: the tests marked ``serial`` (realtime runs, which need the machine to themselves).

Each phase prints pytest's own summary and ``--durations``; the last line is the total of
both, ``suite: N passed, N failed, N skipped``, and the exit code is non-zero if any test
failed or none ran. ``-m EXPR`` narrows both phases (``make test-fast``: ``-m "not slow"``);
other arguments go to pytest as they are. Ctrl-C (SIGINT to this process or its group) is
passed on once to the running phase, whose pytest stops and prints its summary; the next
phase is not started.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WORKERS = 2
INTERRUPT_GRACE_S = 10.0      # after Ctrl-C, a phase that has not stopped within this is killed


def _counts(junit: Path) -> dict:
    """passed / failed / skipped of a pytest junit-xml report (errors count as failed)."""
    if not junit.exists():
        return {"passed": 0, "failed": 0, "skipped": 0}
    root = ET.parse(junit).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    total = {k: sum(int(s.get(k, 0)) for s in suites) for k in ("tests", "failures", "errors", "skipped")}
    failed = total["failures"] + total["errors"]
    return {"passed": total["tests"] - failed - total["skipped"], "failed": failed, "skipped": total["skipped"]}


def _run_phase(cmd: list[str]) -> tuple[int, bool]:
    """Run one pytest phase in a process group of its own; (exit code, interrupted)."""
    child = subprocess.Popen(cmd, cwd=ROOT, process_group=0)
    interrupted = False
    while True:
        try:
            return child.wait(), interrupted
        except KeyboardInterrupt:
            if interrupted:
                continue
            interrupted = True
            os.killpg(child.pid, signal.SIGINT)        # as a terminal's Ctrl-C, once: pytest's summary
            try:
                return child.wait(timeout=INTERRUPT_GRACE_S), True
            except subprocess.TimeoutExpired:
                os.killpg(child.pid, signal.SIGKILL)
                return child.wait(), True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-m", dest="marker", default=None, help="a marker expression for both phases")
    parser.add_argument("--workers", type=int, default=WORKERS, help="xdist workers of the parallel phase")
    args, extra = parser.parse_known_args(argv)
    # Ctrl-C is ours to pass on, even where this process was started with SIGINT ignored
    # (an interpreter that starts with SIGINT ignored keeps it so; an xdist worker's children do)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    narrow = f"({args.marker}) and " if args.marker else ""
    pytest = [sys.executable, "-m", "pytest"]
    totals = {"passed": 0, "failed": 0, "skipped": 0}
    walls, broken = [], False
    with tempfile.TemporaryDirectory(prefix="suite-") as tmp:
        phases = [("parallel", [*pytest, "-n", str(args.workers), "--dist", "loadgroup", "--no-loadscope-reorder",
                                "-m", narrow + "not serial", "--durations=20"]),
                  ("serial", [*pytest, "-m", narrow + "serial", "--durations=5"])]
        for name, cmd in phases:
            junit = Path(tmp) / f"{name}.xml"
            t0 = time.monotonic()
            code, interrupted = _run_phase([*cmd, f"--junitxml={junit}", *extra])
            walls.append(f"{name} {time.monotonic() - t0:.0f} s")
            for key, value in _counts(junit).items():
                totals[key] += value
            if interrupted:
                print(f"suite: interrupted during the {name} phase", flush=True)
                return 130
            if code not in (0, 1, 5):          # 5: this phase selected no test
                print(f"suite: the {name} phase ended with pytest's exit code {code}", flush=True)
                broken = True
    ran = totals["passed"] + totals["failed"]
    print(f"suite wall time: {', '.join(walls)}", flush=True)
    print(f"suite: {totals['passed']} passed, {totals['failed']} failed, {totals['skipped']} skipped", flush=True)
    if ran == 0:
        print("suite: no test ran: that is a failure", flush=True)
        return 1
    return 1 if totals["failed"] or broken else 0


if __name__ == "__main__":
    sys.exit(main())
