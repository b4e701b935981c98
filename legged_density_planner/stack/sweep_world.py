"""One world of ``legged-nav sweep`` in a process of its own (the thin shell around ``run_scenario``).

``python -m legged_density_planner.stack.sweep_world SCENARIO.yaml --out DIR [--state S]
[--no-bag] [--no-plots] [--parent-pid PID]`` runs the whole stack on the world as ``legged-nav run``
does (one process, lockstep: ROS discovery OFF), on a ROS domain id leased for this
process alone (:class:`~legged_density_planner.stack.isolation.DomainLease`, a second fence
besides discovery OFF), then writes ``DIR/paths.json`` (the first plan and the walked
path, :func:`~legged_density_planner.stack.sweep_report.run_paths`) for the sweep's grid.
``--no-bag`` deletes the bag once the paths and plots are made. ``--parent-pid``: the
process dies with the sweep that started it (Linux ``PR_SET_PDEATHSIG``), so a killed
sweep leaves no world running. Exit status 0 when the run ended and wrote its summary
(whatever its outcome), 1 on an exception (the traceback is the log's end).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shutil
import signal
import sys
from pathlib import Path

from legged_density_planner.stack import isolation, sweep_report
from legged_density_planner.stack.bringup import STATE_SOURCES, RunOptions, run_scenario

PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):     # not Linux: the sweep kills its worlds itself
        return
    if os.getppid() != parent_pid:        # the sweep ended before the line above
        os._exit(1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="sweep_world", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", help="the world's scenario YAML")
    parser.add_argument("--out", required=True, help="the world's output folder")
    parser.add_argument("--state", choices=STATE_SOURCES, default="estimated")
    parser.add_argument("--no-bag", action="store_true", help="delete the bag after the paths and plots")
    parser.add_argument("--no-plots", action="store_true", help="draw no plots of the world")
    parser.add_argument("--parent-pid", type=int, default=None, help="die with this process")
    args = parser.parse_args(argv)
    if args.parent_pid is not None:
        _die_with_parent(args.parent_pid)
    lease = isolation.DomainLease()
    os.environ[isolation.DOMAIN] = str(lease.domain)
    try:
        out = Path(args.out)
        summary = run_scenario(RunOptions(scenario=args.scenario, out=out, state=args.state, plots=not args.no_plots))
        bag_dir = out / "bag"
        (out / "paths.json").write_text(json.dumps(sweep_report.run_paths(bag_dir)) + "\n", encoding="utf-8")
        summary["ros"] = dict(summary.get("ros") or {}, domain_id=lease.domain)
        if args.no_bag:
            shutil.rmtree(bag_dir, ignore_errors=True)
            summary["bag"] = None
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    finally:
        lease.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
