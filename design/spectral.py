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

LAPACK's radii differ between machines in their last bits (its kernels order and fuse their
operations as the processor allows), so they only *choose*: a radius that is reported, or
that decides a pass, is the exact one (:class:`ExactRadii`), the largest modulus of the
eigenvalues of the same double matrix computed in :mod:`mpmath` and correctly rounded. The
matrices themselves are built by IEEE operations in a fixed order (:mod:`virco.design.loop`),
so the exact radius is the same number on every machine (docs/design.md, "Reproducible
constants").
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from . import exact
from .threads import workers

__all__ = ["RadiiJob", "Deferred", "spectral_radii", "exact_radius", "ExactRadii", "largest",
           "RTOL",
           "time_constant", "is_stable"]

#: Two LAPACK radii closer than this (relative) may be ordered either way on another machine:
#: every case within it of the largest is computed exactly before one is called the worst.
#: (LAPACK's radii of these loops agree with the exact ones to ~1e-15.)
RTOL = 1e-9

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


def exact_radius(M: np.ndarray) -> float:
    """``max |eig(M)|`` of one double matrix (its entries taken exactly), in :mod:`mpmath` and
    correctly rounded to a double (:func:`virco.design.exact.rounded`): a function of ``M``'s
    bits alone.

    >>> exact_radius(np.array([[0.5, 1.0], [0.0, -0.9]]))
    0.9
    """
    A = exact.matrix(np.asarray(M, dtype=float))
    return float(exact.rounded(lambda: max(abs(v) for v in exact.eigvals(A))))


class ExactRadii:
    """The exact radius of the largest of a stack's cases, chosen with LAPACK's radii.

    Parameters
    ----------
    rho : ndarray
        LAPACK's radii of the stack (:class:`RadiiJob`).
    matrix_of : callable
        ``matrix_of(index)``: the double matrix of the case at ``index`` (a tuple into ``rho``),
        built as deterministically as the stack was.
    """

    def __init__(self, rho: np.ndarray, matrix_of: Callable[[tuple], np.ndarray]):
        self.rho = np.asarray(rho, dtype=float)
        self._matrix_of = matrix_of
        self._exact: dict[tuple, float] = {}

    def radius(self, index: tuple) -> float:
        """The exact radius of one case (computed once)."""
        index = tuple(int(i) for i in index)
        if index not in self._exact:
            self._exact[index] = exact_radius(self._matrix_of(index))
        return self._exact[index]

    def worst(self, mask: np.ndarray | None = None) -> tuple[tuple, float]:
        """``(index, radius)`` of the largest radius (of the cases where ``mask`` is true).

        Every case within :data:`RTOL` of LAPACK's largest is computed exactly; the largest
        exact radius wins, the first in the stack's order among equals. A non-finite LAPACK
        radius (NaN counts as largest) is returned as it is: nothing to round.
        """
        r = _candidates(self.rho, mask)
        top = float(r.max())
        if not math.isfinite(top) or top <= 0.0:
            return largest(self.rho, mask)
        best: tuple[tuple, float] | None = None
        for flat in np.flatnonzero(r.ravel() >= top * (1.0 - RTOL)):
            index = tuple(int(i) for i in np.unravel_index(flat, r.shape))
            value = self.radius(index)
            if best is None or value > best[1]:
                best = (index, value)
        assert best is not None
        return best


def largest(rho: np.ndarray, mask: np.ndarray | None = None) -> tuple[tuple, float]:
    """``(index, radius)`` of the largest of ``rho`` as it is (where ``mask`` is true; NaN counts
    as largest, the first in order among equals).

    >>> largest(np.array([[0.5, np.nan], [0.9, 0.2]]))
    ((0, 1), nan)
    """
    r = _candidates(rho, mask)
    index = tuple(int(i) for i in np.unravel_index(np.argmax(r), r.shape))
    return index, float(rho[index])


def _candidates(rho: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    r = np.where(np.isfinite(rho), rho, np.inf)
    return r if mask is None else np.where(mask, r, -np.inf)


def time_constant(rho: float, Ts: float) -> float:
    """``-Ts / ln(rho)`` [s] for ``0 < rho != 1``, correctly rounded (in :mod:`mpmath`; the
    C library's ``log`` may differ in its last bit between processors).

    >>> time_constant(0.5, 1.0) == 1.0 / math.log(2.0)
    True
    """
    return float(exact.scalar(lambda mp: -mp.mpf(Ts) / mp.log(mp.mpf(rho))))


def is_stable(M: np.ndarray) -> bool:
    """``max |eig(M)| < 1`` of one matrix: LAPACK's radius where it is clearly on one side,
    the exact radius within :data:`RTOL` of 1.

    >>> is_stable(np.array([[0.5, 1.0], [0.0, -0.9]])), is_stable(np.eye(2))
    (True, False)
    """
    r = float(_radii(np.asarray(M, dtype=float)[None])[0])
    if math.isfinite(r) and abs(r - 1.0) > RTOL:
        return r < 1.0
    return math.isfinite(r) and exact_radius(M) < 1.0
