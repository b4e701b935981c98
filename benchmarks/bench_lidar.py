#!/usr/bin/env python3
"""What the simulated trunk lidar costs: one scan, and the bridge per simulated second with it on.

Measured, and written to benchmarks/results/lidar.json:

1. ``SimLidar.scan`` (the default Hokuyo UTM-30LX spec: 1081 beams, one ``mj_multiRay``,
   the noise and the REP 117 limits) with the Go1 standing in the paper_two_obstacles world
   and in a world of 20 random cylinders, at 20 base poses in turn: median and p99 of the wall
   time per scan, and the share of it that is the ray cast (``SimLidar.true_ranges``);
2. the bridge node with the stand controller in its control loop (lockstep, one process, the
   paper_two_obstacles world, state on the simulator's truth): process CPU time per simulated
   second with ``lidar`` off and on (40 scans per sim second, each published as a
   sensor_msgs/LaserScan), alternating off/on ``--repeats`` times, medians (the difference is
   within this machine's run-to-run spread, so the bridge's lidar work is also timed inside
   it: its scan, message and publish per sim second).

    .venv/bin/python benchmarks/bench_lidar.py [--scans 3000] [--seconds 4] [--repeats 3]
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")     # this process's nodes only
sys.dont_write_bytecode = True
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402

WORLD_CYLINDERS = 20


def twenty_cylinders(seed: int = 1) -> list[tuple[float, float, float]]:
    """20 cylinders of radius 0.2-0.8 m within 12 m of the origin, clear of a robot there."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < WORLD_CYLINDERS:
        x, y, r = rng.uniform(-12.0, 12.0), rng.uniform(-12.0, 12.0), rng.uniform(0.2, 0.8)
        if math.hypot(x, y) > r + 1.5 and all(math.hypot(x - a, y - b) > r + c + 0.3 for a, b, c in out):
            out.append((x, y, r))
    return out


def poses(count: int, seed: int = 2) -> np.ndarray:
    """(count, 3) x, y, yaw near the origin (within 1 m), where each world leaves room."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-1.0, 1.0, count), rng.uniform(-1.0, 1.0, count),
                            rng.uniform(-math.pi, math.pi, count)])


def quantiles(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max()),
            "count": int(a.size)}


def bench_scan(name: str, obstacles, scans: int) -> dict:
    """Wall time of SimLidar.scan and of its ray cast alone, at 20 poses in turn."""
    from legged_density_planner.common import robot
    from legged_density_planner.common.lidar import LidarSpec
    from mujoco_bridge.lidar import SimLidar
    from mujoco_bridge.sim import Go1Sim

    sim = Go1Sim(obstacles=obstacles)
    lidar = SimLidar(sim.model, LidarSpec(), seed=0)
    height, _ = robot.nominal_stand()
    states = []
    for x, y, yaw in poses(20):
        sim.reset([x, y, height], yaw)
        states.append((sim.data.qpos.copy(), sim.data.qvel.copy()))
    d = sim.data

    def at(k):
        d.qpos[:], d.qvel[:] = states[k % len(states)]

    for k in range(200):            # warm-up
        at(k)
        lidar.scan(d)
    scan_ms, ray_ms, returns = [], [], []
    for k in range(scans):
        at(k)
        t0 = time.perf_counter()
        ranges = lidar.scan(d)
        t1 = time.perf_counter()
        lidar.true_ranges(d)
        t2 = time.perf_counter()
        scan_ms.append((t1 - t0) * 1e3)
        ray_ms.append((t2 - t1) * 1e3)
        returns.append(int(np.isfinite(ranges).sum()))
    return {"world": name, "obstacles": len(obstacles), "beams": lidar.spec.beams, "scan_ms": quantiles(scan_ms),
            "ray_cast_ms": quantiles(ray_ms), "returns_per_scan_median": float(np.median(returns))}


def bridge_run(lidar: bool, seconds: float) -> dict:
    """One lockstep stand of ``seconds`` sim seconds in the bridge's control loop; CPU and wall."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from legged_density_planner.ros.spin import spin_until_idle
    from mujoco_bridge.bridge_node import MujocoBridgeNode
    from mujoco_bridge.stand import StandController

    context = Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        bridge = MujocoBridgeNode(controller=StandController(), context=context, parameter_overrides=[
            Parameter("lidar", value=lidar), Parameter("scenario", value="paper_two_obstacles"),
            Parameter("state_source", value="ground_truth")])
        executor.add_node(bridge)
        tick_s = [0.0]
        lidar_tick = bridge._lidar_tick

        def timed_lidar_tick():       # the bridge's whole lidar work of a tick: scan, message, publish
            t0 = time.perf_counter()
            lidar_tick()
            tick_s[0] += time.perf_counter() - t0

        bridge._lidar_tick = timed_lidar_tick
        while not bridge.started:
            bridge.step_lockstep()
            spin_until_idle(executor)
        t_sim0, cpu0, wall0 = bridge.sim.time, time.process_time(), time.perf_counter()
        tick_s[0], scans0 = 0.0, bridge.scans_published
        while bridge.sim.time < t_sim0 + seconds - 1e-9:
            if not bridge.step_lockstep():
                executor.spin_once(timeout_sec=0.01)
            spin_until_idle(executor)
        cpu, wall, sim_s = time.process_time() - cpu0, time.perf_counter() - wall0, bridge.sim.time - t_sim0
        if bridge.sim.fallen:
            raise RuntimeError("the robot fell during the bridge run")
        out = {"lidar": lidar, "sim_s": sim_s, "cpu_s_per_sim_s": cpu / sim_s, "wall_s_per_sim_s": wall / sim_s,
               "scans": bridge.scans_published - scans0, "lidar_tick_ms_per_sim_s": tick_s[0] * 1e3 / sim_s}
        if lidar:
            out["scan_ms_median_in_bridge"] = bridge.lidar.timer.summary()["median"]
            out["lidar_tick_ms_per_scan"] = tick_s[0] * 1e3 / max(1, out["scans"])
        executor.remove_node(bridge)
        bridge.destroy_node()
        return out
    finally:
        executor.shutdown()
        rclpy.shutdown(context=context)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=3000, help="scans timed per world")
    parser.add_argument("--seconds", type=float, default=4.0, help="sim seconds per bridge run")
    parser.add_argument("--repeats", type=int, default=5, help="bridge runs with the lidar off and on, alternating")
    parser.add_argument("--out", default=str(RESULTS_DIR / "lidar.json"))
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    started = time.perf_counter()

    from legged_density_planner.common import scenario

    paper = scenario.load_scenario("paper_two_obstacles").obstacles
    worlds = [bench_scan("paper_two_obstacles", paper, args.scans),
              bench_scan(f"{WORLD_CYLINDERS} cylinders", twenty_cylinders(), args.scans)]
    print_table(["SimLidar.scan, ms per scan", "median", "p99", "max", "ray cast median", "returns"],
                [[w["world"], w["scan_ms"]["median"], w["scan_ms"]["p99"], w["scan_ms"]["max"],
                  w["ray_cast_ms"]["median"], w["returns_per_scan_median"]] for w in worlds],
                title=f"the simulated lidar ({worlds[0]['beams']} beams, one mj_multiRay), {args.scans} scans, "
                      f"nproc {info['nproc']}, load {info.get('loadavg_1_5_15_at_start')}")

    runs = {False: [], True: []}
    for _ in range(args.repeats):
        for on in (False, True):
            runs[on].append(bridge_run(on, args.seconds))
    bridge = {}
    for on, label in ((False, "off"), (True, "on")):
        bridge[label] = {"cpu_s_per_sim_s": statistics.median(r["cpu_s_per_sim_s"] for r in runs[on]),
                         "wall_s_per_sim_s": statistics.median(r["wall_s_per_sim_s"] for r in runs[on]),
                         "runs": runs[on]}
    extra = bridge["on"]["cpu_s_per_sim_s"] - bridge["off"]["cpu_s_per_sim_s"]
    scans_per_s = statistics.median(r["scans"] / r["sim_s"] for r in runs[True])
    bridge["extra_cpu_ms_per_sim_s"] = extra * 1e3
    bridge["extra_cpu_fraction"] = extra / bridge["off"]["cpu_s_per_sim_s"]
    bridge["extra_cpu_ms_per_scan"] = extra * 1e3 / scans_per_s
    bridge["lidar_work_ms_per_sim_s"] = statistics.median(r["lidar_tick_ms_per_sim_s"] for r in runs[True])
    bridge["lidar_work_ms_per_scan"] = statistics.median(r["lidar_tick_ms_per_scan"] for r in runs[True])
    bridge["off_cpu_s_per_sim_s_min_max"] = [min(r["cpu_s_per_sim_s"] for r in runs[False]),
                                             max(r["cpu_s_per_sim_s"] for r in runs[False])]
    bridge["on_cpu_s_per_sim_s_min_max"] = [min(r["cpu_s_per_sim_s"] for r in runs[True]),
                                            max(r["cpu_s_per_sim_s"] for r in runs[True])]
    print()
    print_table(["bridge + stand controller, lockstep", "CPU s / sim s", "min", "max", "wall s / sim s"],
                [[f"lidar {label}", bridge[label]["cpu_s_per_sim_s"], *bridge[f"{label}_cpu_s_per_sim_s_min_max"],
                  bridge[label]["wall_s_per_sim_s"]] for label in ("off", "on")],
                title=f"the bridge's control loop, paper_two_obstacles, {args.seconds:g} sim s x {args.repeats}, "
                      "medians")
    print(f"lidar on: +{bridge['extra_cpu_ms_per_sim_s']:.1f} ms CPU per sim second "
          f"({100 * bridge['extra_cpu_fraction']:.1f} %), {bridge['extra_cpu_ms_per_scan']:.3f} ms per scan "
          f"published ({scans_per_s:.1f} scans per sim second); timed inside the bridge, its lidar work "
          f"(scan, LaserScan, publish) took {bridge['lidar_work_ms_per_sim_s']:.1f} ms per sim second, "
          f"{bridge['lidar_work_ms_per_scan']:.3f} ms per scan")
    result = {"benchmark": "lidar", **info, "scans_per_world": args.scans, "bridge_seconds": args.seconds,
              "bridge_repeats": args.repeats, "scan": worlds, "bridge": bridge,
              "total_wall_s": time.perf_counter() - started}
    if hasattr(os, "getloadavg"):
        result["loadavg_1_5_15_at_end"] = [round(x, 2) for x in os.getloadavg()]
    print(f"wrote {write_json(args.out, result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
