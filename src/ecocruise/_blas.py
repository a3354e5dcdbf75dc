"""BLAS threading control for the small dense kernels of the package."""

from __future__ import annotations

import contextlib


def single_threaded_blas() -> contextlib.AbstractContextManager:
    """Limit BLAS to one thread while the context is active.

    The package's dense kernels are small (the N = 60 LMPC's interior-point fallback, the tuner's mini-batch
    SGD with batches of 64 x 101 by 101 x 250). On the 2-core machine shared with other work a multi-threaded
    OpenBLAS spins instead of computing: measured 40x slower for the QP fallback (1.5 s instead of 36 ms per
    solve) and 18x slower for 5 epochs of the quick network (28.9 s instead of 1.6 s).
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")
