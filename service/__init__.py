"""The RSU daemon: vehicle states in over Zenoh, Redis or HTTP, a plan every tick,
advisories out (DESIGN.md section 1 lists its modules)."""

import os

# One BLAS thread unless the operator says otherwise: on the RSU's small matrices
# OpenBLAS's threads cost more than they give (docs/performance.md).  It takes effect
# only if numpy is not imported yet, as it is not when the `apg` command starts.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__: list[str] = []
