"""Classical stability margins of the loop broken at the coil current.

The loop is cut between the firmware's command ``i_k`` and the current the coils carry: the
plant receives ``w_k`` while the firmware (observer included) runs on its own command. The
open-loop transfer function is

    L(z) = -H_current (z I - A_open)^-1 B_plant

(:class:`virco.design.loop.Loop`), so that the closed loop is ``1 + L(z) = 0`` and a coil gain
``g`` or a transport delay of ``d`` samples in the coil path give ``1 + g L(z) = 0`` and
``1 + z^-d L(z) = 0``. Cutting there and not also before the observer is what makes the margins
physical: the coil driver gain and ``K_e`` are what is uncertain, and the observer is fed the
command, not a measured current.

On the unit circle ``z = e^{j w Ts}``, ``0 < w <= pi/Ts``:

* gain margins: the closed loop is stable for coil gains ``g`` in ``(g_low, g_high)`` around 1,
  bounded by the critical gains ``1/|L|`` at the phase crossovers (``L`` real and negative).
  The free indenter is open-loop unstable, so the loop has a *lower* margin as well;
* phase margin: at each gain crossover ``|L| = 1``, ``PM_i = arg L + 180°``; the margin is the
  smallest ``|PM_i|``;
* delay margin: the smallest pure delay that brings a gain crossover onto -1,
  ``min_i (PM_i mod 360°) / w_i``, in seconds and in samples (fractional samples are read as
  ``z^-d`` on the unit circle).

The frequency axis is searched on a dense logarithmic grid and each crossing refined by
:func:`_bracketed_root` (bisection and secant; not scipy.optimize, whose import alone costs
``virco generate`` a quarter of a second: benchmarks/). That search runs in double precision
through LAPACK, whose last bits differ between machines; it only finds the crossings. Each is
then found again in :mod:`mpmath` from there, on the same double matrices taken exactly, and
every margin is computed from the exact crossings and rounded once
(:func:`virco.design.exact.rounded`): the margins are the same numbers on every machine
(docs/design.md, "Reproducible constants").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import exact
from .loop import PLANT_PARAMETERS, Loop, closed_loop
from .spectral import is_stable
from .synthesis import Design
from .threads import one_blas_thread

__all__ = ["Margins", "loop_response", "margins", "N_FREQUENCIES"]

#: Points of the logarithmic search grid on (0, pi/Ts]; lightly damped plant poles (damping
#: ratio 0.06 at K_Oo = 0.05 N/m) are still several points wide.
N_FREQUENCIES = 3000

#: Lowest frequency searched, as a fraction of pi/Ts. The loop has a double pole at z = 1 (a
#: single one with K_i = 0), so |L| grows without bound below it and no crossover lives there.
_W_MIN_FRACTION = 1e-6


def loop_response(loop: Loop, Ts: float, w) -> np.ndarray:
    """``L(e^{j w Ts})`` of one (unbatched) loop at the frequencies ``w`` [rad/s]."""
    if loop.A_open.ndim != 2:
        raise ValueError("loop_response takes one loop, not a batch")
    w = np.atleast_1d(np.asarray(w, dtype=float))
    z = np.exp(1j * w * Ts)
    M = z[:, None, None] * np.eye(loop.n) - loop.A_open
    X = np.linalg.solve(M, np.broadcast_to(loop.B_plant[:, None], (w.size, loop.n, 1)))[..., 0]
    with one_blas_thread():  # a (3000 x 8) product would wake OpenBLAS's threads to spin
        return -(X @ loop.H_current)


@dataclasses.dataclass(frozen=True)
class Margins:
    """Margins of one loop; ``None`` where a margin is unbounded or the loop is unstable.

    Attributes
    ----------
    K_Oo : float
        Oocyte stiffness [N/m].
    latency : int
        Camera latency [samples].
    factors : dict
        True plant parameters relative to the device's.
    stable : bool
        The closed loop (coil gain 1, no extra delay) is stable; margins are only defined then.
    gain_margin_high, gain_margin_low : float or None
        Coil gains at which the loop loses stability (``> 1`` and ``< 1``); ``None``: none.
    phase_margin : float or None
        [deg].
    gain_crossover : float or None
        The gain crossover (``|L| = 1``) at which the phase margin is measured [rad/s].
    delay_margin : float or None
        [s].
    delay_crossover : float or None
        Gain-crossover frequency that sets the delay margin [rad/s].
    Ts : float
        [s].
    """

    K_Oo: float
    latency: int
    factors: dict
    stable: bool
    gain_margin_high: float | None
    gain_margin_low: float | None
    phase_margin: float | None
    gain_crossover: float | None
    delay_margin: float | None
    delay_crossover: float | None
    Ts: float

    @property
    def delay_margin_samples(self) -> float | None:
        return None if self.delay_margin is None else self.delay_margin / self.Ts

    @staticmethod
    def _db(g: float | None) -> float | None:
        # In mpmath, correctly rounded: the C library's log10 may differ in its last bit.
        return None if g is None else exact.scalar(lambda mp: 20 * mp.log10(mp.mpf(g)))

    def to_json(self) -> dict:
        return {
            "K_Oo": self.K_Oo,
            "latency": self.latency,
            "factors": self.factors,
            "stable": self.stable,
            "gain_margin_high": self.gain_margin_high,
            "gain_margin_high_dB": self._db(self.gain_margin_high),
            "gain_margin_low": self.gain_margin_low,
            "gain_margin_low_dB": self._db(self.gain_margin_low),
            "phase_margin_deg": self.phase_margin,
            "gain_crossover_rad_s": self.gain_crossover,
            "delay_margin_s": self.delay_margin,
            "delay_margin_samples": self.delay_margin_samples,
            "delay_crossover_rad_s": self.delay_crossover,
        }

    def summary(self) -> str:
        """One line for the command line."""
        if not self.stable:
            return "closed loop unstable: no margins"

        def gm(g):
            return "none" if g is None else f"{self._db(g):+.1f} dB (x{g:.3g})"

        pm = "none" if self.phase_margin is None else (
            f"{self.phase_margin:.1f} deg at {self.gain_crossover:.1f} rad/s")
        dm = "none" if self.delay_margin is None else (
            f"{self.delay_margin * 1e3:.2f} ms = {self.delay_margin_samples:.2f} samples")
        return (f"gain margin {gm(self.gain_margin_high)} / {gm(self.gain_margin_low)}, "
                f"phase margin {pm}, delay margin {dm}")


def _bracketed_root(f, a: float, b: float, xtol: float = 1e-12, rtol: float = 1e-13) -> float:
    """A root of f in [a, b], where f changes sign: secant steps kept inside the bracket, a
    bisection whenever a step would not halve it, to |b - a| <= xtol + rtol |root|."""
    fa, fb = f(a), f(b)
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    if (fa < 0.0) == (fb < 0.0):
        raise ValueError("f does not change sign on the bracket")
    width = b - a
    for _ in range(200):
        m = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not (min(a, b) < m < max(a, b)) or abs(b - a) > 0.5 * width:
            m = 0.5 * (a + b)  # the secant is outside, or the bracket shrinks too slowly
        width = abs(b - a)
        fm = f(m)
        if fm == 0.0:
            return m
        if (fm < 0.0) == (fa < 0.0):
            a, fa = m, fm
        else:
            b, fb = m, fm
        if abs(b - a) <= xtol + rtol * abs(m):
            break
    return a if abs(fa) < abs(fb) else b


def _crossings(f, w: np.ndarray, values: np.ndarray) -> list[float]:
    """Roots of ``f`` bracketed by sign changes of ``values`` on the grid ``w``."""
    s = np.sign(values)
    out = []
    for k in np.flatnonzero(s[:-1] * s[1:] < 0):
        out.append(_bracketed_root(f, float(w[k]), float(w[k + 1])))
    out += [float(w[k]) for k in np.flatnonzero(values == 0.0)]
    return sorted(out)


def margins(design: Design, K_Oo: float = 0.0, factors=None, latency: int = 0) -> Margins:
    """Gain, phase and delay margins of one closed loop of :func:`virco.design.loop.closed_loop`.

    Parameters
    ----------
    design : Design
    K_Oo : float
        Oocyte stiffness [N/m].
    factors : array_like (4,), optional
        True plant parameters relative to the device's (default: nominal).
    latency : int
        Camera latency [samples].
    """
    loop = closed_loop(design, K_Oo, factors, latency)
    Ts = float(design.device.Ts)
    fac = np.ones(4) if factors is None else np.asarray(factors, dtype=float)
    case = dict(K_Oo=float(K_Oo), latency=int(latency),
                factors={p: float(v) for p, v in zip(PLANT_PARAMETERS, fac)}, Ts=Ts)
    stable = is_stable(loop.F)
    if not stable:
        return Margins(stable=False, gain_margin_high=None, gain_margin_low=None,
                       phase_margin=None, gain_crossover=None, delay_margin=None,
                       delay_crossover=None, **case)

    eye, A, B, H = np.eye(loop.n), loop.A_open, loop.B_plant, loop.H_current

    def L1(x: float) -> complex:
        # loop_response at one frequency, without the batch's broadcasting: the root searches
        # below evaluate it a few hundred times per loop, inside every virco generate.
        return complex(-(np.linalg.solve(np.exp(1j * x * Ts) * eye - A, B) @ H))

    w_nyq = math.pi / Ts
    w = np.geomspace(w_nyq * _W_MIN_FRACTION, w_nyq, N_FREQUENCIES)
    Lw = loop_response(loop, Ts, w)

    # Phase crossovers: L real and negative (Im L also vanishes where L is real positive:
    # those are no threat to a positive coil gain and are dropped, below); gain crossovers.
    phase = _crossings(lambda x: L1(x).imag, w, Lw.imag)
    gain = _crossings(lambda x: abs(L1(x)) - 1.0, w, np.abs(Lw) - 1.0)
    high, low, pm, pm_w, dm, dm_w = exact.rounded(lambda: _exact_margins(loop, Ts, phase, gain))
    return Margins(stable=True, gain_margin_high=high, gain_margin_low=low,
                   phase_margin=pm, gain_crossover=pm_w, delay_margin=dm,
                   delay_crossover=dm_w, **case)


def _exact_margins(loop: Loop, Ts: float, phase: list[float], gain: list[float]) -> tuple:
    """``(high, low, pm, pm_w, dm, dm_w)`` of the module notes, in :mod:`mpmath`: each crossing
    found again by the secant method from its double estimate, on ``L`` of the loop's double
    matrices taken exactly."""
    m = exact.mp()
    A = exact.matrix(loop.A_open)
    B = exact.matrix(loop.B_plant)
    H = [m.mpf(float(h)) for h in loop.H_current]
    n = A.rows
    T = m.mpf(Ts)

    def L(x):
        M = m.expj(x * T) * m.eye(n) - A
        X = m.lu_solve(M, B)
        return -m.fsum(H[i] * X[i] for i in range(n))

    def root(f, x0: float):
        # The double search's crossing is within ~1e-13 of the exact one: bracketed within
        # +-2^-27 of it, Illinois' method cannot leave the bracket. Without a sign change there
        # (a crossing the grid only grazed) the secant method from the estimate; if that does
        # not settle either, the estimate itself (a double, taken exactly).
        x0 = m.mpf(x0)
        d = x0 * m.mpf(2) ** -27
        for start, solver in (((x0 - d, x0 + d), "illinois"), ((x0, x0 + d), "secant")):
            try:
                return m.findroot(f, start, solver=solver)
            except (ValueError, ZeroDivisionError):
                continue
        return x0

    critical = []
    for x0 in phase:
        wc = root(lambda x: m.im(L(x)), x0)
        v = L(wc)
        if m.re(v) < 0:
            critical.append(1 / abs(v))
    # At w = pi/Ts, L is real: a negative value there is a phase crossover too.
    v = m.re(L(m.pi / T))
    if v < 0:
        critical.append(1 / abs(v))
    high = min((g for g in critical if g > 1), default=None)
    low = max((g for g in critical if g < 1), default=None)

    pm, pm_w, dm, dm_w = None, None, None, None
    for x0 in gain:
        wc = root(lambda x: abs(L(x)) - 1, x0)
        phi = m.degrees(m.arg(L(wc))) + 180
        phi = _wrap(phi + 180, 360) - 180             # wrapped to [-180, 180)
        if pm is None or abs(phi) < abs(pm):
            pm, pm_w = phi, wc
        delay = m.radians(_wrap(phi, 360)) / wc
        if dm is None or delay < dm:
            dm, dm_w = delay, wc
    return high, low, pm, pm_w, dm, dm_w


def _wrap(x, period):
    """``x mod period`` in ``[0, period)``."""
    r = x - period * exact.mp().floor(x / period)
    return r if r < period else r - period
