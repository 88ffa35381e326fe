"""mikes: onboard software of the Mikeš delivery robot (FMFI UK, pavilion I)."""

import os as _os

# One OpenBLAS thread (before numpy is imported anywhere): the daemon's matrix products are
# tiny, and each extra thread keeps ~17 MB of buffers resident (see mikes.memory).
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
    _os.environ.setdefault(_name, "1")

__version__ = "0.1.0"
