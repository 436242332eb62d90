"""The BLAS threads of the bundle adjustment, chosen for the problem's size.

NumPy's BLAS (OpenBLAS in NumPy's wheels) splits every matrix product that is large enough
over all cores, and its threads wait for each other by spinning. The bundle adjustment's
products are many and thin: a camera's rows of the Jacobian, ``(2 x observations, 6)``,
times their transpose, and a reduced camera system of ``6 x cameras`` unknowns. With the
machine idle a second thread buys next to nothing there; with other jobs on the cores the
spinning threads lose their turn and the same solve takes several times longer (measured
by ``bench/bench_ba.py``, whose ``busy`` rows load every core).

:func:`blas_threads_for` therefore runs a problem whose reduced camera system has fewer
than ``SERIAL_BELOW_UNKNOWNS`` unknowns on one BLAS thread, and a larger one (hundreds of
cameras, where the dense ``6n x 6n`` factorisation dominates and does gain from threads)
with BLAS's own default. The limit is set with ``threadpoolctl`` for the duration of the
call only, so the caller's setting is left as it was. :func:`blas_threads_for_cameras`
is the same as a decorator of a function whose first argument holds one row per camera.
"""

from __future__ import annotations

import contextlib
import functools

from threadpoolctl import threadpool_limits

__all__ = ["SERIAL_BELOW_UNKNOWNS", "blas_threads_for", "blas_threads_for_cameras"]

# 6 unknowns a camera: up to about 330 cameras the reduced camera system's Cholesky
# factorisation is a small part of an iteration, and one thread is the fastest choice.
SERIAL_BELOW_UNKNOWNS = 2000


def blas_threads_for(n_unknowns: int):
    """A context: one BLAS thread below ``SERIAL_BELOW_UNKNOWNS`` unknowns, else the default."""
    if n_unknowns < SERIAL_BELOW_UNKNOWNS:
        return threadpool_limits(limits=1, user_api="blas")
    return contextlib.nullcontext()


def blas_threads_for_cameras(function):
    """Decorate ``function(cameras, ...)``: its BLAS threads follow ``6 * len(cameras)``."""

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        try:
            n_cameras = len(args[0]) if args else 0
        except TypeError:  # not a sequence: the function's own checks will say so
            n_cameras = 0
        with blas_threads_for(6 * n_cameras):
            return function(*args, **kwargs)

    return wrapper
