"""From a device to a complete VIRCO design: gains, discretised observer, scaling, poles.

The firmware stores a *scaled* observer state ``zs = S^-1 z`` with
``S = x_scale * diag(1, w0, w0^2, w0^3)`` and ``x_scale = 1 µm``. In SI units the discrete
observer matrix has a condition number near 1.5e11 (docs/design.md, "Scaling"); scaled by the powers
of ``w0`` every entry of ``S^-1 A_obs S`` is of order ``w0``, which keeps the matrix exponential
to a few squarings and single precision well conditioned. The scaling is internal: every interface
of the firmware and of this module's results is SI. The integrator state is likewise held as
``qs = q / x_scale`` [µm·s].
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import exact, model
from .device import Device

__all__ = ["X_SCALE", "Design", "make_design"]

#: Internal position unit of the firmware [m]: observer and integrator states are held in µm.
X_SCALE = 1.0e-6


@dataclasses.dataclass(frozen=True)
class Design:
    """Everything derived from a device, in SI units unless a name says ``_s`` (scaled).

    Attributes
    ----------
    device : Device
    L : (4,) ndarray
        GeLESO gains [1/s, 1/s², 1/s³, 1/s⁴].
    A_obs, B_g : ndarray
        Continuous observer (10), state ``[x_hat - x_u, v_hat, z3, z4]``, input ``[i, x^m - x_u]``.
    Ad, Bd : ndarray
        Discrete observer in SI units: ``z[k+1] = Ad z[k] + Bd [i_k, x^m_k - x_u]``.
    S : (4,) ndarray
        Diagonal of the state scaling ``z = diag(S) zs``.
    Ad_s, Bd_s : ndarray
        Discrete observer on the scaled state with input ``[i_k, (x^m_k - x_u)/x_scale]``.
    Kff : float
        ``K_m_c / K_e`` [A/m], the target model's static inverse.
    observer_poles, observer_poles_d : ndarray
        Continuous eigenvalues of ``A_obs`` [rad/s] and discrete eigenvalues of ``Ad``.
    plant_poles, target_poles : ndarray
        Continuous poles of the free indenter (4) with ``K_Oo = 0`` and of the target model (5).
    """

    device: Device
    L: np.ndarray
    A_obs: np.ndarray
    B_g: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    S: np.ndarray
    Ad_s: np.ndarray
    Bd_s: np.ndarray
    Kff: float
    observer_poles: np.ndarray
    observer_poles_d: np.ndarray
    plant_poles: np.ndarray
    target_poles: np.ndarray

    def plant_poles_at(self, K_Oo: float) -> np.ndarray:
        """Continuous poles of eq. (4) with an elastic oocyte of stiffness ``K_Oo`` [N/m]."""
        return _plant_poles(self.device, K_Oo)

    def to_json(self) -> dict:
        """The derived values for ``design.json`` (plain lists; complex poles as [re, im])."""
        def cplx(p):
            return [[float(c.real), float(c.imag)] for c in p]
        return {
            "L": self.L.tolist(),
            "Kff": self.Kff,
            "A_obs": self.A_obs.tolist(),
            "B_g": self.B_g.tolist(),
            "discretisation": self.device.method,
            "Ad": self.Ad.tolist(),
            "Bd": self.Bd.tolist(),
            "scaling": {"x_scale": X_SCALE, "S": self.S.tolist(),
                        "Ad_s": self.Ad_s.tolist(), "Bd_s": self.Bd_s.tolist()},
            "poles": {
                "observer_continuous": cplx(self.observer_poles),
                "observer_discrete": cplx(self.observer_poles_d),
                "observer_discrete_modulus": np.abs(self.observer_poles_d).tolist(),
                "plant_free": cplx(self.plant_poles),
                "target_model": cplx(self.target_poles),
            },
        }


def _plant_poles(device: Device, K_Oo: float) -> np.ndarray:
    sym = model.symbols()
    k = model.ca.SX.sym("K_Oo")
    A, _ = model.plant_matrices(sym, k)
    return exact.sorted_poles(exact.rounded(
        lambda: exact.eigvals(model.numeric_exact(A, sym, device, K_Oo=(k, K_Oo)))))


def make_design(device: Device) -> Design:
    """Compute the discrete VIRCO design of a validated device.

    Every number is computed in high precision from the device's values and rounded once
    (:mod:`virco.design.exact`): the same on every machine.
    """
    sym = model.symbols()
    geleso = model.geleso_matrices(sym, device.gains)
    A_t, _ = model.target_matrices(sym)
    w0 = device.w0
    in_scale = [1.0, X_SCALE]

    def compute():
        mp = exact.mp()
        L = model.numeric_exact(geleso["L"], sym, device)
        A_obs = model.numeric_exact(geleso["A_obs"], sym, device)
        B_g = model.numeric_exact(geleso["B_g"], sym, device)
        S = [mp.mpf(X_SCALE) * mp.mpf(w0) ** k for k in range(4)]
        return {"L": L, "A_obs": A_obs, "B_g": B_g, "S": S,
                "poles_c": exact.eigvals(A_obs),
                "target": exact.eigvals(model.numeric_exact(A_t, sym, device))}

    first = exact.rounded(compute)
    S = np.array(first["S"])

    def discrete():
        # On the state scaled by the rounded S (the firmware's own scaling), exactly.
        mp = exact.mp()
        A_obs = model.numeric_exact(geleso["A_obs"], sym, device)
        B_g = model.numeric_exact(geleso["B_g"], sym, device)
        A_s = mp.matrix(4, 4)
        B_s = mp.matrix(4, 2)
        for r in range(4):
            for c in range(4):
                A_s[r, c] = A_obs[r, c] * mp.mpf(S[c]) / mp.mpf(S[r])
            for c in range(2):
                B_s[r, c] = B_g[r, c] * mp.mpf(in_scale[c]) / mp.mpf(S[r])
        Ad_s, Bd_s = exact.zoh(A_s, B_s, device.Ts, device.method)
        Ad = mp.matrix(4, 4)
        Bd = mp.matrix(4, 2)
        for r in range(4):
            for c in range(4):
                Ad[r, c] = Ad_s[r, c] * mp.mpf(S[r]) / mp.mpf(S[c])
            for c in range(2):
                Bd[r, c] = Bd_s[r, c] * mp.mpf(S[r]) / mp.mpf(in_scale[c])
        return {"Ad_s": Ad_s, "Bd_s": Bd_s, "Ad": Ad, "Bd": Bd}

    d = exact.rounded(discrete)
    # The discrete poles are those of the matrix the firmware holds (its rounded entries).
    poles_d = exact.rounded(lambda: exact.eigvals(exact.matrix(d["Ad_s"])))
    return Design(
        device=device,
        L=first["L"].ravel(),
        A_obs=first["A_obs"],
        B_g=first["B_g"],
        Ad=d["Ad"],
        Bd=d["Bd"],
        S=S,
        Ad_s=d["Ad_s"],
        Bd_s=d["Bd_s"],
        Kff=device.K_m_c / device.K_e,
        observer_poles=exact.sorted_poles(first["poles_c"]),
        observer_poles_d=exact.sorted_poles(poles_d),
        plant_poles=_plant_poles(device, 0.0),
        target_poles=exact.sorted_poles(first["target"]),
    )
