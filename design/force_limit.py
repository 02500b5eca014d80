"""The force limiter and the stability of the loop it closes.

Force-limited indentation (docs/design.md, "Force-limited indentation"): before the control law
of sample k the firmware caps the reference::

    x_cap_k = x_hat_k + (F_max - P_hat_k) / K_limit,   x_eff_k = min(x_ref_k, x_cap_k - T_b v_hat_k)

with ``x_hat_k`` the GeLESO's position estimate, ``P_hat_k = -F_hat_k`` the ES-LKF's force on
the oocyte (both held before the sample) and ``K_limit`` the stiffest oocyte the limit must
hold for. On an elastic oocyte of stiffness ``K <= K_limit`` a reference at the cap asks for
``P_hat + (K/K_limit)(F_max - P_hat) <= F_max``; while capped the integrator integrates
``x_eff - x_hat = (F_max - P_hat)/K_limit`` and settles the force at ``F_max`` exactly, whatever
``K``. ``T_b`` is ``limit_brake`` and ``v_hat_k`` the GeLESO's speed: an approach is held back
by ``T_b v_hat_k`` (zero at rest), so that it brakes before the cap instead of stopping at it
and overshooting by the loop's momentum. Unlimited (``x_ref <= x_cap - T_b v_hat``) the law is
exactly the unlimited one.

While capped the loop is linear again, but a different one: the reference now feeds back the
observer's position and the ES-LKF's force. :func:`check_limited_loop` proves it stable on the
certificate's grid (:mod:`virco.design.certificate`): every stiffness at which the force can
reach ``F_max`` inside the field of view, every camera latency and every corner of the plant's
uncertainty box. A soft oocyte makes the capped loop slow (its stiffness is ``K_m_c K/K_limit``
in the target model's terms), so the check asks for asymptotic stability (``rho < 1``) and
reports the slowest time constant rather than holding it to ``tau_max``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .certificate import corners
from .eslkf import ESLKF
from .loop import PLANT_PARAMETERS, closed_loop, latencies
from .spectral import Deferred, ExactRadii, RadiiJob, largest, time_constant
from .synthesis import X_SCALE, Design

__all__ = ["LimitCheck", "limited_loop", "check_limited_loop", "start_check_limited_loop",
           "LimitError"]


class LimitError(ValueError):
    """The force-limited loop is not stable somewhere on the grid."""


def limited_loop(design: Design, eslkf: ESLKF, K_Oo, factors=None, latency=0,
                 latency_max: int | None = None) -> np.ndarray:
    """Closed-loop matrices of the firmware while the force limit holds the reference.

    State (scaled): the loop of :func:`virco.design.loop.closed_loop` (plant, GeLESO,
    integrator, exposure register) followed by the ES-LKF's scaled state. The reference is
    ``r_k = z1_k + F_hat_k / K_limit`` (its constant part ``F_max/K_limit`` moves the
    equilibrium, not the modes). Arguments broadcast as for ``closed_loop``.
    """
    latency, latency_max = latencies(latency, latency_max)
    per_latency, rows = _parts(design, eslkf, K_Oo, factors, latency_max)
    shape = np.broadcast_shapes(rows.shape[:-2], latency.shape)
    M = np.take(per_latency, np.broadcast_to(latency, shape), axis=0)
    M[..., 0:2, :] = rows
    return M


def _parts(design: Design, eslkf: ESLKF, K_Oo, factors, latency_max: int
           ) -> tuple[np.ndarray, np.ndarray]:
    """``(per_latency, rows)``: the capped loop's matrix of every latency ``0 .. latency_max``
    (the nominal plant, no oocyte), and the plant's two rows of every case of ``K_Oo`` and
    ``factors``. Only the plant's rows differ between the cases of one latency, and they do
    not depend on the latency: a batch's matrix is its latency's with its case's rows."""
    latency = np.arange(latency_max + 1)
    per_latency = _matrices(design, eslkf, closed_loop(design, 0.0, None, latency, latency_max),
                            latency, latency_max)
    loop = closed_loop(design, K_Oo, factors, 0, latency_max)
    n = loop.n
    H_r, _ = _feedback(design, eslkf, loop)
    F_plant = loop.A_open[..., 0:2, :] + loop.B_plant[..., 0:2, None] * loop.H_current
    rows = np.empty(F_plant.shape[:-1] + (per_latency.shape[-1],))
    rows[..., :n] = F_plant + loop.G_ref[..., 0:2, None] * H_r[:n]
    rows[..., n:] = loop.G_ref[..., 0:2, None] * H_r[n:]
    return per_latency, rows


def _feedback(design: Design, eslkf: ESLKF, loop) -> tuple[np.ndarray, np.ndarray]:
    """``(H_r, H_i)``: the capped reference and the command on the loop-and-filter state."""
    n, ne = loop.n, eslkf.n
    # r = z1 + F_hat/K_limit - limit_brake z2 on the scaled states (SI reference per unit of
    # each state): the reference held at the brake, the GeLESO's position and speed.
    H_r = np.zeros(n + ne)
    H_r[2] = loop.scale[2]
    H_r[3] = -float(design.device.limit_brake) * loop.scale[3]
    H_r[n + 2] = eslkf.S[2] / design.device.K_limit
    # i_k = H_current s + Kff r_k.
    H_i = np.concatenate([loop.H_current, np.zeros(ne)]) + loop.Kff * H_r
    return H_r, H_i


def _matrices(design: Design, eslkf: ESLKF, loop, latency, latency_max: int) -> np.ndarray:
    """The capped loop's matrices of a batch of loops, row by row as the module notes say."""
    F = loop.F
    shape = F.shape[:-2]
    n, ne = loop.n, eslkf.n
    H_r, H_i = _feedback(design, eslkf, loop)
    # The reading y_k of the camera with this loop's latency.
    lat = np.broadcast_to(latency, shape)
    read = np.where(lat == 0, 0, n - latency_max + lat - 1)
    M = np.zeros(shape + (n + ne, n + ne))
    M[..., :n, :n] = F
    M[..., :n, :] += loop.G_ref[..., :, None] * H_r
    M[..., n:, n:] += eslkf.Ad_s
    M[..., n:, :] += eslkf.Bd_s[:, 0][:, None] * H_i
    idx = np.indices(shape)
    # The reading in units of x_scale: the plant position and the register are held in x_scale.
    y_per_unit = loop.scale[0] / X_SCALE
    M[(*idx, slice(n, n + ne), read)] += eslkf.Bd_s[:, 1] * y_per_unit
    return M


@dataclasses.dataclass(frozen=True)
class LimitCheck:
    """Outcome of :func:`check_limited_loop`.

    Attributes
    ----------
    passed : bool
        Every radius finite and < 1.
    rho : (n_corners, n_K, n_latency) ndarray
    K_Oo : (n_K,) ndarray
        The stiffnesses checked: the certificate's grid from ``K_reach`` on [N/m].
    K_reach : float
        ``F_max / (x_max - x_u)``: below it the force cannot reach ``F_max`` in the field of view.
    Ts : float
    exact : ExactRadii, optional
        The exact radii of the reported cases (the worst, the worst at the stiffest oocyte);
        LAPACK's ``rho`` only chooses them.
    """

    passed: bool
    rho: np.ndarray
    K_Oo: np.ndarray
    K_reach: float
    factors: np.ndarray
    latencies: np.ndarray
    Ts: float
    exact: ExactRadii | None = dataclasses.field(default=None, compare=False, repr=False)

    def _tau(self, r: float) -> float:
        return time_constant(r, self.Ts) if 0.0 < r < 1.0 else math.inf

    def _worst(self, mask=None) -> tuple[tuple, float]:
        return largest(self.rho, mask) if self.exact is None else self.exact.worst(mask)

    def worst_case(self) -> dict:
        (c, k, j), rho = self._worst()
        return {"K_Oo": float(self.K_Oo[k]), "latency": int(self.latencies[j]),
                "factors": {p: float(v) for p, v in zip(PLANT_PARAMETERS, self.factors[c])},
                "spectral_radius": rho, "time_constant": self._tau(rho)}

    def at_stiffest(self) -> dict:
        """Worst radius and time constant at the stiffest oocyte of the grid."""
        mask = np.zeros(self.rho.shape, dtype=bool)
        mask[:, -1, :] = True
        rho = self._worst(mask)[1]
        return {"K_Oo": float(self.K_Oo[-1]), "spectral_radius": rho,
                "time_constant": self._tau(rho)}

    def message(self) -> str:
        w = self.worst_case()
        verdict = "stable" if self.passed else "NOT stable"
        mode = (f"slowest mode {w['time_constant']:.3g} s" if math.isfinite(w["time_constant"])
                else "unstable")
        return (f"force-limited loop {verdict}: worst spectral radius "
                f"{w['spectral_radius']:.6f} ({mode}) at "
                f"K_Oo = {w['K_Oo']:.4g} N/m, latency {w['latency']}, over K_Oo in "
                f"[{self.K_Oo[0]:.4g}, {self.K_Oo[-1]:.4g}] N/m")

    def to_json(self) -> dict:
        return {"passed": bool(self.passed), "worst_case": self.worst_case(),
                "at_stiffest": self.at_stiffest(), "K_reach": self.K_reach,
                "grid": {"K_Oo_min": float(self.K_Oo[0]), "K_Oo_max": float(self.K_Oo[-1]),
                         "n_K_Oo": int(self.K_Oo.size),
                         "latencies": [int(j) for j in self.latencies],
                         "cases": int(self.rho.size)},
                "model": "reference held at the brake x_hat + (F_max - P_hat)/K_limit - "
                         "limit_brake v_hat, the unsaturated firmware law with the ES-LKF, "
                         "plant (4) on an elastic oocyte"}


def check_limited_loop(design: Design, eslkf: ESLKF) -> LimitCheck:
    """Spectral radius of the force-limited loop on the certificate's grid.

    The stiffness grid is the certificate's (``[certificate]``), restricted to the stiffnesses
    at which the limit can be reached at all, ``K >= F_max/(x_max - x_u)``: a softer oocyte
    cannot push back ``F_max`` before the indenter leaves the field of view, and at ``K = 0``
    the capped reference follows the indenter (a marginal mode, ``rho = 1``, with nothing to
    limit).
    """
    return start_check_limited_loop(design, eslkf).result()


def start_check_limited_loop(design: Design, eslkf: ESLKF) -> Deferred:
    """:func:`check_limited_loop`, its radii computing in threads until ``result()`` (a
    :class:`LimitCheck`) is asked for; ``cancel()`` drops the work."""
    dev = design.device
    K_reach = dev.F_max / (dev.x_max - dev.x_u)
    K = np.linspace(dev.K_Oo_min, dev.K_Oo_max, dev.n_K_Oo)
    K = K[K >= K_reach]
    if K.size == 0:
        K = np.array([max(dev.K_Oo_max, K_reach)])
    f = corners(dev.uncertainty)
    lat = np.arange(dev.latency_max + 1)
    # The stacks are built as limited_loop builds them, one per group of latencies, each
    # matrix in its place: the loops of every latency (its matrix, the case's rows).
    per_latency, rows = _parts(design, eslkf, K[None, :], f[:, None, :], dev.latency_max)

    def stack(latency, keep):
        M = np.empty(rows.shape[:-2] + (latency.size, keep.size, keep.size))
        M[...] = per_latency[latency[:, None, None], keep[:, None], keep]
        M[..., 0:2, :] = rows[..., None, :, keep]
        return M

    # Without latency the exposure register is read by nothing (its column is 0, an eigenvalue
    # 0): those matrices go without its row and column, as in the certificate.
    size = per_latency.shape[-1]
    keep = np.arange(size)
    reg = size - eslkf.n - dev.latency_max  # the register's first entry, y_{k-1}
    if dev.latency_max and not (per_latency[0, 2:, reg].any() or rows[..., reg].any()):
        keep = np.delete(keep, reg)
    jobs = [RadiiJob(stack(lat[:1], keep)[:, :, 0])]
    if lat.size > 1:
        jobs.append(RadiiJob(stack(lat[1:], np.arange(size))))

    def matrix_of(index):
        c, k, j = index
        return limited_loop(design, eslkf, K[k], f[c], lat[j], dev.latency_max)

    def finish(radii):
        rho = np.concatenate([radii[0][..., None], *radii[1:]], axis=-1)
        exact = ExactRadii(rho, matrix_of)
        passed = bool(np.all(np.isfinite(rho)) and exact.worst()[1] < 1.0)
        return LimitCheck(passed=passed, rho=rho, K_Oo=K, K_reach=float(K_reach), factors=f,
                          latencies=lat, Ts=float(dev.Ts), exact=exact)

    return Deferred(jobs, finish)
