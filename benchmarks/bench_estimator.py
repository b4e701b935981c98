"""State estimator update time per control tick, against the whole-body QP's on the same ticks.

The Go1 trots at 0.5 m/s with a turn (the MPC and the QP on the simulator's truth, core
loop, no ROS); every tick the estimator (linear Kalman filter and leg kinematics) is fed
the bridge's sensor readings with their default noise, beside the QP. Times both and
reports their ratio (one run, one machine), and the estimate's errors on that trot.

    .venv/bin/python benchmarks/bench_estimator.py [--seconds 6]
Writes benchmarks/results/estimator.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _common import RESULTS_DIR, machine_info, print_table, write_json  # noqa: E402
from bench_nmpc import stats, step_with, trot_reference  # noqa: E402
from centroidal_nmpc.controller import LocomotionController  # noqa: E402
from centroidal_nmpc.reference import TwistIntegrator  # noqa: E402
from mujoco_bridge.loop import planned_stance, robot_state  # noqa: E402
from mujoco_bridge.sensors import SensorNoise  # noqa: E402
from mujoco_bridge.sim import DriverSettings, Go1Sim  # noqa: E402
from state_estimator.estimator import StateEstimator  # noqa: E402
from wbc_qp.wbc import WholeBodyQP  # noqa: E402

BRIDGE_NOISE = SensorNoise(gyro_noise_density=2.4e-4, accel_noise_density=1.7e-3, gyro_bias=[0.001, -0.001, 0.0005],
                           accel_bias=[0.02, -0.02, 0.01], orientation_noise=0.001)   # the bridge's defaults


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args(argv)
    info = machine_info(openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS"))
    sim = Go1Sim(settings=DriverSettings(kp=0.0, kd=5.0), sensor_noise=BRIDGE_NOISE)
    ctl, qp, teleop, est = LocomotionController(), WholeBodyQP(), TwistIntegrator(), StateEstimator()
    every = int(round(ctl.settings.mpc.dt / sim.settings.control_dt))
    times = {"estimator": [], "wbc_qp": []}
    errors = []
    st, k, out = sim.state(), 0, None
    while sim.time < args.seconds:
        state = robot_state(st)
        if k % every == 0:
            out = ctl.update(state, trot_reference(ctl, teleop, state, 0.5, turn_after=4.0))
        t0 = time.perf_counter()
        estimate = est.update(st.sensors, planned_stance(out, state.t))
        t1 = time.perf_counter()
        result = qp.solve(state, out)
        t2 = time.perf_counter()
        if state.t >= 1.0:
            times["estimator"].append((t1 - t0) * 1e3)
            times["wbc_qp"].append((t2 - t1) * 1e3)
            errors.append(np.concatenate([estimate.state.base_pos - state.base_pos,
                                          estimate.state.base_lin_vel - state.base_lin_vel]))
        cmd = result.command
        st = step_with(sim, cmd)
        k += 1
        if st is None:
            return 1
    s = {name: stats(v) for name, v in times.items()}
    print_table(["per control tick (ms)", "median", "p95", "max"],
                [[name, s[name]["median"], s[name]["p95"], s[name]["max"]] for name in times],
                title=f"state estimator beside the whole-body QP, trot 0.5 m/s + turn, {info['nproc']} cores")
    ratio = s["estimator"]["median"] / s["wbc_qp"]["median"]
    e = np.array(errors)
    accuracy = {"final_horizontal_position_error_m": float(np.hypot(*e[-1, :2])),
                "velocity_error_rms_m_s": float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))),
                "height_error_rms_m": float(np.sqrt(np.mean(e[:, 2] ** 2)))}
    print(f"\nestimator / WBC QP median: {ratio:.2f}; estimate on this trot: {accuracy}")
    result = {"benchmark": "estimator", **info, "seconds": args.seconds,
              "update_ms": {n: {q: s[n][q] for q in ("median", "p95", "max")} for n in times},
              "estimator_over_wbc_median": ratio, "ticks": len(times["estimator"]), "accuracy": accuracy}
    print(f"wrote {write_json(RESULTS_DIR / 'estimator.json', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
