"""Run one node module under cProfile with a CPU-time clock; write the stats at exit.

    python -m legged_density_planner.stack.profile OUT.prof MODULE [node args...]

The bringup uses it for every node process when LEGGED_NAV_PROFILE_DIR is set (README
"Kernels", profiling a run): CPU time, not wall time, so time spent waiting for DDS or
descheduled on a busy machine does not count.

Each thread has its own profile on its own CPU clock (``time.thread_time``): the main
thread's in OUT.prof, every other thread's in OUT-<thread name>.prof. With the process's
clock, a main thread that waits in the executor while the realtime control loop runs in
its own thread was charged that loop's CPU inside ``rclpy wait``.
"""

import cProfile
import runpy
import sys
import threading
import time
from pathlib import Path

_THREAD_RUN = threading.Thread.run


def thread_profile_path(out: str, thread_name: str) -> str:
    """Where a thread's profile goes: OUT-<thread name>.prof beside OUT.prof."""
    path = Path(out)
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in thread_name)
    return str(path.with_name(f"{path.stem}-{safe}{path.suffix}"))


def _profiled_run(out: str):
    def run(self):
        profile = cProfile.Profile(time.thread_time)
        profile.enable()
        try:
            _THREAD_RUN(self)
        finally:
            profile.disable()
            profile.dump_stats(thread_profile_path(out, self.name))
    return run


def main() -> None:
    out, module = sys.argv[1], sys.argv[2]
    sys.argv = [module] + sys.argv[3:]
    threading.Thread.run = _profiled_run(out)
    profile = cProfile.Profile(time.thread_time)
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
