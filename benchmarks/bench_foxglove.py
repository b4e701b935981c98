#!/usr/bin/env python3
"""What watching a run live in Foxglove costs the loop, in one run of this script: the same
lockstep run of paper_two_obstacles (bag on, plots off, SIM_S of sim) three ways, interleaved
REPEATS times:

* ``off``: no ``--foxglove``;
* ``server, no client``: ``--foxglove`` and nobody connected;
* ``client on the layout's channels``: a WebSocket client (stack.foxglove_client) subscribed to
  what config/foxglove_layout.json shows (``foxglove_layout.layout_topics()``), the whole run;
* ``client on every channel``: the same client subscribed to every channel the server advertises.

Per run: the loop's wall seconds per sim second (1 / the summary's realtime factor, start-up
left out) and the process's CPU seconds per sim second; the ratios to ``off`` (median over
the repeats). Writes benchmarks/results/foxglove.json:

    .venv/bin/python benchmarks/bench_foxglove.py
"""

from __future__ import annotations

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


def one_run(variant: str, out: Path) -> dict:
    port = free_port()
    client = (FoxgloveClient(port, sorted(foxglove_layout.layout_topics())) if variant == VARIANTS[2]
              else FoxgloveClient(port) if variant == VARIANTS[3] else None)
    cpu0 = cpu_s()
    try:
        summary = run_scenario(RunOptions(scenario=SCENARIO, out=out, quiet=True, plots=False, max_sim_time=SIM_S,
                                          foxglove=None if variant == VARIANTS[0] else f"127.0.0.1:{port}"))
    finally:
        if client is not None:
            client.stop()
    cpu = cpu_s() - cpu0
    row = {"wall_s_per_sim_s": 1.0 / summary["realtime_factor"], "cpu_s_per_sim_s": cpu / summary["sim_time_s"],
           "sim_time_s": summary["sim_time_s"], "fell": summary["fell"]}
    if client is not None:
        row["messages_received"] = sum(len(v) for v in client.messages.values())
        row["bytes_received"] = sum(len(m) for v in client.messages.values() for _, m in v)
        row["channels_subscribed"] = len(client.messages)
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
    med = {v: {key: statistics.median(r[key] for r in rows) for key in ("wall_s_per_sim_s", "cpu_s_per_sim_s")}
           for v, rows in runs.items()}
    base = med[VARIANTS[0]]
    rows = [(v, m["wall_s_per_sim_s"], m["wall_s_per_sim_s"] / base["wall_s_per_sim_s"], m["cpu_s_per_sim_s"],
             m["cpu_s_per_sim_s"] / base["cpu_s_per_sim_s"]) for v, m in med.items()]
    table = print_table(["variant", "wall s / sim s", "wall ratio", "CPU s / sim s", "CPU ratio"], rows,
                        title=f"Foxglove live cost: {SCENARIO}, lockstep, {SIM_S:g} s of sim, median of {REPEATS}")
    write_json(RESULTS_DIR / "foxglove.json", {
        "machine": machine_info(), "scenario": SCENARIO, "sim_s": SIM_S, "repeats": REPEATS,
        "median": med, "ratios_to_off": {v: {k: med[v][k] / base[k] for k in base} for v in VARIANTS},
        "runs": runs, "table": table})
    return 0


if __name__ == "__main__":
    sys.exit(main())
