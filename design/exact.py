"""High-precision evaluation rounded once: the firmware's constants as the same bytes everywhere.

A matrix exponential, a Riccati equation or an eigenvalue routine in double precision ends in
the last bits on the BLAS kernel it runs on (OpenBLAS picks one per processor), the thread count
and the library build. The firmware's constants and the figures ``design.json`` reports are
therefore computed here in decimal arithmetic of :data:`DIGITS` significant digits
(:mod:`mpmath`, pure Python, whose every operation is defined by its inputs alone) and rounded
to binary64 once, to the nearest (:func:`to_float`): the correctly rounded value of the exact
result, which no machine can change (docs/design.md, "Reproducible constants").

:func:`rounded` proves the rounding: it runs a computation at :data:`DIGITS` and again at
:data:`CHECK_DIGITS` and requires every rounded number to agree, so that no number lies closer to
a rounding boundary than the working precision resolves (it then tries a higher precision).

The building blocks work on :class:`mpmath.matrix` under the precision in force:

* :func:`evaluate`: a CasADi SX expression (the symbolic design of :mod:`virco.design.model`) at
  given values, by interpreting its algorithm operation by operation;
* :func:`expm`, :func:`zoh`: the matrix exponential (Taylor series after scaling by a power of
  two, then squaring) and the zero-order hold of ``x' = A x + B u``;
* :func:`solve_dare`: the discrete algebraic Riccati equation by the structure-preserving
  doubling algorithm; :func:`solve_discrete_lyapunov`: the discrete Lyapunov equation by
  doubling;
* :func:`eigvals`: eigenvalues (:func:`mpmath.eig`, QR iteration on the Hessenberg form).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # for the annotations; mpmath is imported where it computes
    from types import ModuleType

    import mpmath

__all__ = ["DIGITS", "CHECK_DIGITS", "mp", "rounded", "to_float", "to_array", "evaluate",
           "scalar", "matrix", "expm", "zoh", "solve_dare", "eigvals", "sorted_poles"]

#: Working precision [significant decimal digits].
DIGITS = 40
#: The second precision :func:`rounded` compares with.
CHECK_DIGITS = 60
#: Precisions tried after a disagreement, before giving up.
_ESCALATION = (100, 200)


def mp():
    """The :mod:`mpmath` module, imported on first use (a generate needs it, ``import virco``
    does not)."""
    import mpmath

    return mpmath


def to_float(x) -> float | complex:
    """``x`` (mpf, mpc, int or float) rounded to the nearest binary64, ties to even.

    ``float(mpf)`` would truncate (mpmath's fast rounding mode); this rounds to nearest.
    """
    m = mp()
    if isinstance(x, m.mpc):
        return complex(to_float(x.real), to_float(x.imag))
    if isinstance(x, complex):
        return x
    if isinstance(x, (int, float)):
        return float(x)
    return m.libmp.to_float(x._mpf_, rnd=m.libmp.round_nearest)


def to_array(M) -> np.ndarray:
    """An :class:`mpmath.matrix` (or a list of numbers) as a float (or complex) ndarray."""
    m = mp()
    if isinstance(M, m.matrix):
        out = [[to_float(M[r, c]) for c in range(M.cols)] for r in range(M.rows)]
        return np.array(out)
    return np.array([to_float(v) for v in M])


def _as_floats(value):
    m = mp()
    if isinstance(value, (m.matrix, list, tuple)) and not isinstance(value, m.matrix):
        return type(value)(_as_floats(v) for v in value)
    if isinstance(value, dict):
        return {k: _as_floats(v) for k, v in value.items()}
    if isinstance(value, m.matrix):
        return to_array(value)
    if isinstance(value, (m.mpf, m.mpc, int, float)):
        return to_float(value)
    return value


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)


def rounded(compute: Callable[[], object]):
    """``compute()`` evaluated in high precision, every number in it rounded to binary64.

    ``compute`` takes no argument and returns mpmath numbers and matrices (in lists, tuples and
    dicts); they come back as floats, complexes and ndarrays. It is run at :data:`DIGITS` and at
    :data:`CHECK_DIGITS` significant digits, and the two roundings must agree bit for bit;
    otherwise at ever higher precisions, each compared with the next.

    Raises
    ------
    ArithmeticError
        If no two successive precisions agree (a number on a rounding boundary to 200 digits).
    """
    m = mp()
    precisions = (DIGITS, CHECK_DIGITS, *_ESCALATION)
    previous = None
    for digits in precisions:
        with m.workdps(digits):
            current = _as_floats(compute())
        if previous is not None and _same(previous, current):
            return current
        previous = current
    raise ArithmeticError("a high-precision result did not settle to one binary64 value "
                          f"between {precisions[-2]} and {precisions[-1]} digits")


def scalar(formula: Callable[[ModuleType], object]) -> float:
    """``formula(mpmath)`` (a number from mpmath arithmetic on binary64 inputs), correctly
    rounded: for a constant computed by more than one operation.

    >>> scalar(lambda mp: mp.mpf(0.1) * 3) == 0.30000000000000004
    True
    >>> 0.1 * 3 / 3 == 0.1, scalar(lambda mp: mp.mpf(0.1) * 3 / 3) == 0.1
    (False, True)
    """
    return rounded(lambda: formula(mp()))


def matrix(values) -> mpmath.matrix:
    """An :class:`mpmath.matrix` of the exact values of ``values`` (numbers, a 1-D array as a
    column, a 2-D array, or an mpmath matrix, copied)."""
    m = mp()
    if isinstance(values, m.matrix):
        return values.copy()
    a = np.asarray(values, dtype=object)
    if a.ndim == 0:
        a = a.reshape(1, 1)
    elif a.ndim == 1:
        a = a[:, None]
    out = m.matrix(a.shape[0], a.shape[1])
    for r in range(a.shape[0]):
        for c in range(a.shape[1]):
            v = a[r, c]
            out[r, c] = v if isinstance(v, (m.mpf, m.mpc)) else m.mpf(float(v))
    return out


# -- CasADi SX expressions, operation by operation ------------------------------------------------

def _ops():
    import casadi as ca

    m = mp()
    return {
        ca.OP_ADD: lambda a, b: a + b,
        ca.OP_SUB: lambda a, b: a - b,
        ca.OP_MUL: lambda a, b: a * b,
        ca.OP_DIV: lambda a, b: a / b,
        ca.OP_POW: lambda a, b: a ** b,
        ca.OP_CONSTPOW: lambda a, b: a ** b,
        ca.OP_NEG: lambda a: -a,
        ca.OP_SQ: lambda a: a * a,
        ca.OP_TWICE: lambda a: 2 * a,
        ca.OP_INV: lambda a: 1 / a,
        ca.OP_SQRT: m.sqrt,
        ca.OP_EXP: m.exp,
        ca.OP_LOG: m.log,
        ca.OP_FABS: abs,
        ca.OP_ASSIGN: lambda a: a,
    }


def evaluate(expr, symbols, values) -> mpmath.matrix:
    """The CasADi SX expression ``expr`` (any shape) at ``symbols = values``, exactly.

    The expression's algorithm is interpreted one operation at a time in the precision in force,
    the constants in it taken at their exact binary64 values, so the result is the expression's
    exact value (to the working precision) at the exact input values, whatever CasADi's own
    double arithmetic would round. Only arithmetic, powers, square roots, exponentials and
    logarithms are interpreted: anything else raises ``ValueError``.
    """
    import casadi as ca

    m = mp()
    dense = ca.densify(ca.SX(expr))
    f = ca.Function("exact", [ca.vertcat(*symbols)], [dense])
    ops = _ops()
    inputs = [v if isinstance(v, (m.mpf, m.mpc)) else m.mpf(v) for v in values]
    w: list = [None] * f.sz_w()
    out = [m.mpf(0)] * dense.numel()
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        ins = f.instruction_input(k)
        outs = f.instruction_output(k)
        if op == ca.OP_INPUT:
            w[outs[0]] = inputs[ins[1]]
        elif op == ca.OP_OUTPUT:
            out[outs[1]] = w[ins[0]]
        elif op == ca.OP_CONST:
            w[outs[0]] = m.mpf(f.instruction_constant(k))
        elif op in ops:
            w[outs[0]] = ops[op](*(w[i] for i in ins))
        else:
            raise ValueError(f"exact evaluation: CasADi operation {op} is not interpreted")
    M = m.matrix(dense.size1(), dense.size2())
    for j in range(dense.size2()):          # CasADi stores column by column
        for r in range(dense.size1()):
            M[r, j] = out[j * dense.size1() + r]
    return M


# -- linear algebra -------------------------------------------------------------------------------

def _norm1_rows(M) -> mpmath.mpf:
    return max(sum(abs(M[r, c]) for c in range(M.cols)) for r in range(M.rows))


def expm(M) -> mpmath.matrix:
    """``exp(M)`` of a square :class:`mpmath.matrix`, to the working precision.

    Scaled by ``2^-s`` to a norm below ``2^-8``, summed as a Taylor series until a term no
    longer changes the sum, squared ``s`` times. (The squarings lose ``s`` bits at most; the
    working precision carries far more than binary64 needs.)
    """
    m = mp()
    n = M.rows
    norm = _norm1_rows(M)
    s = 0
    if norm > 0:
        s = max(0, int(m.ceil(m.log(norm, 2))) + 8)
    X = M / m.mpf(2) ** s
    term = m.eye(n)
    total = m.eye(n)
    eps = m.mpf(2) ** (-m.mp.prec - 8)
    k = 0
    while True:
        k += 1
        term = (term * X) / k
        total += term
        if _norm1_rows(term) <= eps * _norm1_rows(total):
            break
    for _ in range(s):
        total = total * total
    return total


def zoh(A, B, Ts, method: str = "zoh") -> tuple[mpmath.matrix, mpmath.matrix]:
    """``(Ad, Bd)`` of ``x' = A x + B u`` with ``u`` held over ``Ts``, exactly.

    ``method``: ``'zoh'``, ``[[Ad, Bd], [0, I]] = exp([[A, B], [0, 0]] Ts)``; ``'tustin'``,
    ``Ad = (I - A Ts/2)^-1 (I + A Ts/2)``, ``Bd = (I - A Ts/2)^-1 B Ts``; ``'euler'``,
    ``Ad = I + A Ts``, ``Bd = B Ts``.
    """
    m = mp()
    A, B = matrix(A), matrix(B)
    Ts = m.mpf(Ts)
    n, k = A.rows, B.cols
    if method == "zoh":
        M = m.zeros(n + k, n + k)
        for r in range(n):
            for c in range(n):
                M[r, c] = A[r, c] * Ts
            for c in range(k):
                M[r, n + c] = B[r, c] * Ts
        E = expm(M)
        return E[:n, :n], E[:n, n:]
    if method == "tustin":
        left = m.eye(n) - A * (Ts / 2)
        return _solve(left, m.eye(n) + A * (Ts / 2)), _solve(left, B * Ts)
    if method == "euler":
        return m.eye(n) + A * Ts, B * Ts
    raise ValueError(f"sampling.method = {method!r}: must be one of zoh, tustin, euler")


def _solve(A, B) -> mpmath.matrix:
    """``A^-1 B`` for a matrix ``B``, column by column (LU with partial pivoting)."""
    m = mp()
    out = m.matrix(A.rows, B.cols)
    for c in range(B.cols):
        x = m.lu_solve(A, B[:, c])
        for r in range(A.rows):
            out[r, c] = x[r]
    return out


def solve_dare(a, b, q, r) -> mpmath.matrix:
    """The stabilising ``X`` of ``X = a' X a - a' X b (r + b' X b)^-1 b' X a + q``, exactly.

    The structure-preserving doubling algorithm (Chu, Fan, Lin and Wang, 2004): with
    ``A0 = a``, ``G0 = b r^-1 b'``, ``H0 = q``,

        W = I + G H,  A <- A W^-1 A,  G <- G + A W^-1 G A',  H <- H + A' H W^-1 A,

    ``H`` converges quadratically to ``X`` (the error falls like ``rho^(2^k)``, ``rho`` the
    spectral radius of the closed loop ``a - b K``). Iterates until ``H`` no longer changes at
    the working precision.

    Raises
    ------
    ArithmeticError
        If it has not converged within 60 doublings (no stabilising solution).
    """
    m = mp()
    A, G, H = matrix(a), matrix(b), matrix(q)
    G = G * m.inverse(matrix(r)) * G.T
    n = A.rows
    eps = m.mpf(2) ** (-m.mp.prec + 4)
    for _ in range(60):
        W = m.inverse(m.eye(n) + G * H)
        AW = A * W
        A_next = AW * A
        G_next = G + AW * G * A.T
        H_next = H + A.T * H * W * A
        change = _norm1_rows(H_next - H)
        A, G, H = A_next, G_next, H_next
        if change <= eps * _norm1_rows(H):
            return (H + H.T) / 2
    raise ArithmeticError("the Riccati equation's doubling did not converge: no stabilising "
                          "solution")


def solve_discrete_lyapunov(a, q) -> mpmath.matrix:
    """The ``X`` of ``X = a X a' + q`` for a stable ``a``, exactly.

    Doubling (Smith's method): ``X = sum_k a^k q a'^k`` summed as ``X <- X + A X A'``,
    ``A <- A^2`` from ``A = a``, ``X = q``: after ``k`` steps the first ``2^k`` terms, the error
    falling like ``rho(a)^(2^(k+1))``. Iterates until ``X`` no longer changes at the working
    precision.

    >>> import mpmath
    >>> float(solve_discrete_lyapunov(mpmath.matrix([[0.5]]), mpmath.matrix([[3.0]]))[0, 0])
    4.0

    Raises
    ------
    ArithmeticError
        If it has not converged within 80 doublings (``a`` not stable).
    """
    m = mp()
    A, X = matrix(a), matrix(q)
    eps = m.mpf(2) ** (-m.mp.prec + 4)
    for _ in range(80):
        step = A * X * A.T
        X = X + step
        A = A * A
        if _norm1_rows(step) <= eps * _norm1_rows(X):
            return (X + X.T) / 2
    raise ArithmeticError("the Lyapunov equation's doubling did not converge: the matrix is not "
                          "stable")


def eigvals(M) -> list:
    """Eigenvalues of a square :class:`mpmath.matrix`, in mpmath's order.

    Real and imaginary parts below ``10^(-digits/6)`` of the largest eigenvalue's modulus are
    set to exactly 0, so that a real eigenvalue comes back real and a zero one 0 at every
    precision alike. (A zero eigenvalue of multiplicity ``k`` without ``k`` eigenvectors, as
    the delay line of a filter with latency has, is computed as ``k`` values of the size of
    the working precision's ``k``-th root: the threshold covers ``k`` up to 5.)
    """
    m = mp()
    values = list(m.eig(matrix(M), left=False, right=False))
    scale = max([abs(v) for v in values] + [m.mpf(1)])
    tiny = scale * m.mpf(10) ** (-m.mpf(m.mp.dps) / 6)

    def clean(x):
        return m.mpf(0) if abs(x) <= tiny else x

    return [m.mpc(clean(m.re(v)), clean(m.im(v))) for v in values]


def sorted_poles(values) -> np.ndarray:
    """Rounded eigenvalues as a complex array, sorted by real then imaginary part."""
    return np.array(sorted((complex(to_float(v)) for v in values),
                           key=lambda c: (c.real, c.imag)))
