"""Locomotion at speed (core loop, no ROS): tracking at 0.25-1.0 m/s on a line and a 1 m circle,
and the NMPC's update time over the 0.51 s and the 1 s horizon.

The loop is the stack's mathematics without its messaging: Go1Sim (MuJoCo, the driver's PD law
in its actuators) + LocomotionController (the NMPC) + WholeBodyQP (the WBC), on the true state,
the NMPC updated every node (dt) unless said. The command is a teleoperation twist (vx, and wz = vx / radius
on the circle), followed at the NMPC runner's cmd_accel and cmd_yaw_accel (TwistIntegrator);
trot from 0.3 s, the command from 0.8 s, judged over ``--steady`` s from 3.5 s (full speed).

Per case: fell (and when), the mean speed over the judged part, the RMS and max of the base
against the *ideal* reference (the same smoothed twist integrated from the start pose with no
lead bound: along-track lag counts) and the cross-track RMS (distance to the line y = 0, or to
the circle the ideal reference draws) and the mean along-track lag (> 0: behind).

Horizons: the 1 m/s line with the NMPC at 100 Hz (update_period 0.01 s) over 17 x 0.03 s (0.51 s),
34 x 0.03 s and 25 x 0.04 s (1 s); the update time (median, p99), its CPU per sim second (median x
100) and the tracking.

    .venv/bin/python benchmarks/bench_speed.py [--steady 6]
Writes benchmarks/results/speed.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from centroidal_nmpc.controller import LocomotionController, LocomotionSettings  # noqa: E402
from centroidal_nmpc.reference import TwistIntegrator  # noqa: E402
from centroidal_nmpc.runner import RunnerSettings  # noqa: E402
from legged_density_planner.common.kinematics import RobotState  # noqa: E402
from mujoco_bridge.sim import DriverSettings, Go1Sim, JointCommand  # noqa: E402
from wbc_qp.wbc import WholeBodyQP  # noqa: E402

SPEEDS = (0.25, 0.5, 0.75, 1.0)
CIRCLE_RADIUS = 1.0
T_TROT, T_COMMAND, T_JUDGE = 0.3, 0.8, 3.5
HORIZONS = ((17, 0.03), (34, 0.03), (25, 0.04))
HORIZON_SPEED, HORIZON_PERIOD = 1.0, 0.01       # the horizons compared at 1 m/s with 100 updates per second


def walk(speed: float, radius: float | None, steady: float, nodes: int = 17, dt: float = 0.03,
         update_period: float = 0.0) -> dict:
    """One closed-loop case; its tracking numbers and NMPC update times (an update every
    ``update_period`` s, 0: every node)."""
    settings = LocomotionSettings()
    settings = dataclasses.replace(settings, mpc=dataclasses.replace(settings.mpc, nodes=nodes, dt=dt,
                                                                     update_period=update_period))
    limits = RunnerSettings()
    sim = Go1Sim(settings=DriverSettings(kp=0.0, kd=5.0))
    ctl, qp = LocomotionController(settings), WholeBodyQP()
    teleop = TwistIntegrator(max_accel=limits.cmd_accel, max_yaw_accel=limits.cmd_yaw_accel)
    ideal = TwistIntegrator(max_lead=math.inf, max_yaw_lead=math.inf, max_accel=limits.cmd_accel,
                            max_yaw_accel=limits.cmd_yaw_accel)
    wz = 0.0 if radius is None else speed / radius
    every = int(round(settings.mpc.period / sim.settings.control_dt))
    # the command starts at an update's tick, so the ideal reference and the NMPC's see it at once
    k_command = int(math.ceil(T_COMMAND / sim.settings.control_dt / every)) * every
    st, k, out = sim.state(), 0, None
    update_ms, log = [], []        # log: (t, x, y, ideal x, ideal y)
    fell_at = None
    while sim.time < T_JUDGE + steady:
        state = RobotState(st.time, st.base_pos, st.base_quat, st.base_lin_vel, st.base_ang_vel, st.q, st.dq,
                           st.foot_contact)
        command = ((speed, 0.0), wz) if k >= k_command else ((0.0, 0.0), 0.0)
        ref_ideal = ideal.reference(state.t, state.base_pos[:2] if ideal.pose is None else (0.0, 0.0),
                                    state.yaw, *command, ctl.base_height, dt, dt)
        if k % every == 0:
            if state.t >= T_TROT and ctl.gait != "trot":
                ctl.request_gait("trot", state.t)
            ref = teleop.reference(state.t, state.base_pos[:2], state.yaw, *command, ctl.base_height,
                                   settings.mpc.horizon + 2 * dt, dt)
            t0 = time.perf_counter()
            out = ctl.update(state, ref)
            if state.t >= 2.0:
                update_ms.append((time.perf_counter() - t0) * 1e3)
        log.append((state.t, *state.base_pos[:2], *ref_ideal.pos[0, :2]))
        result = qp.solve(state, out)
        if not result.ok:
            raise RuntimeError(f"the WBC failed at t = {state.t:.3f} s")
        cmd = result.command
        sim.set_gains(cmd.kp, cmd.kd)
        sim.set_command(JointCommand(cmd.q, cmd.qd, cmd.tau, sim.time))
        st = sim.step_control()
        k += 1
        if st.fallen:
            fell_at = st.time
            break
    a = np.array(log)
    row = {"speed_m_s": speed, "path": "line" if radius is None else f"circle r={radius:g} m", "nodes": nodes,
           "dt": dt, "update_hz": 1.0 / settings.mpc.period, "fell": fell_at is not None, "fell_at_s": fell_at,
           "update_ms": {"median": float(np.median(update_ms)), "p99": float(np.percentile(update_ms, 99)),
                         "n": len(update_ms)} if update_ms else None,
           "mpc_failures": ctl.mpc.failures_total, "clipped_steps": sim.counters["clipped_steps"]}
    judged = a[a[:, 0] >= T_JUDGE]
    if fell_at is None and len(judged) > 1:
        err = np.hypot(judged[:, 1] - judged[:, 3], judged[:, 2] - judged[:, 4])
        step = np.hypot(np.diff(judged[:, 1]), np.diff(judged[:, 2]))
        if radius is None:
            cross = judged[:, 2] - judged[:, 4]
        else:       # the ideal reference's circle: its centre from its own samples
            x, y = judged[:, 3], judged[:, 4]
            cx, cy, c = np.linalg.lstsq(np.column_stack([2 * x, 2 * y, np.ones_like(x)]), x ** 2 + y ** 2,
                                        rcond=None)[0]
            cross = np.hypot(judged[:, 1] - cx, judged[:, 2] - cy) - math.sqrt(c + cx ** 2 + cy ** 2)
        heading = np.gradient(judged[:, 3:5], axis=0)
        heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-12)
        lag = np.sum((judged[:, 3:5] - judged[:, 1:3]) * heading, axis=1)     # > 0: behind the reference
        row.update(mean_speed_m_s=float(step.sum() / (judged[-1, 0] - judged[0, 0])),
                   tracking_rms_m=float(np.sqrt(np.mean(err ** 2))), tracking_max_m=float(err.max()),
                   cross_track_rms_m=float(np.sqrt(np.mean(cross ** 2))), lag_mean_m=float(lag.mean()))
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steady", type=float, default=6.0, help="sim seconds judged at full speed per case")
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    cases = [walk(v, r, args.steady) for r in (None, CIRCLE_RADIUS) for v in SPEEDS]
    horizons = [walk(HORIZON_SPEED, None, args.steady, nodes, dt, HORIZON_PERIOD) for nodes, dt in HORIZONS]

    def fmt(row, key, scale=1.0):
        return "-" if key not in row else row[key] * scale
    table = [[f"{r['path']}, {r['speed_m_s']:g} m/s", f"fell at {r['fell_at_s']:.2f} s" if r["fell"] else "no",
              fmt(r, "mean_speed_m_s"), fmt(r, "tracking_rms_m", 100), fmt(r, "tracking_max_m", 100),
              fmt(r, "cross_track_rms_m", 100), fmt(r, "lag_mean_m", 100)] for r in cases]
    print_table(["case", "fell", "mean speed m/s", "RMS cm", "max cm", "cross-track RMS cm", "lag cm"], table,
                title="tracking against the ideal reference (17 nodes x 0.03 s), core loop on the true state")
    htable = [[f"{h['nodes']} x {h['dt']:g} s = {h['nodes'] * h['dt']:.2f} s",
               f"fell at {h['fell_at_s']:.2f} s" if h["fell"] else "no", h["update_ms"]["median"],
               h["update_ms"]["p99"], h["update_ms"]["median"] * h["update_hz"] / 1e3, h["mpc_failures"],
               fmt(h, "tracking_rms_m", 100)] for h in horizons]
    print_table(["horizon", "fell", "update median ms", "p99 ms", "CPU s per sim s (median x rate)", "failed updates",
                 "RMS cm"], htable,
                title=f"NMPC horizons, {HORIZON_SPEED:g} m/s line, {1 / HORIZON_PERIOD:g} updates per second")
    out = {"benchmark": "speed", **info, "steady_s": args.steady, "cases": cases, "horizons": horizons}
    print(f"wrote {write_json(RESULTS_DIR / 'speed.json', out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
