"""obstacle_mapper: circular obstacles from the trunk lidar's scans and the estimated pose (issue 24)."""

import os

# Small matrices at a high rate: OpenBLAS's threads cost more than they bring
# (README, "Single-threaded BLAS"). Effective only if numpy is not imported yet.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
