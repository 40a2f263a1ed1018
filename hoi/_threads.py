"""Thread limits for a 2-core machine, applied before numpy/torch/numba are imported."""

import os

_DEFAULTS = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "2",
    "MPLBACKEND": "Agg",
}


def apply_thread_limits() -> None:
    """Set conservative thread counts unless the user already chose them."""
    for k, v in _DEFAULTS.items():
        os.environ.setdefault(k, v)
