"""Run one node module under cProfile with a CPU-time clock; write the stats at exit.

    python -m legged_density_planner.stack.profile OUT.prof MODULE [node args...]

The bringup uses it for every node process when LEGGED_NAV_PROFILE_DIR is set (README
"Kernels", profiling a run): CPU time, not wall time, so time spent waiting for DDS or
descheduled on a busy machine does not count.
"""

import cProfile
import runpy
import sys
import time


def main() -> None:
    out, module = sys.argv[1], sys.argv[2]
    sys.argv = [module] + sys.argv[3:]
    profile = cProfile.Profile(time.process_time)
    profile.enable()
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit:
        pass
    finally:
        profile.disable()
        profile.dump_stats(out)


if __name__ == "__main__":
    main()
