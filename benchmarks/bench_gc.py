"""What a full garbage collection costs a built control-loop process, before and after
``spin.settle_heap`` (``gc.freeze``), and how often the collector runs in a walk.

1. The control loop's process as ``control_loop_node`` builds it (bridge, WBC and estimator
   nodes, realtime, the NMPC over topics): the objects the collector tracks, and a full
   collection (``gc.collect()``, generation 2, holding the GIL) timed five times, then the
   same after ``settle_heap``.
2. The collections (per generation: count, total and longest ms) while the composed loop,
   the NMPC inline, walks lockstep for ``--seconds`` of sim time after ``settle_heap``.

    .venv/bin/python benchmarks/bench_gc.py [--seconds 5]
Writes benchmarks/results/gc.json.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from legged_density_planner.ros.spin import settle_heap  # noqa: E402
from legged_density_planner.stack.control_loop import compose  # noqa: E402


def _full_collections(repeats: int = 5) -> list[float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        gc.collect()
        times.append((time.perf_counter() - t0) * 1e3)
    return times


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="sim seconds of the lockstep walk")
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))

    context = Context()
    rclpy.init(context=context)
    loop = compose({"bridge": {"mode": "realtime"}}, "topic", context=context)
    tracked = len(gc.get_objects())
    before = _full_collections()
    settle_heap()
    frozen = gc.get_freeze_count()
    after = _full_collections()
    loop.close()
    for node in loop.nodes:
        node.destroy_node()
    gc.unfreeze()

    walk = compose({"bridge": {"mode": "lockstep", "scenario": "paper_two_obstacles"}}, "inline", context=context)
    walk.start()
    settle_heap()
    records, started = [], {}

    def callback(phase, details):
        if phase == "start":
            started["t"] = time.perf_counter()
        else:
            records.append((details["generation"], (time.perf_counter() - started["t"]) * 1e3))

    gc.callbacks.append(callback)
    try:
        while walk.bridge.sim.time < args.seconds and not walk.bridge.sim.fallen:
            walk.step()
    finally:
        gc.callbacks.remove(callback)
        walk.close()
        for node in walk.nodes:
            node.destroy_node()
        gc.unfreeze()
        rclpy.shutdown(context=context)
    by_generation = {g: {"count": sum(1 for k, _ in records if k == g),
                         "total_ms": round(sum(ms for k, ms in records if k == g), 3),
                         "max_ms": round(max((ms for k, ms in records if k == g), default=0.0), 3)}
                     for g in (0, 1, 2)}

    print_table(["full collection of the built control-loop process", "tracked objects", "median ms", "max ms"],
                [["as built", tracked, statistics.median(before), max(before)],
                 [f"after settle_heap ({frozen} objects frozen)", tracked - frozen, statistics.median(after),
                  max(after)]])
    print_table([f"collections in {walk.bridge.sim.time:.2f} s of lockstep walk", "count", "total ms", "max ms"],
                [[f"generation {g}", v["count"], v["total_ms"], v["max_ms"]] for g, v in by_generation.items()])
    result = {"benchmark": "gc", **info, "tracked_objects": tracked, "frozen_objects": frozen,
              "full_collection_ms": {"as_built": before, "after_settle_heap": after},
              "walk_sim_s": round(walk.bridge.sim.time, 3), "walk_collections": by_generation,
              "fell": bool(walk.bridge.sim.fallen)}
    print(f"wrote {write_json(RESULTS_DIR / 'gc.json', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
