"""The design's two matrix equations, solved with numpy alone.

* :func:`solve_discrete_lyapunov`, ``X = A X A' + Q``: the closed loop's noise covariance
  (:mod:`virco.design.noise`), at most 13 states;
* :func:`solve_discrete_are`, the discrete algebraic Riccati equation of the ES-LKF's steady
  Kalman gain (:mod:`virco.design.eslkf`), 4 to 7 states.

``scipy.linalg`` solves both, but importing it costs 0.2 to 0.3 s, as long as the rest of a
``virco generate`` together, for two problems this small. The Lyapunov equation is solved as
scipy solves a small one (its ``direct`` method, the Kronecker form); the Riccati equation by
the structure-preserving doubling algorithm (E. K.-W. Chu, H.-Y. Fan, W.-W. Lin, "A
structure-preserving doubling algorithm for continuous-time algebraic Riccati equations",
Linear Algebra Appl. 396, 2005; the discrete-time form of its section 2), which needs only
products and solves of the state's size and converges quadratically. ``tests/`` check both
against scipy's solvers (the Riccati one by the generalised Schur form, an unrelated method)
and python-control's.
"""

from __future__ import annotations

import numpy as np

__all__ = ["solve_discrete_lyapunov", "solve_discrete_are"]

#: Doubling steps at most: step k has doubled the Riccati recursion's horizon k times, so 64
#: steps reach the steady state of any filter whose slowest pole is below 1 - 1e-18.
MAX_DOUBLINGS = 64


def solve_discrete_lyapunov(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """``X`` with ``A X A' - X + Q = 0`` (real ``A``, spectral radius below 1).

    Examples
    --------
    >>> solve_discrete_lyapunov(np.array([[0.5]]), np.array([[3.0]]))
    array([[4.]])
    """
    A = np.asarray(A, dtype=float)
    Q = np.asarray(Q, dtype=float)
    n = A.shape[0]
    x = np.linalg.solve(np.eye(n * n) - np.kron(A, A), Q.reshape(-1))
    return x.reshape(n, n)


def solve_discrete_are(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                       rtol: float = 1e-15) -> np.ndarray:
    """The stabilising ``X`` of ``X = A'XA - A'XB (R + B'XB)^-1 B'XA + Q``.

    Arguments as :func:`scipy.linalg.solve_discrete_are` takes them (for the Kalman filter of
    ``s' = F s + w``, ``y = C s + v``: ``A = F'``, ``B = C'``; ``X`` is then the a-priori
    covariance). ``Q`` symmetric positive semidefinite, ``R`` positive definite, ``(A, B)``
    stabilisable and ``(Q, A)`` detectable.

    Doubling: with ``A_0 = A``, ``G_0 = B R^-1 B'``, ``H_0 = Q`` and ``W_k = I + G_k H_k``::

        A_k+1 = A_k W_k^-1 A_k
        G_k+1 = G_k + A_k W_k^-1 G_k A_k'
        H_k+1 = H_k + A_k' H_k W_k^-1 A_k

    ``H_k`` is the Riccati recursion started at ``Q`` after ``2^k - 1`` steps and converges to
    ``X`` (``W_k`` is always invertible: ``G_k`` and ``H_k`` stay positive semidefinite).

    Raises
    ------
    numpy.linalg.LinAlgError
        When the iteration does not settle within :data:`MAX_DOUBLINGS` steps to ``rtol`` of
        ``X`` (no stabilising solution) or meets a non-finite number.

    Examples
    --------
    The scalar ``x = 2x - x^2/(1 + x) + 1`` (``A = B = Q = R = 1``) has ``x = (1 + 5^0.5)/2``:

    >>> one = np.ones((1, 1))
    >>> float(solve_discrete_are(one, one, one, one)[0, 0])
    1.618033988749895
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    R = np.atleast_2d(np.asarray(R, dtype=float))
    n = A.shape[0]
    eye = np.eye(n)
    Ak = A.copy()
    Gk = B @ np.linalg.solve(R, B.T)
    Gk = 0.5 * (Gk + Gk.T)
    Hk = np.array(Q, dtype=float)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging recursion ends below
        for _ in range(MAX_DOUBLINGS):
            # W^-1 A and W^-1 G from one solve.
            WA, WG = np.split(np.linalg.solve(eye + Gk @ Hk, np.hstack([Ak, Gk])), 2, axis=1)
            G_next = Gk + Ak @ WG @ Ak.T
            H_next = Hk + Ak.T @ Hk @ WA
            Ak = Ak @ WA
            Gk, H_next = 0.5 * (G_next + G_next.T), 0.5 * (H_next + H_next.T)
            if not all(np.all(np.isfinite(M)) for M in (Ak, Gk, H_next)):
                break
            step = np.max(np.abs(H_next - Hk))
            Hk = H_next
            if step <= rtol * np.max(np.abs(Hk)):
                return Hk
    raise np.linalg.LinAlgError("the Riccati equation's doubling iteration did not converge "
                                "(no stabilising solution)")
