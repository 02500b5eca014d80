"""Identification of ``K_e`` from constant-current steps (Section II).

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
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .estimate import Estimate, estimate
from .free_response import FreeFit, _poles
from .records import Record, RecordError, basename

__all__ = ["MIN_SEGMENT", "segments", "StepsFit", "fit_steps"]

#: Fewest frames of a held-current segment of a steps record: as for the free response, the three
#: functions of a segment (offset and the two modes) must be told apart.
MIN_SEGMENT = 50
_UM = 1e-6  # the fits work in µm about the first reading: numbers of order 1 to 1e3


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
    name = f"steps {basename(src)}"
    n = sum(min(b + 1, record.n) - a for a, b in runs)
    return StepsFit(
        K_e=estimate("K_e", K_e, math.sqrt(var_Ke), dof, "N/A", name + " with K_v, K_m"),
        x_u=(estimate("x_u", xu, math.sqrt(var_xu), dof, "m", name) if x_u is None else
             estimate("x_u", xu, 0.0, dof, "m", "given (--x-u)")),
        currents=currents, segments=runs, n=n, dof=dof,
        residual_rms=_UM * math.sqrt(float(r @ r) / r.size), source=name)
