"""Identification of the free indenter from its unstable free response (Section II, Fig. 2).

With no oocyte and no current, eq. (3) is ``m x'' + K_v x' + K_m (x - x_u) = 0``. Sampled every
``Ts`` its solution satisfies *exactly* the recursion

    x_{k+2} = c1 x_{k+1} + c0 x_k + beta,     z^2 - c1 z - c0 = (z - e^{p1 Ts})(z - e^{p2 Ts})

whatever the initial state, so a linear least-squares fit of ``(c1, c0, beta)`` on the camera's
readings gives the two plant poles ``p1, p2`` without knowing ``x_u`` or the initial velocity;
with the weighed mass, ``K_v = -m (p1 + p2)`` and ``K_m = m p1 p2``. This is how the paper
identifies ``K_v`` and ``K_m``.

The parameters and their intervals come from a nonlinear fit of the exact solution, started
from the recursion fit's poles:

Free response (Fig. 2): ``K_v``, ``K_m`` and ``x_u``
    The controller holds the indenter, is switched off, and the indenter runs away from its
    unstable equilibrium under a held current ``i_f`` (normally 0). With
    ``x_eq = x_u + K_e i_f / K_m`` and ``p_{1,2} = (-a1 ± sqrt(a1² - 4 a0))/2``,
    ``a1 = K_v/m``, ``a0 = K_m/m``, the exact solution of eq. (3) from ``(e0, v0)`` at the first
    frame is

        x(τ) = x_eq + [(v0 - p2 e0) e^{p1 τ} - (v0 - p1 e0) e^{p2 τ}] / (p1 - p2).

    :func:`fit_free` fits ``(a1, a0, x_eq, e0, v0)`` to the readings by nonlinear least squares
    (:func:`scipy.optimize.least_squares`, Levenberg-Marquardt, analytic Jacobian), started from
    the linear recursion fit of :func:`virco.design.free_response.fit_free_response` (its two poles;
    the linear parameters from a linear least-squares fit at those poles). ``e0`` and ``v0`` are
    fitted, not assumed (the controller leaves the indenter with a small velocity). Given
    ``x_u`` (``--x-u``, from the paper's current-averaging procedure) and ``i_f = 0``, ``x_eq`` is
    fixed to it.

Recording a good free response
    Release the indenter at least 200 µm from ``x_u`` (the stable mode, which carries ``K_v``, has
    about 0.3x the release offset as amplitude and must span many pixels) and record until it is
    2 mm from ``x_u`` (about 0.4 s for Table I). For ``K_e``, hold at least two currents (e.g.
    ±0.05 and ±0.1 A) for 0.2 s each from near ``x_u``, the controller recatching in between.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.optimize

from .estimate import Estimate, estimate
from .records import Record, RecordError, basename

__all__ = ["FreeResponseFit", "fit_free_response", "FreeFit", "fit_free", "MIN_FREE_SAMPLES",
           "MIN_DIVERGENCE", "camera_noise"]

#: Fewest frames of a free response: the fit has 5 parameters, and the stable mode (60 ms time
#: constant for Table I) must be seen to decay, which takes 100 ms at 1 ms frames.
MIN_FREE_SAMPLES = 100
#: A free response must end at least this far from its first reading [m] (40 pixels of 0.5 µm),
#: and there at its farthest: closer, the unstable mode is not separated from quantisation, and
#: a stuck indenter would pass for one; an oscillating (stable) one does not end at its
#: farthest.
MIN_DIVERGENCE = 20e-6
_UM = 1e-6  # the fits work in µm about the first reading: numbers of order 1 to 1e3


@dataclasses.dataclass(frozen=True)
class FreeResponseFit:
    """Poles of a free response and the parameters they imply (SI units).

    Attributes
    ----------
    poles : ndarray (2,)
        Continuous poles [1/s], unstable one first.
    rate : float
        The divergence rate, the unstable pole [1/s].
    rate_std : float
        Its least-squares standard error [1/s] (white residuals assumed).
    K_m, K_v : float or None
        ``m p1 p2`` [N/m] and ``-m (p1 + p2)`` [N*s/m] when the mass was given and the stable
        pole was resolved (``poles[1]`` is NaN when it was not).
    x_eq : float
        Equilibrium ``beta / (1 - c1 - c0)`` [m], an estimate of ``x_u``.
    n : int
        Samples used.
    """

    poles: np.ndarray
    rate: float
    rate_std: float
    K_m: float | None
    K_v: float | None
    x_eq: float
    n: int


def fit_free_response(x, Ts: float, m: float | None = None) -> FreeResponseFit:
    """Fit the sampled free response ``x`` [m] (period ``Ts`` [s], held current zero).

    Raises
    ------
    ValueError
        With fewer than 10 samples, or when the fitted poles are not real (not a free response
        of the unstable spring).
    """
    x = np.asarray(x, dtype=float).ravel()
    if x.size < 10:
        raise ValueError(f"need at least 10 samples of the free response, got {x.size}")
    # Work in µm about the first reading: the regressors are then of order 1 to 1e3, not 1e-5.
    scale = 1e-6
    y = (x - x[0]) / scale
    X = np.column_stack([y[1:-1], y[:-2], np.ones(y.size - 2)])
    target = y[2:]
    coef, *_ = np.linalg.lstsq(X, target, rcond=None)
    c1, c0, beta = coef
    disc = c1 * c1 + 4.0 * c0
    if disc <= 0.0:
        raise ValueError(f"fitted discrete poles are complex (c1 = {c1!r}, c0 = {c0!r})")
    root = math.sqrt(disc)
    z = np.array([(c1 + root) / 2.0, (c1 - root) / 2.0])
    if z[0] <= 1.0:
        raise ValueError(f"fitted discrete poles {z}: no unstable pole")
    # Camera noise mostly blurs the fast stable mode (it leaves only small second differences);
    # a non-positive root means that mode is not resolved, and the parameters it implies are not.
    poles = np.array([math.log(z[0]), math.log(z[1]) if z[1] > 0.0 else math.nan]) / Ts
    resid = target - X @ coef
    dof = max(target.size - 3, 1)
    cov = float(resid @ resid) / dof * np.linalg.inv(X.T @ X)
    # Delta method: rate = ln(z_u)/Ts with z_u = (c1 + sqrt(c1^2 + 4 c0))/2.
    g = np.array([(1.0 + c1 / root) / 2.0, 1.0 / root, 0.0]) / (z[0] * Ts)
    rate_std = float(math.sqrt(max(g @ cov @ g, 0.0)))
    K_m = K_v = None
    if m is not None and math.isfinite(poles[1]):
        K_m = float(m * poles[0] * poles[1])
        K_v = float(-m * (poles[0] + poles[1]))
    x_eq = x[0] + scale * beta / (1.0 - c1 - c0)
    return FreeResponseFit(poles=poles, rate=float(poles[0]), rate_std=rate_std, K_m=K_m,
                           K_v=K_v, x_eq=float(x_eq), n=int(x.size))


# -- the nonlinear fit of the exact solution ----------------------------------------------------


def _poles(a1: float, a0: float) -> tuple[complex, complex]:
    d = complex(a1 * a1 - 4.0 * a0) ** 0.5
    return (-a1 + d) / 2.0, (-a1 - d) / 2.0


def _free_response(theta, tau, x_eq_fixed):
    """Model [µm] and Jacobian of the exact solution at times ``tau`` [s]."""
    a1, a0 = theta[0], theta[1]
    if x_eq_fixed is None:
        x_eq, e0, v0 = theta[2], theta[3], theta[4]
    else:
        x_eq, (e0, v0) = x_eq_fixed, theta[2:4]
    p1, p2 = _poles(a1, a0)
    D = p1 - p2
    if abs(D) < 1e-12 or (p1.real * tau[-1]) > 600.0:
        return None, None  # degenerate or overflowing trial point: rejected by the caller
    e1, e2 = np.exp(p1 * tau), np.exp(p2 * tau)
    A, B = v0 - p2 * e0, v0 - p1 * e0
    core = (A * e1 - B * e2) / D
    x = x_eq + core.real
    dp1 = (A * tau * e1 + e0 * e2) / D - core / D
    dp2 = (-e0 * e1 - B * tau * e2) / D + core / D
    # dD/da1 = a1/D, dD/da0 = -2/D with D = p1 - p2 = sqrt(a1^2 - 4 a0).
    dx_da1 = dp1 * (-1.0 + a1 / D) / 2.0 + dp2 * (-1.0 - a1 / D) / 2.0
    dx_da0 = dp1 * (-1.0 / D) + dp2 * (1.0 / D)
    cols = [dx_da1.real, dx_da0.real]
    if x_eq_fixed is None:
        cols.append(np.ones_like(tau))
    cols += [((-p2 * e1 + p1 * e2) / D).real, ((e1 - e2) / D).real]
    return x, np.column_stack(cols)


def _linear_start(y, tau, p1, p2, x_eq_fixed):
    """(x_eq, e0, v0) by linear least squares at fixed real poles (x_eq given or fitted)."""
    E = np.column_stack([np.exp(p1 * tau), np.exp(p2 * tau)])
    if x_eq_fixed is None:
        coef, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(tau), E]), y, rcond=None)
        x_eq, c1, c2 = coef
    else:
        (c1, c2), *_ = np.linalg.lstsq(E, y - x_eq_fixed, rcond=None)
        x_eq = x_eq_fixed
    return x_eq, c1 + c2, p1 * c1 + p2 * c2


@dataclasses.dataclass(frozen=True)
class FreeFit:
    """Result of :func:`fit_free`.

    Attributes
    ----------
    K_v, K_m, x_eq : Estimate
        ``x_eq`` is the equilibrium under the held current (``x_u`` when it is 0); its source
        says "given" when it was fixed.
    poles : ndarray (2,)
        Continuous poles of the fitted free indenter [1/s], unstable first.
    i_held : float
        Current held during the record [A].
    cov : ndarray (2, 2) or (3, 3)
        Covariance of ``(K_v/m, K_m/m[, x_eq])`` in ``(1/s, 1/s², m)``.
    e0, v0 : float
        Fitted initial deviation from ``x_eq`` [m] and velocity [m/s] at the first frame.
    n, dof : int
        Frames used and residual degrees of freedom.
    residual_rms : float
        RMS of the fit residuals [m] (≈ sqrt(noise² + pixel²/12) for a good fit).
    start : tuple
        The initial guess ``(a1, a0)`` [1/s, 1/s²].
    start_method : str
        Where it came from (normally the linear recursion fit's poles).
    rate : Estimate
        The divergence rate, the unstable pole ``p1`` [1/s], with its interval (delta method on
        ``(K_v/m, K_m/m)``).
    """

    K_v: Estimate
    K_m: Estimate
    x_eq: Estimate
    poles: np.ndarray
    i_held: float
    cov: np.ndarray
    e0: float
    v0: float
    n: int
    dof: int
    residual_rms: float
    start: tuple
    start_method: str
    source: str
    rate: Estimate


def _held_current(record: Record) -> float:
    if record.i is None:
        return 0.0
    bad = np.flatnonzero(record.i != record.i[0])
    if bad.size:
        k = int(bad[0])
        raise RecordError(f"{record.source}: {record.where(k)}, column i: i = {record.i[k]!r} A "
                          f"after {record.i[0]!r} A breaks the rule: a free response is recorded "
                          f"under one held current (column i constant)")
    return float(record.i[0])


def fit_free(record: Record, m: float, x_u: float | None = None) -> FreeFit:
    """Fit ``K_v``, ``K_m`` and the equilibrium to a free response (see the module notes).

    Parameters
    ----------
    record : Record
        Columns ``t, x`` (and optionally ``i``, constant).
    m : float
        Indenter mass [kg].
    x_u : float, optional
        Known unstable equilibrium [m]; fixes ``x_eq`` when the held current is 0.

    Raises
    ------
    RecordError
        Too short, a varying held current, or no divergence (the readings do not run away, or
        the fitted spring is not unstable).
    """
    src = record.source
    if record.n < MIN_FREE_SAMPLES:
        raise RecordError(f"{src}: too short: {record.n} frames, a free response needs at least "
                          f"{MIN_FREE_SAMPLES} (the stable mode must be seen to decay)")
    i_f = _held_current(record)
    # Model-free first: a run-away ends at its farthest reading from the start (to within a
    # percent, or 1 µm of camera error), far enough to be seen; an oscillation does not.
    dist = np.abs(record.x - record.x[0])
    far, end = float(dist.max()), float(dist[-1])
    if far < MIN_DIVERGENCE or end < far - max(1e-6, 0.01 * far):
        raise RecordError(f"{src}: no divergence: the readings run at most {far * 1e6:.3g} µm "
                          f"from the first and end {end * 1e6:.3g} µm from it; a free response "
                          f"of the unstable indenter runs away: its last reading is its "
                          f"farthest, at least {MIN_DIVERGENCE * 1e6:g} µm from the first "
                          f"(record until it reaches the dish edge)")
    x_ref = float(record.x[0])
    y = (record.x - x_ref) / _UM
    tau = record.t - record.t[0]
    fixed = None if (x_u is None or i_f != 0.0) else (x_u - x_ref) / _UM

    # Initial guess: the poles of the linear recursion fit.
    start_method = "linear recursion fit"
    try:
        lin = fit_free_response(record.x, record.Ts, m)
        p_u, p_s = float(lin.poles[0]), float(lin.poles[1])
    except ValueError:
        p_u = p_s = math.nan
    if not (math.isfinite(p_u) and p_u > 0.0):
        # The recursion fit failed: the log-slope of the last half of the run away.
        late = slice(record.n // 2, None)
        dev = np.abs(y[late] - y[late][0]) + 1.0
        p_u = max(float(np.polyfit(tau[late], np.log(dev), 1)[0]), 1.0)
        start_method = "log-slope of the run away (the linear recursion fit failed)"
    if not (math.isfinite(p_s) and p_s < 0.0):
        p_s = -2.0 * p_u  # the stable mode is unresolved by the recursion: any faster decay
        start_method += ", stable pole unresolved by it (started at -2 p_u)"
    start = (-(p_u + p_s), p_u * p_s)
    lin0 = _linear_start(y, tau, p_u, p_s, fixed)
    theta0 = np.array([*start, *(lin0 if fixed is None else lin0[1:])])

    def residual(theta):
        x, _ = _free_response(theta, tau, fixed)
        return np.full(tau.size, 1e6) if x is None else x - y

    def jacobian(theta):
        _, J = _free_response(theta, tau, fixed)
        return np.zeros((tau.size, theta.size)) if J is None else J

    sol = scipy.optimize.least_squares(residual, theta0, jac=jacobian, method="lm",
                                       x_scale="jac", xtol=1e-12, ftol=1e-12, gtol=1e-12,
                                       max_nfev=2000)
    theta = sol.x
    a1, a0 = float(theta[0]), float(theta[1])
    if not a0 < 0.0:
        raise RecordError(f"{src}: no divergence: the best fit of eq. (3) has K_m = {m * a0:.4g} "
                          f"N/m >= 0 (a stable spring); this is not the free response of the "
                          f"unstable indenter")
    x_fit, J = _free_response(theta, tau, fixed)
    r = x_fit - y
    p = theta.size
    dof = tau.size - p
    s2 = float(r @ r) / dof
    cov = s2 * np.linalg.inv(J.T @ J)
    n_keep = 2 if fixed is not None else 3
    cov_a = cov[:n_keep, :n_keep].copy()
    if fixed is None:
        cov_a[2, :] *= _UM
        cov_a[:, 2] *= _UM
    p1, p2 = (z.real for z in _poles(a1, a0))
    x_eq = x_ref + _UM * (theta[2] if fixed is None else fixed)
    e0, v0 = (theta[3], theta[4]) if fixed is None else (theta[2], theta[3])
    name = f"free response {basename(src)}"
    sd = np.sqrt(np.diag(cov))
    # p1 = (-a1 + sqrt(a1^2 - 4 a0))/2: its gradient in (a1, a0) for the delta method.
    root = math.sqrt(a1 * a1 - 4.0 * a0)
    g = np.array([(-1.0 + a1 / root) / 2.0, -1.0 / root])
    return FreeFit(
        K_v=estimate("K_v", m * a1, m * sd[0], dof, "N*s/m", name),
        K_m=estimate("K_m", m * a0, m * sd[1], dof, "N/m", name),
        x_eq=(estimate("x_eq", x_eq, _UM * sd[2], dof, "m", name) if fixed is None else
              estimate("x_eq", x_eq, 0.0, dof, "m", "given (--x-u)")),
        poles=np.array([p1, p2]), i_held=i_f, cov=cov_a, e0=float(e0) * _UM,
        v0=float(v0) * _UM, n=record.n, dof=dof, residual_rms=math.sqrt(float(r @ r) / r.size)
        * _UM, start=start, start_method=start_method, source=name,
        rate=estimate("p1", p1, math.sqrt(max(float(g @ cov[:2, :2] @ g), 0.0)), dof, "1/s",
                      name))


def camera_noise(free: FreeFit) -> Estimate:
    """The camera noise the free response shows: ``sigma = sqrt(RSS/dof)`` of its fit [m].

    The fit's residual is the reading error: the tracker's sub-pixel noise and the pixel
    quantisation together (``sqrt(noise² + pixel²/12)`` when the indenter crosses pixels fast,
    as it does running away). This is the ``[force] sigma_camera`` the ES-LKF assumes
    (docs/design.md, "The ES-LKF"). Its standard error is ``sigma/sqrt(2 dof)`` (chi-square,
    white residuals).
    """
    sigma = free.residual_rms * math.sqrt(free.n / max(free.dof, 1))
    return estimate("sigma_camera", sigma, sigma / math.sqrt(2.0 * max(free.dof, 1)), free.dof,
                    "m", f"residual of {free.source}; the ES-LKF's [force] sigma_camera")
