"""NMPC update time while the Go1 trots at 0.5 m/s in MuJoCo (core loop, no ROS).

Runs the closed loop (Go1Sim + LocomotionController + baseline leg controller)
and times every MPC update, split into: problem (gait, FSM, footholds, swing,
reference), model (nonlinear rollout + analytic linearisation), build (condensing
and QP matrices), solve (ProxSuite). Both QP forms are measured in the same run:
condensed dense (the default) and sparse with the states kept as variables.

    .venv/bin/python benchmarks/bench_nmpc.py [--seconds 6]
Writes benchmarks/results/nmpc.json.
"""

from __future__ import annotations

import argparse
import dataclasses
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
from legged_density_planner.common.kinematics import RobotState  # noqa: E402
from mujoco_bridge.sim import DriverSettings, Go1Sim, JointCommand  # noqa: E402
from wbc_qp.baseline import BaselineController  # noqa: E402


def stats(values) -> dict:
    a = np.asarray(values, float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max()),
            "mean": float(a.mean()), "n": int(a.size)}


def trot_reference(ctl, teleop, state, speed: float = 0.5, turn_after: float | None = None, wz: float = 0.4):
    """The benchmarks' teleoperated trot: stand, trot from 0.3 s, walk at ``speed`` from 0.8 s
    (turning at ``wz`` after ``turn_after``); the MPC reference of this update."""
    if state.t >= 0.3 and ctl.gait != "trot":
        ctl.request_gait("trot", state.t)
    v = (speed, 0.0) if state.t >= 0.8 else (0.0, 0.0)
    w = wz if state.t >= 0.8 and turn_after is not None and state.t > turn_after else 0.0
    return teleop.reference(state.t, state.base_pos[:2], state.yaw, v, w, ctl.base_height,
                            ctl.settings.mpc.horizon + 0.1, ctl.settings.mpc.dt)


def step_with(sim, cmd):
    """Write a leg command (and its gains) to the driver and step one control tick; the new
    state, or None (with a line on stderr) when the robot fell."""
    sim.set_gains(cmd.kp, cmd.kd)
    sim.set_command(JointCommand(cmd.q, cmd.qd, cmd.tau, sim.time))
    st = sim.step_control()
    if st.fallen:
        print(f"the robot fell at t = {st.time:.2f} s", file=sys.stderr)
        return None
    return st


def trot(qp_form: str, seconds: float, speed: float = 0.5) -> dict:
    settings = LocomotionSettings()
    settings = dataclasses.replace(settings, mpc=dataclasses.replace(settings.mpc, qp_form=qp_form))
    sim = Go1Sim(settings=DriverSettings(kp=0.0, kd=1.0))
    ctl = LocomotionController(settings)
    wbc = BaselineController()
    teleop = TwistIntegrator()
    every = int(round(settings.mpc.dt / sim.settings.control_dt))
    rows = {"total": [], "problem": [], "model": [], "build": [], "solve": []}
    wbc_ms, st, k, x_start = [], sim.state(), 0, None
    out = None
    while sim.time < seconds:
        state = RobotState(st.time, st.base_pos, st.base_quat, st.base_lin_vel, st.base_ang_vel, st.q, st.dq,
                           st.foot_contact)
        if k % every == 0:
            ref = trot_reference(ctl, teleop, state, speed)
            t0 = time.perf_counter()
            out = ctl.update(state, ref)
            total = (time.perf_counter() - t0) * 1e3
            if state.t >= 2.0:            # steady trot at speed
                if x_start is None:
                    x_start = (state.t, state.base_pos[0])
                rows["total"].append(total)
                for key in ("model", "build", "solve"):
                    rows[key].append(out.timings_ms[key])
                rows["problem"].append(total - sum(out.timings_ms.values()))
        t0 = time.perf_counter()
        cmd = wbc.command(state, out)
        wbc_ms.append((time.perf_counter() - t0) * 1e3)
        sim.set_gains(cmd.kp, cmd.kd)
        sim.set_command(JointCommand(cmd.q, cmd.qd, cmd.tau, sim.time))
        st = sim.step_control()
        k += 1
        if st.fallen:
            raise RuntimeError(f"{qp_form}: the robot fell at t = {st.time:.2f} s")
    speed_measured = (st.base_pos[0] - x_start[1]) / (st.time - x_start[0])
    return {"qp_form": qp_form, "update_ms": stats(rows["total"]),
            "split_ms": {key: stats(rows[key]) for key in ("problem", "model", "build", "solve")},
            "baseline_wbc_ms": stats(wbc_ms), "mean_speed_m_s": float(speed_measured),
            "mpc_failures": ctl.mpc.failures_total, "qp_cold_retries": ctl.mpc.ws.cold_retries,
            "nodes": settings.mpc.nodes, "dt": settings.mpc.dt}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="sim seconds per QP form")
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    results = {form: trot(form, args.seconds) for form in ("condensed", "sparse")}
    rows = []
    for form, r in results.items():
        for part in ("total",) + tuple(r["split_ms"]):
            s = r["update_ms"] if part == "total" else r["split_ms"][part]
            rows.append([f"{form}: {part}", s["median"], s["p95"], s["max"]])
    print_table(["NMPC update (ms), trot 0.5 m/s", "median", "p95", "max"], rows,
                title=f"{results['condensed']['nodes']} nodes x {results['condensed']['dt']} s, "
                      f"1 SQP iteration, {info['nproc']} cores")
    c = results["condensed"]
    print(f"\nmean speed {c['mean_speed_m_s']:.3f} m/s (command 0.5); baseline leg controller "
          f"{c['baseline_wbc_ms']['median']:.3f} ms median per tick; sparse / condensed median "
          f"{results['sparse']['update_ms']['median'] / c['update_ms']['median']:.2f}")
    out = {"benchmark": "nmpc", **info, "update_ms": {k: c["update_ms"][k] for k in ("median", "p95", "max")},
           "split_ms": {k: v["median"] for k, v in c["split_ms"].items()}, "condensed": c,
           "sparse": results["sparse"],
           "sparse_over_condensed_median": results["sparse"]["update_ms"]["median"] / c["update_ms"]["median"]}
    path = write_json(RESULTS_DIR / "nmpc.json", out)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
