"""The RSU daemon and the `apg` command: everything with I/O."""

import os

# One BLAS thread unless the operator says otherwise.  The RSU's matrices are small (at
# most 256 x 256, at 32 vehicles), where OpenBLAS's threads cost more than they give: a
# 256 x 256 Cholesky took 0.29 ms on one thread and 0.72 ms on two with the other core
# busy, as it is beside the service's I/O or the demo's fleet.  It takes effect only if
# numpy is not imported yet, as it is not when the `apg` command starts.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__all__: list[str] = []
