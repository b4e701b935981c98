#!/usr/bin/env python3
"""What watching a run live in Foxglove costs the loop, in one run of this script: the same
lockstep run of paper_two_obstacles (bag on, plots off, SIM_S of sim) three ways, interleaved
REPEATS times:

* ``off``: no ``--foxglove``;
* ``server, no client``: ``--foxglove`` and nobody connected;
* ``client on the layout's channels``: a WebSocket client (stack.foxglove_client) subscribed to
  what config/foxglove_layout.json shows (``foxglove_layout.layout_topics()``), the whole run;
* ``client on every channel``: the same client subscribed to every channel the server advertises.

The client runs in a process of its own, as a viewer would (in this process it shared the
GIL and its CPU was counted as the run's). Per run: the loop's wall seconds per sim second
(1 / the summary's realtime factor, start-up left out) and the run process's CPU seconds per
sim second; the ratios to ``off`` within each repeat, and their median (the machine's speed
drifted by 25 % between repeats here, more than the differences measured). Writes benchmarks/results/foxglove.json:

    .venv/bin/python benchmarks/bench_foxglove.py
"""

from __future__ import annotations

import multiprocessing
import os
import resource
import socket
import statistics
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from legged_density_planner.stack.bringup import RunOptions, run_scenario  # noqa: E402
from legged_density_planner.stack import foxglove_layout  # noqa: E402
from legged_density_planner.stack.foxglove_client import FoxgloveClient  # noqa: E402

SCENARIO = "paper_two_obstacles"
SIM_S = 8.0
REPEATS = 3
VARIANTS = ("off", "server, no client", "client on the layout's channels", "client on every channel")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def watch(port: int, wanted, stop, results) -> None:
    """The client process: watch until ``stop`` is set, then report what it received."""
    client = FoxgloveClient(port, wanted)
    stop.wait()
    client.stop()
    results.put({"messages_received": sum(len(v) for v in client.messages.values()),
                 "bytes_received": sum(len(m) for v in client.messages.values() for _, m in v),
                 "channels_subscribed": len(client.messages), "client_error": client.error})


def one_run(variant: str, out: Path) -> dict:
    port = free_port()
    client = None
    if variant in VARIANTS[2:]:
        wanted = sorted(foxglove_layout.layout_topics()) if variant == VARIANTS[2] else None
        ctx = multiprocessing.get_context("spawn")
        stop, results = ctx.Event(), ctx.Queue()
        client = ctx.Process(target=watch, args=(port, wanted, stop, results))
        client.start()
    cpu0 = cpu_s()
    try:
        summary = run_scenario(RunOptions(scenario=SCENARIO, out=out, quiet=True, plots=False, max_sim_time=SIM_S,
                                          foxglove=None if variant == VARIANTS[0] else f"127.0.0.1:{port}"))
    finally:
        cpu = cpu_s() - cpu0
        if client is not None:
            stop.set()
    row = {"wall_s_per_sim_s": 1.0 / summary["realtime_factor"], "cpu_s_per_sim_s": cpu / summary["sim_time_s"],
           "sim_time_s": summary["sim_time_s"], "fell": summary["fell"]}
    if client is not None:
        row.update(results.get(timeout=60))
        client.join(timeout=30)
    if summary.get("foxglove"):
        row["forwarded"] = summary["foxglove"].get("forwarded")
    return row


def main() -> int:
    runs = {v: [] for v in VARIANTS}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(REPEATS):
            for i, variant in enumerate(VARIANTS):
                runs[variant].append(one_run(variant, Path(tmp) / f"{k}_{i}"))
                print(f"  repeat {k + 1}, {variant}: {runs[variant][-1]}", flush=True)
    keys = ("wall_s_per_sim_s", "cpu_s_per_sim_s")
    med = {v: {key: statistics.median(r[key] for r in rows) for key in keys} for v, rows in runs.items()}
    ratios = {v: {key: statistics.median(r[key] / off[key] for r, off in zip(rows, runs[VARIANTS[0]])) for key in keys}
              for v, rows in runs.items()}
    rows = [(v, med[v]["wall_s_per_sim_s"], ratios[v]["wall_s_per_sim_s"], med[v]["cpu_s_per_sim_s"],
             ratios[v]["cpu_s_per_sim_s"]) for v in VARIANTS]
    table = print_table(["variant", "wall s / sim s", "wall ratio", "CPU s / sim s", "CPU ratio"], rows,
                        title=f"Foxglove live cost: {SCENARIO}, lockstep, {SIM_S:g} s of sim, median of {REPEATS}")
    write_json(RESULTS_DIR / "foxglove.json", {
        "machine": machine_info(), "scenario": SCENARIO, "sim_s": SIM_S, "repeats": REPEATS,
        "median": med, "ratios_to_off_median_of_repeats": ratios,
        "runs": runs, "table": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
