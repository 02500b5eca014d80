"""From a closed-loop indentation test to the oocyte's force and stiffness.

Two questions the instrument exists to answer:

* How good is the force estimate? :func:`force_estimate_error` compares the controller's
  ``F_hat_Oo`` with the simulated plant's true ``F_Oo`` sample by sample.
* What is the oocyte's stiffness? :func:`fit_contact` fits a force-indentation curve with a
  contact law ``P = k * max(x - x_0, 0)**n``: ``n = 1`` (linear elastic, ``k = K_Oo`` [N/m]) or
  ``n = 1.5`` (Hertz, ``k = k_H`` [N/m^1.5]). The contact point ``x_0`` is a fitted parameter,
  found from the data (the approach before contact is part of the fitted branch), never given.

Sign convention: ``P = -F_Oo >= 0`` is the force the indenter applies *to* the oocyte, the
positive force of a force-indentation curve (``docs/firmware.md``, "The force estimate's sign").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.optimize

__all__ = ["StiffnessFit", "fit_contact", "force_estimate_error", "branches", "EXPONENTS"]

#: Contact law name -> exponent n of ``P = k * d**n``.
EXPONENTS = {"linear": 1.0, "hertz": 1.5}

#: Samples of estimate delay: the accessors after step k hold VIRCO's prediction for t_{k+1}.
ESTIMATE_LAG = 1


@dataclasses.dataclass(frozen=True)
class StiffnessFit:
    """A contact-law fit of a force-indentation branch.

    Attributes
    ----------
    model : {'linear', 'hertz'}
    stiffness, stiffness_std : float
        ``k`` and its standard error: [N/m] (linear) or [N/m^1.5] (Hertz).
    contact, contact_std : float
        Contact position ``x_0`` [m] in the camera frame and its standard error.
    residual_rms : float
        RMS of the fit residual [N].
    n, n_eff : int, float
        Samples fitted, and the effective number of independent ones the standard errors use
        (fewer when the residual is correlated from sample to sample).
    """

    model: str
    stiffness: float
    stiffness_std: float
    contact: float
    contact_std: float
    residual_rms: float
    n: int
    n_eff: float

    @property
    def relative_std(self) -> float:
        """stiffness_std / stiffness."""
        return self.stiffness_std / abs(self.stiffness)

    def secant(self, depth: float) -> float:
        """Secant stiffness P/d [N/m] at indentation ``depth`` [m]."""
        return self.stiffness * depth ** (EXPONENTS[self.model] - 1.0)


def _design(x: np.ndarray, x0: float, n: float) -> np.ndarray:
    return np.maximum(x - x0, 0.0) ** n


def fit_contact(x, P, model: str = "linear", grid: int = 400) -> StiffnessFit:
    """Fit ``P = k * max(x - x_0, 0)**n`` to one branch of a force-indentation curve.

    Parameters
    ----------
    x : array_like (N,)
        Indenter position [m] (e.g. the camera readings); the branch should include some of
        the approach before contact so that the contact point is determined by the data.
    P : array_like (N,)
        Force applied to the oocyte [N] (``-F_Oo``, positive in contact).
    model : {'linear', 'hertz'}
    grid : int
        Candidate contact points scanned before the local refinement.

    Returns
    -------
    StiffnessFit

    Notes
    -----
    Variable projection: for a given ``x_0`` the best ``k`` is linear least squares, so ``x_0``
    is scanned on a grid over the data's range and the best pair refined by
    :func:`scipy.optimize.least_squares`. Standard errors are ``s^2 (J^T J)^-1`` at the optimum,
    with the residual variance ``s^2`` inflated by ``N/N_eff``, ``N_eff = N (1 - r)/(1 + r)``
    and ``r`` the lag-1 autocorrelation of the residual: the force estimate's noise is an
    observer output, strongly correlated from sample to sample, and white-residual errors would
    be optimistic by the square root of that factor.
    """
    if model not in EXPONENTS:
        raise ValueError(f"model must be one of {', '.join(EXPONENTS)}, got {model!r}")
    n = EXPONENTS[model]
    x = np.asarray(x, dtype=float).ravel()
    P = np.asarray(P, dtype=float).ravel()
    if x.shape != P.shape or x.size < 10:
        raise ValueError("x and P must be 1-D arrays of the same length, >= 10 samples")
    # Scaled units (µm, nN) keep the Jacobian of order 1.
    xs, Ps = x / 1e-6, P / 1e-9
    best = None
    for x0 in np.linspace(xs.min(), xs.max(), grid, endpoint=False):
        b = _design(xs, x0, n)
        bb = float(b @ b)
        if bb == 0.0:
            continue
        k = float(b @ Ps) / bb
        ssr = float(np.sum((Ps - k * b) ** 2))
        if best is None or ssr < best[0]:
            best = (ssr, k, x0)
    if best is None:
        raise ValueError("no candidate contact point leaves any sample in contact")

    def residual(theta):
        return theta[0] * _design(xs, theta[1], n) - Ps

    sol = scipy.optimize.least_squares(residual, [best[1], best[2]], method="lm")
    k, x0 = sol.x
    r = sol.fun
    N = r.size
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if np.std(r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    n_eff = N * (1.0 - rho) / (1.0 + rho)
    s2 = float(r @ r) / max(N - 2, 1) * N / n_eff
    J = sol.jac
    cov = s2 * np.linalg.inv(J.T @ J)
    # Back to SI: k in nN/µm^n, x0 in µm.
    k_unit = 1e-9 / 1e-6**n
    return StiffnessFit(model=model, stiffness=float(k * k_unit),
                        stiffness_std=float(math.sqrt(cov[0, 0]) * k_unit),
                        contact=float(x0 * 1e-6), contact_std=float(math.sqrt(cov[1, 1]) * 1e-6),
                        residual_rms=float(np.sqrt(np.mean(r**2)) * 1e-9), n=N, n_eff=n_eff)


def branches(trace: dict) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the loading and the unloading branch of a load-unload trace.

    Loading: samples where the reference rises; unloading: where it falls (the holds belong to
    neither).
    """
    dr = np.diff(trace["x_ref"], prepend=trace["x_ref"][0])
    return dr > 0.0, dr < 0.0


def force_estimate_error(trace: dict, mask=None, lag: int = ESTIMATE_LAG) -> dict:
    """Error of the force estimate against the plant's true force.

    Parameters
    ----------
    trace : dict
        From :func:`~virco.harness.experiments.closed_loop.run_closed_loop`.
    mask : array_like of bool, optional
        Samples to compare (default: all after the first ``lag``).
    lag : int
        The estimate read after step k is compared with the true force at t_{k+lag}.

    Returns
    -------
    dict
        ``rms``, ``max`` [N], ``peak`` (largest |true force| compared) [N], and
        ``rms_relative``, ``max_relative`` (over ``peak``).
    """
    F = trace["force_true"][lag:]
    F_hat = trace["force_estimate"][:F.size]
    m = np.ones(F.size, bool) if mask is None else np.asarray(mask, bool)[lag:]
    err = F_hat[m] - F[m]
    peak = float(np.max(np.abs(F[m]))) if m.any() else 0.0
    rms = float(np.sqrt(np.mean(err**2))) if m.any() else 0.0
    mx = float(np.max(np.abs(err))) if m.any() else 0.0
    return {"rms": rms, "max": mx, "peak": peak,
            "rms_relative": rms / peak if peak > 0 else math.nan,
            "max_relative": mx / peak if peak > 0 else math.nan}
