"""Elementary functions of the simulated world, the same bits on every machine.

The C library's ``exp``, ``log``, ``sin``, ``cos`` (and numpy's, which dispatch on the
processor's instruction set) are accurate to about an ulp, not correctly rounded, and not the
same code everywhere: glibc picks a variant by the processor's instructions (FMA or not) and
the variants differ in the last bit for a fraction of a per mille of arguments. The simulated
indenter's transitions, the coil's lag and the camera's noise would inherit that, and so would
the records, the envelope's figures and the build's report. The functions here use only what
IEEE 754 defines exactly: sums, products and quotients of doubles, correctly rounded one at a
time in an order fixed by the code, exact scalings by powers of two (``ldexp``, ``frexp``) and
``floor``, ``sqrt``. They agree with the exact value to within 3 ulps over the ranges the world
uses (``tests/test_elementary.py``, against mpmath), and with
``harness/runners/c/virco_elementary.h``, the same operations in C, bit for bit.

Every function takes a float or an array and returns the same: ``float`` in, ``float`` out.

* :func:`exp`: ``x = k ln2 + r`` (Cody and Waite, ``ln2`` in two parts), ``|r| <= ln2/2``, a
  Taylor polynomial of degree 14, scaled by ``2^k``;
* :func:`log`: ``x = m 2^e`` with ``sqrt(1/2) <= m < sqrt(2)``, ``log m = 2 atanh(s)``,
  ``s = (m - 1)/(m + 1)``, its odd series to ``s^23``;
* :func:`sin`, :func:`cos`: ``x = k pi/2 + r`` (``pi/2`` in three parts, exact products for
  ``|x| < 2^20 pi/2``), ``|r| <= pi/4``, Taylor to degree 17 and 18, the quadrant ``k mod 4``;
* :func:`sinh`, :func:`cosh` from :func:`exp` (``sinh``'s Taylor series below 1/2);
* :func:`atan`, :func:`atan2` (reduction by ``1/t`` and by ``pi/6``, the odd series);
  :func:`atanh` by its odd series below 1/2, from :func:`log` above;
* :class:`Gaussian`: standard normal draws by Box and Muller from a numpy generator's exact
  dyadic uniforms, with :func:`log`, :func:`sin`, :func:`cos` and ``sqrt``.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np

__all__ = ["exp", "log", "sin", "cos", "sinh", "cosh", "atan", "atan2", "atanh", "Gaussian",
           "PI"]

PI = 3.141592653589793
_LN2_HI = 6.93147180369123816490e-01   # the first 32 bits of ln 2: k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e+00
_PIO2_1 = 1.57079632673412561417e+00   # pi/2 in three parts of 33 bits each
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_INV_PIO2 = 6.36619772367581382433e-01
_SQRT_HALF = 0.7071067811865476
_SQRT3 = 1.7320508075688772
_TAN_PI12 = 0.2679491924311227         # tan(pi/12): above it atan reduces by pi/6
_PI_6 = 0.5235987755982989
_PI_2 = 1.5707963267948966

# 1/k! for the Taylor series, each the correctly rounded double (Fraction -> float rounds
# to nearest).
_INV_FACT = [float(Fraction(1, math.factorial(k))) for k in range(19)]


def _out(x, like):
    return float(x) if np.ndim(like) == 0 else x


def _poly(coefficients, x):
    """``sum c_k x^k`` by Horner's rule, from the highest degree down."""
    acc = np.full(np.shape(x), coefficients[-1])
    for c in coefficients[-2::-1]:
        acc = acc * x + c
    return acc


def exp(x):
    """``e^x``."""
    a = np.asarray(x, dtype=float)
    c = np.clip(np.where(np.isnan(a), 0.0, a), -760.0, 720.0)
    k = np.floor(c * _INV_LN2 + 0.5)
    r = (c - k * _LN2_HI) - k * _LN2_LO
    p = _poly(_INV_FACT[:15], r)
    with np.errstate(over="ignore", under="ignore"):
        out = np.ldexp(p, k.astype(np.int64))
    out = np.where(a > 720.0, np.inf, np.where(a < -760.0, 0.0, out))
    return _out(np.where(np.isnan(a), np.nan, out), x)


_LOG_SERIES = [2.0 / (2 * k + 1) for k in range(12)]


def log(x):
    """Natural logarithm (``-inf`` at 0, NaN below)."""
    a = np.asarray(x, dtype=float)
    ok = np.isfinite(a) & (a > 0.0)
    m, e = np.frexp(np.where(ok, a, 1.0))
    low = m < _SQRT_HALF
    m = np.where(low, m * 2.0, m)
    e = np.where(low, e - 1, e).astype(float)
    f = m - 1.0                      # exact (Sterbenz)
    s = f / (m + 1.0)
    z = s * s
    out = e * _LN2_HI + (s * _poly(_LOG_SERIES, z) + e * _LN2_LO)
    out = np.where(ok, out, np.where(a == 0.0, -np.inf, np.where(a == np.inf, np.inf,
                                                                    np.nan)))
    return _out(out, x)


_SIN_SERIES = [(-1.0) ** k * _INV_FACT[2 * k + 1] for k in range(9)]    # to r^17
_COS_SERIES = [(-1.0) ** k * _INV_FACT[2 * k] for k in range(10)]       # to r^18


def _reduce(a):
    """``(r, q)``: ``a = k pi/2 + r``, ``|r| <= pi/4`` (about), ``q = k mod 4``."""
    k = np.floor(a * _INV_PIO2 + 0.5)
    r = ((a - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    return r, np.mod(k, 4.0).astype(np.int64)


def _sin_cos(x):
    a = np.asarray(x, dtype=float)
    ok = np.isfinite(a)
    r, q = _reduce(np.where(ok, a, 0.0))
    z = r * r
    s = r * _poly(_SIN_SERIES, z)
    c = _poly(_COS_SERIES, z)
    sin_x = np.choose(q, [s, c, -s, -c])
    cos_x = np.choose(q, [c, -s, -c, s])
    return np.where(ok, sin_x, np.nan), np.where(ok, cos_x, np.nan)


def sin(x):
    """Sine (accurate for ``|x| < 1e6``)."""
    return _out(_sin_cos(x)[0], x)


def cos(x):
    """Cosine (accurate for ``|x| < 1e6``)."""
    return _out(_sin_cos(x)[1], x)


_SINH_SERIES = [_INV_FACT[2 * k + 1] for k in range(8)]                 # to x^15


def sinh(x):
    """Hyperbolic sine."""
    a = np.asarray(x, dtype=float)
    e = np.asarray(exp(np.abs(a)))
    big = np.copysign(0.5 * (e - 1.0 / e), a)
    small = a * _poly(_SINH_SERIES, a * a)
    return _out(np.where(np.abs(a) < 0.5, small, big), x)


def cosh(x):
    """Hyperbolic cosine."""
    e = np.asarray(exp(np.abs(np.asarray(x, dtype=float))))
    return _out(0.5 * (e + 1.0 / e), x)


_ATAN_SERIES = [(-1.0) ** k / (2 * k + 1) for k in range(15)]           # to t^29


def atan(x):
    """Arctangent."""
    a = np.asarray(x, dtype=float)
    t = np.abs(a)
    inverted = t > 1.0
    t = np.where(inverted, 1.0 / np.where(inverted, t, 1.0), t)
    shifted = t > _TAN_PI12
    t = np.where(shifted, (t * _SQRT3 - 1.0) / (t + _SQRT3), t)
    out = t * _poly(_ATAN_SERIES, t * t)
    out = np.where(shifted, out + _PI_6, out)
    out = np.where(inverted, _PI_2 - out, out)
    out = np.copysign(out, a)
    return _out(np.where(np.isnan(a), np.nan, out), x)


def atan2(y, x):
    """The angle of ``(x, y)`` in ``(-pi, pi]``."""
    yy, xx = np.broadcast_arrays(np.asarray(y, dtype=float), np.asarray(x, dtype=float))
    safe = np.where(xx == 0.0, 1.0, xx)
    base = np.asarray(atan(yy / safe))
    out = np.where(xx > 0.0, base,
                   np.where(xx < 0.0, np.where(yy >= 0.0, base + PI, base - PI),
                            np.where(yy > 0.0, _PI_2, np.where(yy < 0.0, -_PI_2, 0.0))))
    out = np.where(np.isnan(xx) | np.isnan(yy), np.nan, out)
    return float(out) if np.ndim(y) == 0 and np.ndim(x) == 0 else out


_ATANH_SERIES = [1.0 / (2 * k + 1) for k in range(29)]                  # to x^57


def atanh(x):
    """Inverse hyperbolic tangent: its odd series below 1/2, ``log((1 + x)/(1 - x))/2``
    above."""
    a = np.asarray(x, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        big = 0.5 * np.asarray(log((1.0 + a) / (1.0 - a)))
    small = a * _poly(_ATANH_SERIES, a * a)
    return _out(np.where(np.abs(a) < 0.5, small, big), x)


class Gaussian:
    """Standard normal draws from a numpy generator's uniforms, by Box and Muller.

    Draws ``2j`` and ``2j + 1`` come from the uniforms ``u1 = 1 - U_2j`` (in ``(0, 1]``) and
    ``u2 = U_{2j+1}``: ``sqrt(-2 log u1) cos(2 pi u2)`` and ``sqrt(-2 log u1) sin(2 pi u2)``.
    Each draw uses a fixed pair of uniforms, so the stream can be saved (:attr:`state`),
    restored and advanced by any count, and a run of ``n`` draws is the same whether drawn one
    at a time or at once.

    Parameters
    ----------
    seed
        What :func:`numpy.random.default_rng` takes.
    """

    def __init__(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self._spare: float | None = None

    @property
    def state(self) -> tuple:
        """The stream's position, for :meth:`restore`."""
        return self.rng.bit_generator.state, self._spare

    def restore(self, state: tuple) -> None:
        self.rng.bit_generator.state, self._spare = state[0], state[1]

    def draws(self, n: int) -> np.ndarray:
        """The next ``n`` draws."""
        out = np.empty(int(n))
        start = 0
        if n > 0 and self._spare is not None:
            out[0], self._spare, start = self._spare, None, 1
        pairs = (n - start + 1) // 2
        if pairs:
            u = self.rng.random((pairs, 2))
            radius = np.sqrt(-2.0 * np.asarray(log(1.0 - u[:, 0])))
            angle = (2.0 * PI) * u[:, 1]
            s, c = _sin_cos(angle)
            both = np.empty(2 * pairs)
            both[0::2] = radius * c
            both[1::2] = radius * s
            out[start:] = both[:n - start]
            if (n - start) % 2:
                self._spare = float(both[-1])
        return out

    def draw(self) -> float:
        """The next draw."""
        return float(self.draws(1)[0])
