"""body_planner: lifts the density planner's 2D path to the timed base reference of the NMPC."""

import os

# The stack multiplies small matrices (12 to 300 rows) at a high rate: OpenBLAS's
# threads cost far more than they bring (README, "Single-threaded BLAS").
# Effective only if numpy is not imported yet; the Makefile and tests set it too.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
