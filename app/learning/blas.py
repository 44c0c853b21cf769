"""One BLAS thread per process for the learning code.

The reward model works on matrices of a few hundred rows. On these 2-core machines a
threaded OpenBLAS makes such factorisations hundreds of times slower whenever another
process is busy (a 300 x 300 Cholesky: 1 ms on one thread, 300 ms on two contended ones),
and the study runs work in parallel processes anyway. Entry points (the CLI, benchmarks,
worker processes, the test session) call :func:`single_threaded_blas` once.
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits


def single_threaded_blas() -> None:
    """Limit the BLAS pools of numpy and scipy (each ships its own OpenBLAS) to one thread.

    threadpoolctl acts on the libraries loaded when it is called, so both are loaded first.
    """
    import numpy  # noqa: F401 - loads numpy's OpenBLAS
    import scipy.linalg  # noqa: F401 - loads scipy's

    threadpool_limits(limits=1)
