"""Threads and the design's linear algebra.

The design's matrices are small (at most 13 x 13). Two things follow:

* :func:`workers`: a stack of thousands of them (the certificate's closed loops) is worth
  cutting into one slice per core, each slice in a thread of its own
  (:mod:`virco.design.spectral`);
* :func:`one_blas_thread`: a single small problem is not worth OpenBLAS's threads. Its
  matrix-vector product of a margin's 3000 frequencies by 8 states is split over every
  core; the woken threads then spin for about 0.1 s of CPU waiting for more work: a core
  taken from the design's own threads. Within the block the BLAS libraries loaded
  (numpy's and scipy's OpenBLAS) use one thread, so none is woken; every entry of the result
  is computed as before. ``virco generate`` goes further: it starts OpenBLAS with one thread
  (``OPENBLAS_NUM_THREADS=1`` before numpy is loaded, unless the environment sets a count;
  ``virco/cli.py``), so that no pool spins at all, and the block has nothing to do.
"""

from __future__ import annotations

import contextlib
import os
import sys

__all__ = ["workers", "one_blas_thread"]

_blas = None


def workers() -> int:
    """The cores this process may run on (its CPU affinity, where the system has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def one_blas_thread():
    """Run the block with the BLAS libraries loaded now limited to one thread each.

    The setting is each library's own, for the whole process: meant for the main thread's
    small problems (the radii's threads call LAPACK on matrices too small to thread anyway).
    """
    global _blas
    if os.environ.get("OPENBLAS_NUM_THREADS") == "1":
        # OpenBLAS read it when it loaded (virco generate sets it before numpy is imported):
        # every library runs one thread already, and threadpoolctl (~5 ms) is not needed.
        yield
        return
    # Finds the loaded libraries (~2 ms) once, and again once scipy.linalg (imported only where
    # it is used) has brought its own.
    scipy_loaded = "scipy.linalg" in sys.modules
    if _blas is None or _blas[0] != scipy_loaded:
        from threadpoolctl import ThreadpoolController

        _blas = (scipy_loaded, [lib for lib in ThreadpoolController().lib_controllers
                                if lib.user_api == "blas"])
    libs = _blas[1]
    before = [lib.get_num_threads() for lib in libs]
    for lib in libs:
        lib.set_num_threads(1)
    try:
        yield
    finally:
        for lib, n in zip(libs, before):
            lib.set_num_threads(n)
