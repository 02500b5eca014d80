"""Discretisation of a continuous linear system ``x' = A x + B u`` with ``u`` held over a sample.

Methods: exact zero-order hold (``'zoh'``, the default), Tustin (``'tustin'``) and forward Euler
(``'euler'``).

:func:`expm` is the design's one matrix exponential (the discretisation, the closed loops of
:mod:`virco.design.loop`, the convergence figure). It is a Taylor series with scaling and
squaring in numpy, for two reasons: the independent reference (:mod:`virco.harness.reference`)
uses :func:`scipy.linalg.expm`, and sharing it would make the back-to-back checks compare a
routine with itself; and scipy's expm loops over a stack matrix by matrix, which made it the
slowest part of the certificate. (CasADi's own ``expm`` needs the slicot plugin, which the PyPI
wheel does not ship.) The caller passes balanced (state-scaled) matrices, as
:mod:`virco.design.synthesis` does, so that few squarings are needed.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["METHODS", "discretize", "expm", "product"]

METHODS = ("zoh", "tustin", "euler")

# Taylor order after scaling to norm <= 1/2: truncation error below 0.5**19/19! ~ 2e-23.
_TAYLOR_ORDER = 18


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of ``M`` (n, n) or of a stack of them (..., n, n).

    One scaling by a power of two for the whole stack, to a norm of at most 1/2; a Taylor series
    of order 18 (truncation below ``0.5**19/19! ~ 2e-23``); as many squarings. Accurate to a few
    ulps for matrices of moderate norm (the balanced observer has ``|M Ts| ~ 1``).

    Every operation is an IEEE 754 product, sum or quotient of two doubles in an order fixed
    here (:func:`product`; the scaling from the exponent of the norm), never BLAS: the result is
    the same to the last bit on every machine, whatever the BLAS kernel or the processor's
    instruction set (docs/design.md, "Reproducible constants").

    >>> float(expm(np.array([[0.0, 1.0], [0.0, 0.0]]))[0, 1])
    1.0
    """
    M = np.asarray(M, dtype=float)
    n = M.shape[-1]
    norm = float(_row_sums(np.abs(M)).max(initial=0.0)) if M.size else 0.0
    # ceil(log2(norm)) + 1 from the binary exponent, exactly: norm = f 2^e, 0.5 <= f < 1.
    f, e = math.frexp(norm)
    squarings = max(0, (e if f > 0.5 else e - 1) + 1) if norm > 0.5 else 0
    X = M / 2.0**squarings
    term = np.broadcast_to(np.eye(n), M.shape).copy()
    total = term.copy()
    for k in range(1, _TAYLOR_ORDER + 1):
        term = product(term, X) / k
        total = total + term
    for _ in range(squarings):
        total = product(total, total)
    return total


def product(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` of two (stacks of) matrices, each entry ``sum_k A[i, k] B[k, j]`` summed in
    the order of ``k``: one rounded product and one rounded sum at a time, the same bits on every
    machine (``@`` goes to BLAS, whose kernels order and fuse the operations each their own way).

    >>> product(np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[5.0], [6.0]])).tolist()
    [[17.0], [39.0]]
    """
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out = out + A[..., :, k, None] * B[..., None, k, :]
    return out


def _row_sums(M: np.ndarray) -> np.ndarray:
    """``M.sum(axis=-1)``, the entries added from the first to the last."""
    out = M[..., 0]
    for k in range(1, M.shape[-1]):
        out = out + M[..., k]
    return out


def discretize(A: np.ndarray, B: np.ndarray, Ts: float, method: str = "zoh"
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(Ad, Bd)`` such that ``x[k+1] = Ad x[k] + Bd u[k]`` with ``u`` held over ``Ts``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    Ts : float
        Sample period [s], > 0.
    method : {'zoh', 'tustin', 'euler'}
        ``'zoh'``: ``[[Ad, Bd], [0, I]] = exp([[A, B], [0, 0]] Ts)``, exact for a held input.
        ``'tustin'``: ``Ad = (I - A Ts/2)^-1 (I + A Ts/2)``, ``Bd = (I - A Ts/2)^-1 B Ts``.
        ``'euler'``: ``Ad = I + A Ts``, ``Bd = B Ts``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    if method == "zoh":
        M = np.zeros((n + m, n + m))
        M[:n, :n] = A * Ts
        M[:n, n:] = B * Ts
        E = expm(M)
        return E[:n, :n], E[:n, n:]
    if method == "tustin":
        ima = np.eye(n) - A * (Ts / 2)
        return np.linalg.solve(ima, np.eye(n) + A * (Ts / 2)), np.linalg.solve(ima, B * Ts)
    if method == "euler":
        return np.eye(n) + A * Ts, B * Ts
    raise ValueError(f"sampling.method = {method!r}: must be one of {', '.join(METHODS)}")
