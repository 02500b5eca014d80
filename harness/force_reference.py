"""Independent float64 reference of the force measurement: the ES-LKF and the force limiter.

Like :mod:`virco.harness.reference`, this module shares nothing with the CasADi design path
(``design/eslkf.py``, ``design/force_limit.py``): it reads the physical parameters from a
device and derives the filter on its own, with :func:`scipy.linalg.expm` for the exact
discretisation and a structure-preserving doubling iteration for the Riccati equation (the
design solves it with :func:`scipy.linalg.solve_discrete_are`).

The ES-LKF (extended-state linear Kalman filter)
------------------------------------------------
Model: eq. (3) driven by the coil current, with the oocyte's force ``F_Oo`` an extended state
whose second derivative is white noise of intensity ``q`` [N²/s³] (an integrated random walk)::

    x' = v
    v' = (K_e i + F - K_v v - K_m (x - x_u)) / m
    F' = dF
    dF' = w,            E[w(t) w(s)] = q δ(t - s)

sampled exactly with the current held over the sample, plus ``L`` delay states for the
camera's latency of ``L`` frames: the reading of sample k is ``y_k = x(t_{k-L}) + n_k``,
``E[n²] = sigma²``. State ``s = [x - x_u, v, F, dF, x_{k-1} - x_u, ..., x_{k-L} - x_u]``.

Per sample, with the current ``i_k`` the controller applied and the reading ``y_k``::

    s_{k|k}   = s_{k|k-1} + K (y_k - x_u - C s_{k|k-1})      (skipped when y_k was rejected)
    s_{k+1|k} = A s_{k|k} + B i_k

with the steady-state gain ``K = P C' (C P C' + sigma²)^-1`` of the a-priori covariance ``P``
of the discrete algebraic Riccati equation. After step k the state held is ``s_{k+1|k}``, the
prediction for t_{k+1}, as for the GeLESO (docs/firmware.md, "Timing").

The force limiter
-----------------
``P_hat = -F_hat`` is the force the indenter applies to the oocyte. Before the controller's
step, the reference is capped::

    x_cap_k = x_hat_k + (F_max - P_hat_k) / K_limit
    x_eff_k = min(x_ref_k, x_cap_k)        (LIMITED when x_cap_k < x_ref_k)

``x_ref_k`` is the reference after validation (a rejected one is replaced by the last valid
one, which the cap never changes), ``x_hat_k`` the GeLESO's position estimate, ``P_hat_k`` the
ES-LKF's prediction, both held before the sample, ``K_limit`` the stiffest oocyte the limit is
for; the capped reference is kept inside the field of view, ``x_eff_k >= x_min``. On an elastic oocyte no stiffer
than ``K_limit`` a reference at the cap asks for at most ``F_max``; while limited the
integrator integrates ``(F_max - P_hat)/K_limit``, so the force settles at ``F_max`` exactly.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from .reference import FAULT, MEAS_REJECTED, REF_REJECTED, ReferenceController

__all__ = ["LIMITED", "eslkf_model", "riccati_doubling", "ReferenceESLKF",
           "ForceLimitedReference"]

#: Status bit of the force limiter: the reference was capped so that -F_Oo stays <= F_max.
LIMITED = 1 << 4

# The reference's own internal units (µm, µm/s, nN, nN/s): the covariances then span a few
# decades instead of twenty.
_UNITS = np.array([1e-6, 1e-6, 1e-9, 1e-9])


def eslkf_model(m: float, K_v: float, K_m: float, K_e: float, Ts: float, q: float,
                latency: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The discrete ES-LKF model in SI units.

    Returns
    -------
    A : (4+L, 4+L) ndarray
    B : (4+L,) ndarray
        Response to one ampere held over the sample.
    Q : (4+L, 4+L) ndarray
        Covariance of the sampled process noise, ``∫_0^Ts e^{Ac t} G q G' e^{Ac' t} dt`` (Van
        Loan's exponential).
    C : (4+L,) ndarray
        Reads ``x(t_{k-L}) - x_u``.
    """
    L = int(latency)
    Ac = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-K_m / m, -K_v / m, 1.0 / m, 0.0],
                   [0.0, 0.0, 0.0, 1.0],
                   [0.0, 0.0, 0.0, 0.0]])
    Bc = np.array([0.0, K_e / m, 0.0, 0.0])
    G = np.array([0.0, 0.0, 0.0, 1.0])
    # In the internal units every entry is of order 1e3 at most: expm needs no balancing.
    As = Ac * _UNITS[None, :] / _UNITS[:, None]
    Bs = Bc / _UNITS
    Gs = G / _UNITS
    M = np.zeros((5, 5))
    M[:4, :4] = As * Ts
    M[:4, 4] = Bs * Ts
    E = scipy.linalg.expm(M)
    Ad, Bd = E[:4, :4], E[:4, 4]
    V = np.zeros((8, 8))
    V[:4, :4] = -As * Ts
    V[:4, 4:] = np.outer(Gs, Gs) * q * Ts
    V[4:, 4:] = As.T * Ts
    W = scipy.linalg.expm(V)
    Qd = Ad @ W[:4, 4:]
    Qd = 0.5 * (Qd + Qd.T)
    n = 4 + L
    A = np.zeros((n, n))
    A[:4, :4] = Ad * _UNITS[:, None] / _UNITS[None, :]
    B = np.zeros(n)
    B[:4] = Bd * _UNITS
    Q = np.zeros((n, n))
    Q[:4, :4] = Qd * _UNITS[:, None] * _UNITS[None, :]
    if L:
        A[4, 0] = 1.0
        for j in range(1, L):
            A[4 + j, 4 + j - 1] = 1.0
    C = np.zeros(n)
    C[0 if L == 0 else 3 + L] = 1.0
    return A, B, Q, C


def riccati_doubling(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: float,
                     tol: float = 1e-15, max_iter: int = 100) -> np.ndarray:
    """A-priori steady-state covariance ``P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q``.

    The structure-preserving doubling algorithm (Chu, Fan, Lin, Wang 2004): each iteration
    doubles the horizon of the Riccati recursion started at ``P = Q``, so it converges
    quadratically where the plain recursion converges at the rate of the filter's poles.
    """
    C = np.atleast_2d(C)
    Ak = A.T.copy()
    Gk = C.T @ C / R
    Hk = Q.copy()
    n = A.shape[0]
    for _ in range(max_iter):
        W = np.linalg.solve(np.eye(n) + Gk @ Hk, np.eye(n))
        A_next = Ak @ W @ Ak
        G_next = Gk + Ak @ W @ Gk @ Ak.T
        H_next = Hk + Ak.T @ Hk @ W @ Ak
        done = np.max(np.abs(H_next - Hk)) <= tol * np.max(np.abs(H_next))
        Ak, Gk, Hk = A_next, G_next, H_next
        if done:
            return 0.5 * (Hk + Hk.T)
    raise RuntimeError("Riccati doubling did not converge")


class ReferenceESLKF:
    """The ES-LKF, step by step, in float64 (the firmware's ``virco_force_eslkf``).

    Parameters
    ----------
    device : virco.design.device.Device
        Reads ``m, K_v, K_m, K_e, x_u, Ts`` and ``[force]``: ``sigma_camera``,
        ``q_force_rate``, ``latency``.
    """

    def __init__(self, device):
        self.m, self.K_v, self.K_m, self.K_e = (float(getattr(device, k))
                                                for k in ("m", "K_v", "K_m", "K_e"))
        self.x_u, self.Ts = float(device.x_u), float(device.Ts)
        self.sigma = float(device.sigma_camera)
        self.q = float(device.q_force_rate)
        self.latency = int(device.latency)
        self.A, self.B, self.Q, self.C = eslkf_model(self.m, self.K_v, self.K_m, self.K_e,
                                                     self.Ts, self.q, self.latency)
        # Riccati on the internal units, back to SI.
        u = np.concatenate([_UNITS, np.full(self.latency, 1e-6)])
        As = self.A * u[None, :] / u[:, None]
        Qs = self.Q / u[:, None] / u[None, :]
        Cs = self.C * u / 1e-6
        Ps = riccati_doubling(As, Cs, Qs, (self.sigma / 1e-6) ** 2)
        self.P = Ps * u[:, None] * u[None, :]
        S = float(self.C @ self.P @ self.C) + self.sigma**2
        self.K = self.P @ self.C / S
        self.n = self.A.shape[0]
        self.s = np.zeros(self.n)

    def init(self, x_meas: float) -> None:
        """At rest at the first reading, no force: ``s = [x^m - x_u, 0, 0, 0, x^m - x_u, ...]``."""
        d = float(x_meas) - self.x_u
        self.s = np.zeros(self.n)
        self.s[0] = d
        self.s[4:] = d

    def update(self, y: float | None, i: float) -> None:
        """One sample: correct with the reading ``y`` [m] (None: rejected, coast), then
        predict with the current ``i`` [A] held over the sample."""
        s = self.s
        if y is not None:
            s = s + self.K * (float(y) - self.x_u - float(self.C @ s))
        self.s = self.A @ s + self.B * float(i)

    def force(self) -> float:
        """F_hat_Oo [N] of the state now held (eq. (3)'s sign: <= 0 pressing an oocyte)."""
        return float(self.s[2])

    def position(self) -> float:
        """x_hat [m] of the state now held, camera frame."""
        return float(self.s[0] + self.x_u)


class ForceLimitedReference:
    """The reference controller with the ES-LKF beside it and the force limiter in front.

    The same ABI as :class:`~virco.harness.reference.ReferenceController` (``init``, ``step``,
    the accessors and ``status``, with the LIMITED bit), plus :meth:`force_eslkf`.

    Parameters
    ----------
    device : virco.design.device.Device
    limit : bool
        Apply the ``[safety]`` force limit (default). False runs the ES-LKF alongside an
        unchanged controller.
    """

    def __init__(self, device, limit: bool = True):
        self.controller = ReferenceController(device)
        self.eslkf = ReferenceESLKF(device)
        self.F_max = float(device.F_max)
        self.K_limit = float(device.K_limit)
        self.limit = bool(limit)
        self.x_min, self.x_max = float(device.x_min), float(device.x_max)
        self._limited = False
        self.x_ref_effective = math.nan

    def _in_view(self, x: float) -> bool:
        return math.isfinite(x) and self.x_min <= x <= self.x_max

    def init(self, x_meas: float) -> None:
        self.controller.init(x_meas)
        x = float(x_meas)
        ok = self._in_view(x)
        self.eslkf.init(x if ok else self.controller.design.x_u)
        self._x_ref_last = x if ok else self.controller.design.x_u
        self._limited = False
        self._ref_rejected = False

    def step(self, x_meas: float, x_ref: float) -> float:
        """One sample: validate the reference (the last valid one replaces a rejected one),
        cap it, run the controller on the capped reference, then the ES-LKF on the reading
        (coasting when the controller rejected it) and the current applied."""
        x_ref = float(x_ref)
        ref_ok = self._in_view(x_ref)
        x_r = x_ref if ref_ok else self._x_ref_last
        limited = False
        if self.limit:
            cap = (self.controller.position_estimate()
                   + (self.F_max + self.eslkf.force()) / self.K_limit)
            if x_r > cap:
                x_r, limited = max(cap, self.x_min), True
        self.x_ref_effective = x_r
        i = self.controller.step(x_meas, x_r)
        status = self.controller.status()
        if not status & FAULT:
            self.eslkf.update(None if status & MEAS_REJECTED else float(x_meas), i)
            if ref_ok:
                self._x_ref_last = x_ref
        self._limited = limited and not status & FAULT
        self._ref_rejected = not ref_ok
        return i

    def status(self) -> int:
        return (self.controller.status() | (LIMITED if self._limited else 0)
                | (REF_REJECTED if self._ref_rejected else 0))

    def force_eslkf(self) -> float:
        """The ES-LKF's F_hat_Oo [N], eq. (3)'s sign."""
        return self.eslkf.force()

    def run(self, x_meas, x_ref) -> dict[str, np.ndarray]:
        """An open-loop trajectory from the current state (call :meth:`init` first), as
        :meth:`ReferenceController.run`, with ``force_eslkf`` as well."""
        x_meas, x_ref = np.broadcast_arrays(np.asarray(x_meas, float), np.asarray(x_ref, float))
        n = x_meas.size
        keys = ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf")
        out = {k: np.empty(n) for k in keys}
        out["status"] = np.empty(n, dtype=np.uint32)
        for k, (xm, xr) in enumerate(zip(x_meas.ravel(), x_ref.ravel())):
            out["i"][k] = self.step(float(xm), float(xr))
            out["virtual_input"][k] = self.virtual_input()
            out["position_estimate"][k] = self.position_estimate()
            out["force_estimate"][k] = self.force_estimate()
            out["force_eslkf"][k] = self.force_eslkf()
            out["status"][k] = self.status()
        return out

    def force_estimate(self) -> float:
        return self.controller.force_estimate()

    def position_estimate(self) -> float:
        return self.controller.position_estimate()

    def virtual_input(self) -> float:
        return self.controller.virtual_input()
