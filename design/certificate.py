"""Robust-stability certificate: the closed loop settles for every oocyte, latency and plant corner.

The paper's promise is that VIRCO is tuned once at the factory, whatever the oocyte. The
certificate checks it on the linear closed loop of :mod:`virco.design.loop` (the unsaturated
firmware law, the indenter (4) on an elastic oocyte, exact zero-order hold) over

* a dense grid of oocyte stiffnesses ``K_Oo`` in ``[K_Oo_min, K_Oo_max]`` (``n_K_Oo`` points),
* every camera latency ``0 .. latency_max`` samples,
* the centre and the 16 corners of a box of relative uncertainty ``±uncertainty`` on the
  *true* ``m, K_v, K_m, K_e`` (the controller keeps the device's values),

all read from the ``[certificate]`` section of the device file. It passes iff the largest
spectral radius ``rho`` of all these loops satisfies ``rho <= exp(-Ts/tau_max)``: the slowest
closed-loop mode must decay with a time constant of at most ``tau_max``, not merely be stable.

Checking corners is a necessary condition on the box, not a proof over its interior; the
stiffness axis, along which the loop changes most (docs/design.md, "The integral gain"), is gridded
densely.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from . import exact
from .loop import PLANT_PARAMETERS, closed_loop
from .spectral import Deferred, ExactRadii, RadiiJob, largest, time_constant
from .synthesis import Design

__all__ = ["CertificateError", "Certificate", "certify", "start_certify", "spectral_radius",
           "corners", "decay_bound"]

_UNITS = {"m": "kg", "K_v": "N*s/m", "K_m": "N/m", "K_e": "N/A"}


class CertificateError(ValueError):
    """A design the certificate refuses; ``certificate`` holds the evidence."""

    def __init__(self, certificate: Certificate):
        super().__init__(certificate.message())
        self.certificate = certificate


def corners(uncertainty: float) -> np.ndarray:
    """Relative factors of the centre and the corners of the box, shape ``(17, 4)``.

    The centre comes first, so that ties between equal radii resolve to the nominal plant.
    With ``uncertainty = 0`` the box is its centre alone, shape ``(1, 4)``.
    """
    out = [np.ones(4)]
    if uncertainty > 0.0:
        out += [np.array(c) for c in itertools.product((1.0 - uncertainty, 1.0 + uncertainty),
                                                       repeat=4)]
    return np.array(out)


def spectral_radius(design: Design, K_Oo, factors=None, latency=0,
                    latency_max: int | None = None) -> np.ndarray:
    """Largest eigenvalue modulus of the closed loops of :func:`virco.design.loop.closed_loop`.

    Arguments broadcast as there; the result has their broadcast shape.
    """
    return _start_radius(design, K_Oo, factors, latency, latency_max).result()


def _start_radius(design: Design, K_Oo, factors, latency, latency_max) -> Deferred:
    """:func:`spectral_radius`, computing in threads until its ``result()`` is asked for."""
    loop = closed_loop(design, K_Oo, factors, latency, latency_max)
    shape = loop.A_open.shape[:-2]
    A = loop.A_open.reshape((-1, loop.n, loop.n))
    B = loop.B_plant.reshape((-1, loop.n))
    lat = np.broadcast_to(np.asarray(latency, dtype=int), shape).ravel()
    # Without latency the exposure register feeds nothing back (its eigenvalues are 0): leave
    # it out of those matrices, which saves a sixth of the eigenvalue work.
    core = loop.n - (int(lat.max(initial=0)) if latency_max is None else latency_max)

    def F(sel, size):
        # loop.F of the cases selected, its leading block alone: the same sums, entry by entry.
        M = A[sel, :size, :size]
        M += B[sel, :size, None] * loop.H_current[:size]
        return M

    parts = [(sel, RadiiJob(F(sel, size)))
             for sel, size in ((lat == 0, core), (lat != 0, loop.n)) if sel.any()]

    def finish(radii):
        rho = np.empty(A.shape[0])
        for (sel, _), r in zip(parts, radii):
            rho[sel] = r
        return rho.reshape(shape)

    return Deferred([job for _, job in parts], finish)


@dataclasses.dataclass(frozen=True)
class Certificate:
    """Outcome of :func:`certify`.

    Attributes
    ----------
    passed : bool
        ``rho <= bound`` (and every radius finite).
    rho : (n_corners, n_K_Oo, n_latency) ndarray
        Spectral radius of every case.
    K_Oo : (n_K_Oo,) ndarray
        Stiffness grid [N/m].
    factors : (n_corners, 4) ndarray
        Plant corners relative to the device (centre first), order of ``PLANT_PARAMETERS``.
    latencies : (n_latency,) ndarray of int
        Camera latencies [samples].
    bound : float
        ``exp(-Ts/tau_max)``.
    tau_max, Ts : float
        [s].
    nominal : dict
        The device's values of ``m, K_v, K_m, K_e``.
    uncertainty : float
        Half-width of the box, relative.
    exact : ExactRadii, optional
        The exact radii of the cases the certificate reports (its worst, the worst of each
        latency, the nominal plant's): LAPACK's ``rho`` only chooses them. Without it (a
        certificate made from radii alone) the reported figures are LAPACK's.
    """

    passed: bool
    rho: np.ndarray
    K_Oo: np.ndarray
    factors: np.ndarray
    latencies: np.ndarray
    bound: float
    tau_max: float
    Ts: float
    nominal: dict
    uncertainty: float
    exact: ExactRadii | None = dataclasses.field(default=None, compare=False, repr=False)

    def _worst(self, mask=None) -> tuple[tuple, float]:
        return largest(self.rho, mask) if self.exact is None else self.exact.worst(mask)

    @property
    def worst_index(self) -> tuple[int, int, int]:
        """(corner, stiffness, latency) indices of the largest radius (NaN counts as largest)."""
        c, k, j = self._worst()[0]
        return c, k, j

    @property
    def worst_rho(self) -> float:
        return self._worst()[1]

    def worst_case(self) -> dict:
        """The worst case: stiffness, latency, plant corner (factors and values), radius."""
        (c, k, j), rho = self._worst()
        f = self.factors[c]
        return {
            "K_Oo": float(self.K_Oo[k]),
            "latency": int(self.latencies[j]),
            "factors": {p: float(v) for p, v in zip(PLANT_PARAMETERS, f)},
            "parameters": {p: float(self.nominal[p] * v) for p, v in zip(PLANT_PARAMETERS, f)},
            "spectral_radius": rho,
            "time_constant": _time_constant(rho, self.Ts),
        }

    def _region(self, corner: int | None, latency: int) -> np.ndarray:
        mask = np.zeros(self.rho.shape, dtype=bool)
        j = list(self.latencies).index(latency)
        if corner is None:
            mask[:, :, j] = True
        else:
            mask[corner, :, j] = True
        return mask

    def nominal_rho(self, latency: int = 0) -> float:
        """Largest radius over the stiffness grid for the nominal plant at one latency."""
        return self._worst(self._region(0, latency))[1]

    def worst_rho_by_latency(self) -> dict[int, float]:
        """Largest radius of each camera latency."""
        return {int(j): self._worst(self._region(None, int(j)))[1] for j in self.latencies}

    def describe_corner(self, factors) -> str:
        """``m = 7.2e-06 kg (-10 %), ...``: the plant of a corner, readable."""
        parts = []
        for p, f in zip(PLANT_PARAMETERS, factors):
            pct = round((f - 1.0) * 100.0, 6)
            rel = "nominal" if pct == 0 else f"{pct:+g} %"
            parts.append(f"{p} = {self.nominal[p] * f:.4g} {_UNITS[p]} ({rel})")
        return ", ".join(parts)

    def message(self) -> str:
        """One line: pass or refusal, naming the worst case and the bound."""
        w = self.worst_case()
        c = self.worst_index[0]
        tau = w["time_constant"]
        mode = (f"slowest mode time constant {tau:.3g} s" if tau is not None and tau > 0
                else "the closed loop is unstable")
        where = (f"at K_Oo = {w['K_Oo']:.6g} N/m, camera latency {w['latency']} "
                 f"sample{'s' if w['latency'] != 1 else ''}, plant "
                 f"{self.describe_corner(self.factors[c])}")
        bound = f"bound exp(-Ts/tau_max) = {self.bound:.6f} (tau_max = {self.tau_max:g} s)"
        if self.passed:
            return (f"robust-stability certificate passed: worst spectral radius "
                    f"{w['spectral_radius']:.6f} <= {bound} {where} ({mode})")
        return (f"robust-stability certificate refused the design: spectral radius "
                f"{w['spectral_radius']:.6f} > {bound} {where} ({mode}); lower "
                f"controller.K_i, retune observer.w0 (see virco tune) or revise [certificate]")

    def to_json(self) -> dict:
        """For ``design.json``: pass, bound, worst case, the nominal figure and the grid."""
        return {
            "passed": bool(self.passed),
            "bound": float(self.bound),
            "tau_max": float(self.tau_max),
            "worst_case": self.worst_case(),
            "worst_spectral_radius_by_latency": {str(j): r for j, r in
                                                 self.worst_rho_by_latency().items()},
            # The nominal plant (the device's parameters), its worst stiffness, latency 0.
            "nominal_plant_spectral_radius": self.nominal_rho(0),
            "grid": {
                "K_Oo_min": float(self.K_Oo[0]),
                "K_Oo_max": float(self.K_Oo[-1]),
                "n_K_Oo": int(self.K_Oo.size),
                "latencies": [int(j) for j in self.latencies],
                "uncertainty": float(self.uncertainty),
                "corners": "centre and the 16 corners of the box" if self.factors.shape[0] > 1
                           else "nominal plant only",
                "uncertain_parameters": list(PLANT_PARAMETERS),
                "cases": int(self.rho.size),
            },
            "model": "unsaturated firmware law, plant (4) on an elastic oocyte touching at x_u, "
                     "exact zero-order hold of the held current; the observer reads "
                     "x(t_k - latency*Ts)",
        }


def decay_bound(Ts: float, tau_max: float) -> float:
    """``exp(-Ts/tau_max)``, the largest radius the certificate passes, correctly rounded (in
    mpmath: the C library's ``exp`` may differ in its last bit between processors).

    >>> decay_bound(1e-3, 1.0)
    0.999000499833375
    """
    return exact.scalar(lambda mp: mp.exp(-mp.mpf(Ts) / mp.mpf(tau_max)))


def _time_constant(rho: float, Ts: float) -> float | None:
    """``-Ts/ln(rho)`` [s]: the decay time of the slowest mode (negative: growth time)."""
    if not math.isfinite(rho) or rho == 1.0 or rho <= 0.0:
        return None
    return time_constant(rho, Ts)


def certify(design: Design) -> Certificate:
    """Run the certificate with the device's ``[certificate]`` settings.

    Returns the outcome whether it passed or not; :func:`virco.design.assurance.assess`
    raises :class:`CertificateError` on a refusal.
    """
    return start_certify(design).result()


def start_certify(design: Design) -> Deferred:
    """:func:`certify`, its radii computing in threads until ``result()`` (a
    :class:`Certificate`) is asked for; ``cancel()`` drops the work."""
    dev = design.device
    K = np.linspace(dev.K_Oo_min, dev.K_Oo_max, dev.n_K_Oo)
    f = corners(dev.uncertainty)
    lat = np.arange(dev.latency_max + 1)
    radius = _start_radius(design, K[None, :, None], f[:, None, None, :], lat[None, None, :],
                           dev.latency_max)
    bound = decay_bound(dev.Ts, dev.tau_max)

    def matrix_of(index):
        c, k, j = index
        return closed_loop(design, K[k], f[c], lat[j], dev.latency_max).F

    def finish(rho):
        exact = ExactRadii(rho, matrix_of)
        worst = exact.worst()[1]
        passed = bool(np.all(np.isfinite(rho)) and worst <= bound)
        return Certificate(passed=passed, rho=rho, K_Oo=K, factors=f, latencies=lat,
                           bound=bound, tau_max=float(dev.tau_max), Ts=float(dev.Ts),
                           nominal={p: float(getattr(dev, p)) for p in PLANT_PARAMETERS},
                           uncertainty=float(dev.uncertainty), exact=exact)

    return radius.then(finish)
