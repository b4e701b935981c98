"""body_planner: lifts the density planner's 2D path to the timed base reference of the NMPC."""

import os

# The stack multiplies small matrices (12 to 300 rows) at a high rate: OpenBLAS's
# threads cost far more than they bring (benchmarks/bench_nmpc.py: QP build 0.7 ms
# single-threaded against 36 ms with two threads on a loaded 2-core machine).
# Effective only if numpy is not imported yet; the Makefile and tests set it too.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
