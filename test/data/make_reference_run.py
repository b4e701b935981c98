"""Re-record test/data/reference_run (``make reference-bag``): the stack in lockstep on
reference_scenario.yaml for its 5 s, the state published every control tick (the WBC's
inputs and command of every tick), cut down to the topics the regression tests need and
compressed (zstd MCAP)."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

from legged_density_planner.ros import topics
from legged_density_planner.stack import bag
from legged_density_planner.stack.bringup import RunOptions, run_scenario

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "reference_scenario.yaml"
BAG = HERE / "reference_run"
SUMMARY = HERE / "reference_run_summary.json"
TOPICS = (topics.CLOCK, topics.ODOM, topics.JOINT_STATES, topics.FOOT_CONTACTS, topics.GOAL_POSE, topics.PLAN,
          topics.BODY_REFERENCE, topics.GAIT_COMMAND, topics.MPC_SOLUTION, topics.JOINT_COMMAND, topics.JOINT_GAINS,
          topics.PLANNER_MARKERS, topics.OBSTACLE_MARKERS, topics.BRIDGE_STATUS, topics.PLANNER_STATUS,
          topics.BODY_PLANNER_STATUS, topics.MPC_STATUS, topics.WBC_STATUS)


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        options = RunOptions(scenario=str(SCENARIO), out=Path(tmp) / "run", quiet=True,
                             extra_parameters={"bridge": {"publish_rate": 500.0}})
        summary = run_scenario(options)
        if BAG.exists():
            shutil.rmtree(BAG)
        counts = bag.copy_bag(Path(tmp) / "run" / "bag", BAG, TOPICS)
    keep = ("scenario", "stop_reason", "final_distance_m", "min_clearance_m", "obstacle_contacts", "fell",
            "sim_time_s", "tracking_rms_m", "layout")
    SUMMARY.write_text(json.dumps({k: summary[k] for k in keep}, indent=2) + "\n")
    size = sum(f.stat().st_size for f in BAG.iterdir())
    print(f"{BAG}: {size / 1e6:.2f} MB, {sum(counts.values())} messages, {summary['sim_time_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
