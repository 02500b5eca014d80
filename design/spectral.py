"""Spectral radii of a stack of small matrices, on every core the process may use.

The certificate (:mod:`virco.design.certificate`) and the force-limited loop's check
(:mod:`virco.design.force_limit`) take the eigenvalues of thousands of closed loops of 7 to 13
states: most of what ``virco generate`` computes. LAPACK's ``geev`` (through
:func:`numpy.linalg.eigvals`) does each matrix alone and releases the interpreter while it works,
so the stack is cut into one contiguous slice per core and the slices run in threads at once.
Every matrix goes through the same routine with the same arguments as in one call, so the
radii are the same to the last bit whatever the number of threads.
"""

from __future__ import annotations

import threading

import numpy as np

from .threads import workers

__all__ = ["spectral_radii"]

#: Fewer matrices than this per thread are not worth a thread.
MIN_PER_THREAD = 256

# numpy's error state (set by eigvals around its LAPACK call) is per thread from numpy 2.0 on;
# before, it is one global, and concurrent calls could leave it changed.
_THREAD_SAFE = int(np.__version__.split(".")[0]) >= 2


def spectral_radii(M: np.ndarray, threads: int | None = None) -> np.ndarray:
    """Largest eigenvalue modulus of each matrix of a stack.

    Parameters
    ----------
    M : (..., n, n) array_like
        Real or complex square matrices.
    threads : int, optional
        Threads to use (default: :func:`workers`, fewer when the stack is small).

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
    M = np.asarray(M)
    n = M.shape[-1]
    shape = M.shape[:-2]
    flat = M.reshape((-1, n, n))
    count = flat.shape[0]
    n_threads = threads if threads is not None else workers()
    if not _THREAD_SAFE:
        n_threads = 1
    n_threads = max(1, min(n_threads, count // MIN_PER_THREAD))
    if n_threads == 1:
        return _radii(flat).reshape(shape)
    bounds = np.linspace(0, count, n_threads + 1).astype(int)
    parts: list[np.ndarray | BaseException | None] = [None] * n_threads

    def run(k: int) -> None:
        try:
            parts[k] = _radii(flat[bounds[k]:bounds[k + 1]])
        except BaseException as exc:  # re-raised in the caller's thread
            parts[k] = exc

    pool = [threading.Thread(target=run, args=(k,), daemon=True) for k in range(1, n_threads)]
    for t in pool:
        t.start()
    run(0)
    for t in pool:
        t.join()
    for part in parts:
        if isinstance(part, BaseException):
            raise part
    return np.concatenate(parts).reshape(shape)


def _radii(M: np.ndarray) -> np.ndarray:
    return np.abs(np.linalg.eigvals(M)).max(axis=-1)
