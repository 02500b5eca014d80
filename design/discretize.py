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

__all__ = ["METHODS", "discretize", "expm"]

METHODS = ("zoh", "tustin", "euler")

# Taylor order after scaling to norm <= 1/2: truncation error below 0.5**19/19! ~ 2e-23.
_TAYLOR_ORDER = 18


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of ``M`` (n, n) or of a stack of them (..., n, n).

    One scaling by a power of two for the whole stack, to a norm of at most 1/2; a Taylor series
    of order 18 (truncation below ``0.5**19/19! ~ 2e-23``); as many squarings. Accurate to a few
    ulps for matrices of moderate norm (the balanced observer has ``|M Ts| ~ 1``).
    """
    M = np.asarray(M, dtype=float)
    norm = float(np.abs(M).sum(axis=-1).max(initial=0.0))
    squarings = max(0, math.ceil(math.log2(norm)) + 1) if norm > 0.5 else 0
    X = M / 2.0**squarings
    term = np.broadcast_to(np.eye(M.shape[-1]), M.shape).copy()
    total = term.copy()
    for k in range(1, _TAYLOR_ORDER + 1):
        term = term @ X / k
        total += term
    for _ in range(squarings):
        total = total @ total
    return total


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
