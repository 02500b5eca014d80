"""Identification of the indenter's plant parameters from recorded experiments (Section II).

Without oocyte, eq. (3) is ``m x'' + K_v x' + K_m (x - x_u) = K_e i``. The mass ``m`` comes from
the balance; the motion then determines the m-relative parameters ``K_v/m``, ``K_m/m``, ``K_e/m``.

Free response (Fig. 2): ``K_v``, ``K_m`` and ``x_u``
    The controller holds the indenter, is switched off, and the indenter runs away from its
    unstable equilibrium under a held current ``i_f`` (normally 0). With
    ``x_eq = x_u + K_e i_f / K_m`` and ``p_{1,2} = (-a1 ± sqrt(a1² - 4 a0))/2``,
    ``a1 = K_v/m``, ``a0 = K_m/m``, the exact solution of eq. (3) from ``(e0, v0)`` at the first
    frame is

        x(τ) = x_eq + [(v0 - p2 e0) e^{p1 τ} - (v0 - p1 e0) e^{p2 τ}] / (p1 - p2).

    :func:`fit_free` fits ``(a1, a0, x_eq, e0, v0)`` to the readings by nonlinear least squares
    (:func:`scipy.optimize.least_squares`, Levenberg-Marquardt, analytic Jacobian), started from
    the linear recursion fit of :func:`virco.harness.identify.fit_free_response` (its two poles;
    the linear parameters from a linear least-squares fit at those poles). ``e0`` and ``v0`` are
    fitted, not assumed (the controller leaves the indenter with a small velocity). Given
    ``x_u`` (``--x_u``, from the paper's current-averaging procedure) and ``i_f = 0``, ``x_eq`` is
    fixed to it.

Constant-current steps: ``K_e`` (the paper's unknown-input approach)
    The paper estimates the electromagnetic force ``F_elec = K_e i`` of a held current with an
    unknown-input observer built on the identified ``m, K_v, K_m``. :func:`fit_steps` does the
    batch equivalent: within each segment ``j`` of the record where the current is held at
    ``i_j`` (at least :data:`MIN_SEGMENT` frames), the unknown input is a constant force and the
    motion is exactly ``x = x_eq_j + c1_j e^{p1 τ} + c2_j e^{p2 τ}`` with the poles known. The
    force balance at the segment's equilibrium, ``K_m (x_eq_j - x_u) = K_e i_j``, ties the
    segments together: one linear least-squares problem in ``x_u``, ``κ = K_e/K_m`` and the
    ``2 n_seg`` segment constants gives ``K_e = κ K_m``. Frames between the segments (the
    controller recatching the indenter) are not used. Per-segment constants keep the unstable
    mode from compounding across the record, so the record may be of any length.

Confidence intervals (95 %, two-sided)
    Linearised least squares: covariance ``s² (JᵀJ)⁻¹`` with the Jacobian ``J`` at the optimum
    and the residual variance ``s² = RSS/(n - p)``, half-width ``t_{0.975, n-p} σ`` (Student). For
    ``K_e`` (and ``x_u`` from a held current) the uncertainty of the ``K_v, K_m`` it was computed
    with is propagated (delta method, gradient by central differences) and added. The mass is
    taken as exact: its own uncertainty scales every parameter alike. Assumed: white, zero-mean
    reading errors. Pixel quantisation (0.5 µm, with 0.05 µm of sub-pixel noise) is not white
    where the indenter creeps across a pixel in many frames, right after the release, where the
    information on ``K_v`` lies. Measured on 200 simulated pairs of records (the simulation of
    ``tests/test_identify.py``): released 200 µm from ``x_u`` and recorded to 2 mm, each interval
    covers the truth in 94-95 % of them, as stated; released 100 µm away, in 91-93 %.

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
import scipy.stats

from .device import Device
from .records import Record, RecordError

__all__ = ["Estimate", "FreeFit", "StepsFit", "Identification", "CONFIDENCE", "MIN_FREE_SAMPLES",
           "MIN_DIVERGENCE", "MIN_SEGMENT", "PRECISION_WARNING", "fit_free", "fit_steps",
           "segments", "identify", "identify_files", "device_file_text"]

#: Level of the confidence intervals.
CONFIDENCE = 0.95
#: Fewest frames of a free response: the fit has 5 parameters, and the stable mode (60 ms time
#: constant for Table I) must be seen to decay, which takes 100 ms at 1 ms frames.
MIN_FREE_SAMPLES = 100
#: A free response must end at least this far from its first reading [m] (40 pixels of 0.5 µm),
#: and there at its farthest: closer, the unstable mode is not separated from quantisation, and
#: a stuck indenter would pass for one; an oscillating (stable) one does not end at its
#: farthest.
MIN_DIVERGENCE = 20e-6
#: Fewest frames of a held-current segment of a steps record: as for the free response, the three
#: functions of a segment (offset and the two modes) must be told apart.
MIN_SEGMENT = 50
#: Relative CI half-width above which the result carries a warning to record again.
PRECISION_WARNING = 0.03

_UM = 1e-6  # the fits work in µm about the first reading: numbers of order 1 to 1e3


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One identified value with its 95 % confidence interval (SI units).

    ``std`` is 0 for a value that was given (mass, ``--x_u``) or taken from the base device.
    """

    name: str
    value: float
    std: float
    half_width: float
    unit: str
    source: str

    @property
    def interval(self) -> tuple[float, float]:
        return (self.value - self.half_width, self.value + self.half_width)

    @property
    def relative(self) -> float:
        """Half-width over |value| (inf for a zero value)."""
        return self.half_width / abs(self.value) if self.value != 0.0 else math.inf

    def covers(self, truth: float) -> bool:
        lo, hi = self.interval
        return lo <= truth <= hi

    def format(self) -> str:
        if self.half_width == 0.0:
            return f"{self.name:<4} = {self.value:.6g} {self.unit}  ({self.source})"
        lo, hi = self.interval
        # A position's relative error means nothing: its origin is the camera's.
        rel = "" if self.unit == "m" else f" = ±{self.relative * 100:.2f} %"
        return (f"{self.name:<4} = {self.value:.6g} {self.unit} ± {self.half_width:.3g}{rel}  "
                f"(95 % CI [{lo:.6g}, {hi:.6g}]; {self.source})")

    def to_json(self) -> dict:
        return {"value": self.value, "std": self.std, "ci95": list(self.interval),
                "unit": self.unit, "source": self.source}


def _estimate(name, value, std, dof, unit, source) -> Estimate:
    t = float(scipy.stats.t.ppf(0.5 + CONFIDENCE / 2.0, max(dof, 1))) if std > 0 else 0.0
    return Estimate(name, float(value), float(std), t * float(std), unit, source)


# -- free response ---------------------------------------------------------------------------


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

    # Initial guess: the poles of the linear recursion fit. Imported here: the harness builds on
    # the design package, not the other way round, and this is its only use.
    from ..harness.identify import fit_free_response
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
    name = f"free response {_basename(src)}"
    sd = np.sqrt(np.diag(cov))
    return FreeFit(
        K_v=_estimate("K_v", m * a1, m * sd[0], dof, "N*s/m", name),
        K_m=_estimate("K_m", m * a0, m * sd[1], dof, "N/m", name),
        x_eq=(_estimate("x_eq", x_eq, _UM * sd[2], dof, "m", name) if fixed is None else
              _estimate("x_eq", x_eq, 0.0, dof, "m", "given (--x_u)")),
        poles=np.array([p1, p2]), i_held=i_f, cov=cov_a, e0=float(e0) * _UM,
        v0=float(v0) * _UM, n=record.n, dof=dof, residual_rms=math.sqrt(float(r @ r) / r.size)
        * _UM, start=start, start_method=start_method, source=name)


# -- constant-current steps ------------------------------------------------------------------


def segments(i: np.ndarray, min_length: int = MIN_SEGMENT) -> list[tuple[int, int]]:
    """Runs ``[a, b)`` of frames holding exactly one current, at least ``min_length`` long.

    Frame k's current is held until frame k+1, so the readings ``a .. b`` (``b`` included when it
    exists) follow the motion under it; the runs returned are of currents, ``[a, b)``.
    """
    out = []
    a = 0
    n = i.size
    for k in range(1, n + 1):
        if k == n or i[k] != i[a]:
            if k - a >= min_length:
                out.append((a, k))
            a = k
    return out


@dataclasses.dataclass(frozen=True)
class StepsFit:
    """Result of :func:`fit_steps`.

    Attributes
    ----------
    K_e : Estimate
    x_u : Estimate
        The unstable equilibrium the steps imply (a cross-check of the free response's; "given"
        when ``x_u`` was fixed).
    currents : list of float
        Held current of each segment used [A].
    segments : list of (int, int)
        Their frame ranges ``[a, b)``.
    n, dof : int
        Readings used and residual degrees of freedom.
    residual_rms : float
        [m].
    """

    K_e: Estimate
    x_u: Estimate
    currents: list
    segments: list
    n: int
    dof: int
    residual_rms: float
    source: str


def _steps_solve(rec: Record, runs, a1: float, a0: float, x_u_fixed):
    """Linear LS of the steps model at given ``(a1, a0)``: (coef, cov, residuals, dof).

    Unknowns, in order: ``x_u`` [µm about the first reading] (unless fixed), ``κ`` [µm/A], then
    ``c1_j, c2_j`` [µm] per segment.
    """
    p1, p2 = (z.real for z in _poles(a1, a0))
    x_ref = float(rec.x[0])
    rows, ys = [], []
    n_seg = len(runs)
    for j, (a, b) in enumerate(runs):
        stop = min(b + 1, rec.n)  # reading b closes the last held interval
        tau = rec.t[a:stop] - rec.t[a]
        block = np.zeros((tau.size, 2 + 2 * n_seg))
        block[:, 0] = 1.0
        block[:, 1] = rec.i[a]
        block[:, 2 + 2 * j] = np.exp(p1 * tau)
        block[:, 3 + 2 * j] = np.exp(p2 * tau)
        rows.append(block)
        ys.append((rec.x[a:stop] - x_ref) / _UM)
    X = np.vstack(rows)
    y = np.concatenate(ys)
    if x_u_fixed is not None:
        y = y - (x_u_fixed - x_ref) / _UM
        X = X[:, 1:]
    scale = np.linalg.norm(X, axis=0)
    coef_s, *_ = np.linalg.lstsq(X / scale, y, rcond=None)
    coef = coef_s / scale
    r = X @ coef - y
    dof = y.size - X.shape[1]
    s2 = float(r @ r) / dof
    G = np.linalg.inv((X / scale).T @ (X / scale))
    cov = s2 * G / np.outer(scale, scale)
    if x_u_fixed is not None:  # put a zero x_u entry back, so indices are the same either way
        coef = np.concatenate([[(x_u_fixed - x_ref) / _UM], coef])
        cov = np.pad(cov, ((1, 0), (1, 0)))
    return coef, cov, r, dof


def fit_steps(record: Record, m: float, free: FreeFit, x_u: float | None = None) -> StepsFit:
    """Estimate ``K_e`` from held-current segments with ``m, K_v, K_m`` known (module notes).

    Parameters
    ----------
    record : Record
        Columns ``t, x, i``.
    m : float
        Indenter mass [kg].
    free : FreeFit
        Gives ``K_v, K_m`` and their covariance (propagated into ``K_e``'s interval).
    x_u : float, optional
        Known unstable equilibrium [m], fixed in the fit.

    Raises
    ------
    RecordError
        No column ``i``; fewer than two distinct held currents in segments of
        :data:`MIN_SEGMENT` frames; a fitted ``K_e <= 0``.
    """
    src = record.source
    if record.i is None:
        raise RecordError(f"{src}: missing column 'i' [A]: a steps record needs t, x, i")
    runs = segments(record.i)
    currents = sorted({float(record.i[a]) for a, _ in runs})
    if len(currents) < 2:
        found = ", ".join(f"{c:g} A" for c in currents) or "none"
        raise RecordError(f"{src}: too short: a steps record needs held currents of at least two "
                          f"distinct values, each held for at least {MIN_SEGMENT} frames (found: "
                          f"{found})")
    a1 = free.K_v.value / m
    a0 = free.K_m.value / m

    def solve(b1, b0):
        coef, cov, r, dof = _steps_solve(record, runs, b1, b0, x_u)
        K_e = coef[1] * _UM * m * b0  # K_e = κ K_m
        xu = float(record.x[0]) + _UM * coef[0]
        return K_e, xu, coef, cov, r, dof

    K_e, xu, coef, cov, r, dof = solve(a1, a0)
    if not K_e > 0.0:
        raise RecordError(f"{src}: the held currents move the equilibrium the wrong way: fitted "
                          f"K_e = {K_e:.4g} N/A <= 0 (is column i's sign the coils' convention?)")
    # Delta method for the (a1, a0) of the free fit: central differences, steps a thousandth
    # of their standard deviations (linear regime, far above rounding).
    sd = np.sqrt(np.diag(free.cov))[:2]
    grad = np.zeros((2, 2))  # d(K_e, x_u)/d(a1, a0)
    for j in range(2):
        h = 1e-3 * sd[j]
        d = np.zeros(2)
        d[j] = h
        hi, lo = solve(a1 + d[0], a0 + d[1]), solve(a1 - d[0], a0 - d[1])
        grad[:, j] = [(hi[0] - lo[0]) / (2 * h), (hi[1] - lo[1]) / (2 * h)]
    ca = free.cov[:2, :2]
    var_Ke = (_UM * m * a0) ** 2 * cov[1, 1] + grad[0] @ ca @ grad[0]
    var_xu = _UM ** 2 * cov[0, 0] + grad[1] @ ca @ grad[1]
    name = f"steps {_basename(src)}"
    n = sum(min(b + 1, record.n) - a for a, b in runs)
    return StepsFit(
        K_e=_estimate("K_e", K_e, math.sqrt(var_Ke), dof, "N/A", name + " with K_v, K_m"),
        x_u=(_estimate("x_u", xu, math.sqrt(var_xu), dof, "m", name) if x_u is None else
             _estimate("x_u", xu, 0.0, dof, "m", "given (--x_u)")),
        currents=currents, segments=runs, n=n, dof=dof,
        residual_rms=_UM * math.sqrt(float(r @ r) / r.size), source=name)


# -- the whole identification ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Identification:
    """The identified plant of one indenter: ``m, K_v, K_m, K_e, x_u`` with intervals."""

    m: Estimate
    K_v: Estimate
    K_m: Estimate
    K_e: Estimate
    x_u: Estimate
    free: FreeFit
    steps: StepsFit | None
    warnings: list

    @property
    def estimates(self) -> tuple[Estimate, ...]:
        return (self.m, self.K_v, self.K_m, self.K_e, self.x_u)

    def __repr__(self) -> str:
        parts = ", ".join(f"{e.name} = {e.value:.4g} {e.unit}"
                          + (f" ± {e.relative * 100:.2g} %" if e.half_width and e.unit != "m"
                             else "") for e in self.estimates)
        return f"Identification({parts}; {len(self.warnings)} warnings)"

    def overrides(self) -> dict:
        """The device keys this identification sets."""
        return {e.name: e.value for e in self.estimates}

    def device(self, base: Device, name: str = "identified") -> Device:
        """``base`` (target, observer, controller, ... values) with the identified plant."""
        dev = base.with_overrides(**self.overrides())
        return Device(name=name, values=dev.values, source=dev.source)

    def format(self) -> str:
        f = self.free
        lines = [f"free response: {f.n} frames, residual RMS {f.residual_rms * 1e6:.3f} µm, "
                 f"poles {f.poles[0]:+.4g} {f.poles[1]:+.4g} 1/s (initial guess K_v/m = "
                 f"{f.start[0]:.4g} 1/s, K_m/m = {f.start[1]:.4g} 1/s² from the "
                 f"{f.start_method}), held current {f.i_held:g} A"]
        if self.steps is not None:
            s = self.steps
            currents = ", ".join(f"{c:g}" for c in s.currents)
            lines.append(f"steps: {len(s.segments)} held-current segments ({currents} A), "
                         f"{s.n} frames, residual RMS {s.residual_rms * 1e6:.3f} µm; x_u implied "
                         f"{s.x_u.value * 1e6:.4g} µm")
        lines += [e.format() for e in self.estimates]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_json(self) -> dict:
        out = {e.name: e.to_json() for e in self.estimates}
        out["method"] = {
            "confidence": CONFIDENCE,
            "free_response": "nonlinear least squares (Levenberg-Marquardt) on the exact solution "
                             "of eq. (3); initial guess from the linear recursion fit",
            "steps": "linear least squares of held-current segments at the free response's "
                     "poles; K_e = K_m * dx_eq/di",
            "intervals": "linearised: s^2 (J^T J)^-1, Student t; K_v, K_m uncertainty "
                         "propagated into K_e by the delta method",
        }
        out["free_response"] = {"frames": self.free.n, "residual_rms_m": self.free.residual_rms,
                                "poles": self.free.poles.tolist(), "held_current_A":
                                self.free.i_held}
        if self.steps is not None:
            out["steps"] = {"frames": self.steps.n, "segments": len(self.steps.segments),
                            "currents_A": self.steps.currents,
                            "residual_rms_m": self.steps.residual_rms,
                            "x_u_implied": self.steps.x_u.to_json()}
        out["warnings"] = list(self.warnings)
        return out


def identify(free: Record, m: float, steps: Record | None = None, x_u: float | None = None,
             base: Device | None = None) -> Identification:
    """Identify the plant from a free response (and a steps record for ``K_e``).

    Parameters
    ----------
    free : Record
        The free response.
    m : float
        Mass from the balance [kg].
    steps : Record, optional
        Constant-current steps; without it ``K_e`` is the base device's (not identified).
    x_u : float, optional
        Known unstable equilibrium [m]; otherwise fitted from the free response.
    base : Device, optional
        Where ``K_e`` comes from without a steps record (default: Table I).
    """
    if not (math.isfinite(m) and m > 0.0):
        raise ValueError(f"mass {m!r} kg: must be finite and > 0")
    fit = fit_free(free, m, x_u)
    warnings = []
    if steps is not None:
        sfit = fit_steps(steps, m, fit, x_u)
        K_e = sfit.K_e
    else:
        if base is None:
            from .device import default_device_path, load_device
            base = load_device(default_device_path())
        sfit = None
        K_e = _estimate("K_e", base.K_e, 0.0, 1, "N/A", f"base device {base.name} "
                        "(not identified: no steps record)")
    if x_u is not None:
        xu = _estimate("x_u", x_u, 0.0, 1, "m", "given (--x_u)")
    elif fit.i_held == 0.0:
        xu = dataclasses.replace(fit.x_eq, name="x_u")
    else:
        # x_u = x_eq - K_e i_f / K_m: delta method over (K_m/m, x_eq) and K_e's own variance.
        Km = fit.K_m.value
        g = np.array([0.0, K_e.value * fit.i_held / (Km * Km) * m, 1.0])
        var = g @ fit.cov @ g + (fit.i_held / Km) ** 2 * K_e.std ** 2
        xu = _estimate("x_u", fit.x_eq.value - K_e.value * fit.i_held / Km, math.sqrt(var),
                       fit.dof, "m", fit.source + " and K_e (held current)")
    mass = _estimate("m", m, 0.0, 1, "kg", "balance (--mass)")
    for e in (fit.K_v, fit.K_m, K_e):
        if e.std > 0 and e.relative > PRECISION_WARNING:
            warnings.append(f"{e.name} is known to ±{e.relative * 100:.1f} % only (95 %): record "
                            f"again, longer or released further from x_u")
    if sfit is not None and x_u is None:
        diff = sfit.x_u.value - xu.value
        tol = math.hypot(sfit.x_u.half_width, xu.half_width)
        if abs(diff) > tol:
            warnings.append(f"the steps imply x_u = {sfit.x_u.value * 1e6:.4g} µm, the free "
                            f"response {xu.value * 1e6:.4g} µm ({diff * 1e6:+.3g} µm, beyond "
                            f"their intervals): did the magnets move between the records?")
    return Identification(m=mass, K_v=fit.K_v, K_m=fit.K_m, K_e=K_e, x_u=xu, free=fit,
                          steps=sfit, warnings=warnings)


def device_file_text(ident: Identification, base: Device, records: dict) -> str:
    """The identified device as a TOML device file, its provenance in comments.

    ``records`` maps a role (``"free response"``, ``"steps"``) to its :class:`Record`. The text
    is deterministic: file names without folders, no date.
    """
    dev = ident.device(base)
    head = ["# EggSense indenter identified by `virco identify` (SI units, eq. (3) of the paper)."]
    head += [f"# {role}: {_basename(r.source)} (sha256 {r.sha256})" for role, r in records.items()]
    head += [f"# Sections other than the plant's from: {_basename(base.source)}.",
             "# 95 % confidence intervals (linearised least squares):"]
    head += [f"#   {e.format()}" for e in ident.estimates]
    head += [f"# warning: {w}" for w in ident.warnings]
    return "\n".join(head) + "\n\n" + dev.to_toml()


def _basename(path: str) -> str:
    return path.replace("\\", "/").rsplit("/", 1)[-1]


def identify_files(free_response, mass: float, steps=None, x_u: float | None = None,
                   base=None, name: str = "identified"):
    """Read the records, identify, and make the device and its file text.

    Parameters
    ----------
    free_response, steps : path
        The records (``steps`` optional).
    mass : float
        [kg].
    x_u : float, optional
        [m].
    base : path, optional
        Device file for everything but the plant (default: Table I).
    name : str
        Name of the identified device.

    Returns
    -------
    (Identification, Device, str, dict)
        The identification, the device, its TOML text and the records by role.

    Raises
    ------
    RecordError, DeviceError
        A bad record, or identified values that break a device rule (e.g. ``x_u`` outside the
        field of view).
    """
    from .device import default_device_path, load_device
    from .records import read_record

    base_dev = load_device(base or default_device_path())
    records = {"free response": read_record(free_response, ("t", "x"), MIN_FREE_SAMPLES)}
    if steps is not None:
        records["steps"] = read_record(steps, ("t", "x", "i"), 2 * MIN_SEGMENT)
    ident = identify(records["free response"], mass, records.get("steps"), x_u, base_dev)
    device = ident.device(base_dev, name)
    return ident, device, device_file_text(ident, base_dev, records), records
