"""The thread policy of the course on a shared machine: torch's OpenMP threads, and the BLAS
threads of the bundle adjustment, chosen for the problem's size.

**torch.** A student's laptop is never idle (a browser, Jupyter, an editor). torch's CPU
kernels run on OpenMP threads (GNU libgomp in PyTorch's wheels), and by default a thread
that has finished its part spins for a while waiting for the next parallel region. When
other processes hold the cores, the spinning threads take turns from the thread that
still has work, and a training step waits for a thread that is not running: on 2 busy
cores a small MLP's training loop ran at 2.6 steps/s with 2 threads, 13.0 with one, and
20.5 with 2 threads that wait passively (``OMP_WAIT_POLICY=PASSIVE``: a finished thread
sleeps at once). :func:`wait_passively` sets that policy. libgomp reads it once, when
torch loads it, so it must run before ``import torch``: ``course/__init__.py`` calls it,
so that every ``course`` command, the autograder and a notebook that imports ``course``
before ``torch`` wait passively. A value the user set is kept.
``bench/bench_nerf.py`` measures the trainer idle and with every core busy.

**BLAS.**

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
import os
import sys

__all__ = [
    "SERIAL_BELOW_UNKNOWNS",
    "blas_threads_for",
    "blas_threads_for_cameras",
    "wait_passively",
]


def wait_passively() -> bool:
    """Make OpenMP threads sleep as soon as they wait (before torch loads; see above).

    Returns whether the policy is in force for this process: False when torch was already
    imported with another policy (libgomp has read its settings by then).
    """
    already_loaded = "torch" in sys.modules
    if not already_loaded:
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return os.environ.get("OMP_WAIT_POLICY", "").upper() == "PASSIVE" and not already_loaded


# 6 unknowns a camera: up to about 330 cameras the reduced camera system's Cholesky
# factorisation is a small part of an iteration, and one thread is the fastest choice.
SERIAL_BELOW_UNKNOWNS = 2000


def blas_threads_for(n_unknowns: int):
    """A context: one BLAS thread below ``SERIAL_BELOW_UNKNOWNS`` unknowns, else the default."""
    if n_unknowns < SERIAL_BELOW_UNKNOWNS:
        from threadpoolctl import threadpool_limits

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
