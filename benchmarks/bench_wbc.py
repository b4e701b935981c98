"""Whole-body QP update time while the Go1 trots at 0.5 m/s with a turn (core loop, no ROS).

Times every control tick's leg command: the QP split into Pinocchio terms, QP build
and ProxSuite solve; and, on the same states, the baseline J^T f mapping.

    .venv/bin/python benchmarks/bench_wbc.py [--seconds 6]
Writes benchmarks/results/wbc.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))


from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from bench_nmpc import stats, step_with, trot_reference  # noqa: E402
from centroidal_nmpc.controller import LocomotionController  # noqa: E402
from centroidal_nmpc.reference import TwistIntegrator  # noqa: E402
from legged_density_planner.common.kinematics import RobotState  # noqa: E402
from mujoco_bridge.sim import DriverSettings, Go1Sim  # noqa: E402
from wbc_qp.baseline import BaselineController  # noqa: E402
from wbc_qp.wbc import WholeBodyQP  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    sim = Go1Sim(settings=DriverSettings(kp=0.0, kd=5.0))
    ctl = LocomotionController()
    qp = WholeBodyQP()
    baseline = BaselineController()
    teleop = TwistIntegrator()
    every = int(round(ctl.settings.mpc.dt / sim.settings.control_dt))
    rows = {"total": [], "pinocchio": [], "build": [], "solve": [], "baseline": []}
    st, k, out, failures = sim.state(), 0, None, 0
    while sim.time < args.seconds:
        state = RobotState(st.time, st.base_pos, st.base_quat, st.base_lin_vel, st.base_ang_vel, st.q, st.dq,
                           st.foot_contact)
        if k % every == 0:
            out = ctl.update(state, trot_reference(ctl, teleop, state, 0.5, turn_after=4.0))
        t0 = time.perf_counter()
        result = qp.solve(state, out)
        t1 = time.perf_counter()
        baseline.command(state, out)
        t2 = time.perf_counter()
        if state.t >= 1.5:
            rows["total"].append((t1 - t0) * 1e3)
            for key in ("pinocchio", "build", "solve"):
                rows[key].append(result.timings_ms[key])
            rows["baseline"].append((t2 - t1) * 1e3)
        if not result.ok:
            failures += 1
        cmd = result.command if result.ok else baseline.command(state, out)
        st = step_with(sim, cmd)
        k += 1
        if st is None:
            return 1
    table = [[name, *(stats(rows[name])[q] for q in ("median", "p95", "max"))]
             for name in ("total", "pinocchio", "build", "solve", "baseline")]
    print_table(["WBC per tick (ms), trot 0.5 m/s + turn", "median", "p95", "max"], table,
                title=f"whole-body QP (ProxSuite dense, warm-started per contact set), {info['nproc']} cores")
    total = stats(rows["total"])
    print(f"\nQP failures {failures}; clipped physics steps {sim.counters['clipped_steps']}; "
          f"QP / baseline median {total['median'] / stats(rows['baseline'])['median']:.1f}")
    out_json = {"benchmark": "wbc", **info,
                "update_ms": {k: total[k] for k in ("median", "p95", "max")},
                "split_ms": {k: stats(rows[k]) for k in ("pinocchio", "build", "solve")},
                "baseline_ms": stats(rows["baseline"]), "qp_failures": failures,
                "clipped_steps": sim.counters["clipped_steps"], "ticks": len(rows["total"])}
    print(f"wrote {write_json(RESULTS_DIR / 'wbc.json', out_json)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
