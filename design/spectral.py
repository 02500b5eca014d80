"""Spectral radii of a stack of small matrices, on every core the process may use.

The certificate (:mod:`virco.design.certificate`) and the force-limited loop's check
(:mod:`virco.design.force_limit`) take the eigenvalues of thousands of closed loops of 7 to 13
states: most of what ``virco generate`` computes. LAPACK's ``geev`` (through
:func:`numpy.linalg.eigvals`) does each matrix alone and releases the interpreter while it works,
so the stack is cut into slices that one thread per core takes in turn. The work can start
before its result is needed (:class:`RadiiJob`): ``virco generate`` builds its firmware
functions and runs its hold check while the radii are computed. Every matrix goes through the
same routine with the same arguments as in one call, so the radii are the same to the last bit
whatever the number of threads.
"""

from __future__ import annotations

import threading

import numpy as np

from .threads import workers

__all__ = ["RadiiJob", "Deferred", "spectral_radii"]

#: Matrices per slice: a slice is what one thread takes at a time (a few ms of LAPACK).
CHUNK = 512

# numpy's error state (set by eigvals around its LAPACK call) is per thread from numpy 2.0 on;
# before, it is one global, and concurrent calls could leave it changed.
_THREAD_SAFE = int(np.__version__.split(".")[0]) >= 2


class RadiiJob:
    """The spectral radii of a stack, being computed.

    Created, it starts ``threads - 1`` threads on the stack's slices; :meth:`result` has the
    calling thread take the slices left, waits for the others and returns the radii, so the
    caller can do other work meanwhile. :meth:`cancel` drops the slices not yet taken and waits
    for the threads: no thread outlives the job's owner (a process may fork after it).
    """

    def __init__(self, M: np.ndarray, threads: int | None = None):
        M = np.asarray(M)
        n = M.shape[-1]
        self._shape = M.shape[:-2]
        self._flat = M.reshape((-1, n, n))
        count = self._flat.shape[0]
        self._out = np.empty(count)
        self._slices = [(lo, min(lo + CHUNK, count)) for lo in range(0, count, CHUNK)]
        self._next = 0
        self._errors: dict[int, BaseException] = {}
        self._lock = threading.Lock()
        n_threads = threads if threads is not None else workers()
        if not _THREAD_SAFE:
            n_threads = 1
        n_threads = max(1, min(n_threads, len(self._slices)))
        self._threads = [threading.Thread(target=self._work, daemon=True)
                         for _ in range(n_threads - 1)]
        for t in self._threads:
            t.start()

    def _take(self) -> int | None:
        with self._lock:
            if self._next >= len(self._slices):
                return None
            self._next += 1
            return self._next - 1

    def _work(self) -> None:
        while (k := self._take()) is not None:
            lo, hi = self._slices[k]
            try:
                self._out[lo:hi] = _radii(self._flat[lo:hi])
            except BaseException as exc:  # raised by result(), in the owner's thread
                self._errors[k] = exc

    def _join(self) -> None:
        for t in self._threads:
            t.join()
        self._threads = []

    def result(self) -> np.ndarray:
        """``max |eig(M[k])|`` per matrix, shape ``M.shape[:-2]``.

        Raises
        ------
        numpy.linalg.LinAlgError
            As :func:`numpy.linalg.eigvals` does (a matrix with a NaN or infinite entry).
        """
        self._work()
        self._join()
        if self._errors:
            raise self._errors[min(self._errors)]
        return self._out.reshape(self._shape)

    def cancel(self) -> None:
        with self._lock:
            self._next = len(self._slices)
        self._join()


class Deferred:
    """A result made from radii being computed: ``finish(radii of each job)`` on demand."""

    def __init__(self, jobs: list[RadiiJob], finish):
        self._jobs = jobs
        self._finish = finish

    def result(self):
        return self._finish([job.result() for job in self._jobs])

    def then(self, fn) -> Deferred:
        """The same work, its result passed through ``fn``."""
        return Deferred(self._jobs, lambda radii: fn(self._finish(radii)))

    def cancel(self) -> None:
        for job in self._jobs:
            job.cancel()


def spectral_radii(M: np.ndarray, threads: int | None = None) -> np.ndarray:
    """Largest eigenvalue modulus of each matrix of a stack.

    Parameters
    ----------
    M : (..., n, n) array_like
        Real or complex square matrices.
    threads : int, optional
        Threads to use (default: :func:`virco.design.threads.workers`, fewer for a small stack).

    Returns
    -------
    (...) ndarray
        ``max |eig(M[k])|`` per matrix.

    Raises
    ------
    numpy.linalg.LinAlgError
        As :func:`numpy.linalg.eigvals` does (a matrix with a NaN or infinite entry).

    Examples
    --------
    >>> spectral_radii(np.array([[[0.5, 1.0], [0.0, -0.9]], [[0.0, -1.0], [1.0, 0.0]]]))
    array([0.9, 1. ])
    """
    return RadiiJob(M, threads).result()


def _radii(M: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.eigvals(M)).max(axis=-1)
