"""Contact laws of an oocyte facing the indenter tip.

Each model has its rest surface at ``x_c`` on the +x side of the indenter (camera frame, [m]);
``x_c`` is a plain attribute and may be changed between plant steps (withdrawing the pipette).
Indentation is ``d = x - x_c``. A model returns ``F_Oo``, the force of eq. (3): the oocyte's force
*on the indenter*, <= 0 in contact (it pushes the indenter back towards -x) and exactly 0 out of
contact. The force is continuous across the contact boundary for every model here, so the
indenter's vector field is continuous and contact can be lost and regained without chattering.

Internal state (viscoelastic model) lives in ``state``; the plant advances it together with the
indenter.

Parameter sources
-----------------
* Stiffness range 0.006-0.05 N/m: EggSense measurements on human oocytes, Section II of the
  VIRCO paper (Table I, K_Oo in [0, 0.05] N/m).
* Zona pellucida Young's modulus of order 2-25 kPa (mouse, micro tactile sensor: 8.3 +- 5.2 kPa
  at MII, 22.8 kPa at GV; Murayama et al., Human Cell 19(4), 2006); AFM on whole human oocytes:
  Andolfi et al., Integr. Biol. 8:886, 2016. Used by :meth:`HertzOocyte.from_modulus`.
* Viscoelasticity: the VIRCO paper finds the oocyte viscoelastic (Fig. 6); a standard linear
  solid (Zener) was used for human zygotes by Yanez et al., Nat. Commun. 7:10809, 2016
  (micropipette aspiration). Relaxation times of order 0.1-1 s; the default tau = 0.3 s is a
  representative choice, not a fitted value.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["Oocyte", "ElasticOocyte", "HertzOocyte", "ViscoelasticOocyte"]


class Oocyte:
    """Interface of a contact law (subclass and override the methods below).

    Attributes
    ----------
    x_c : float
        Rest position of the oocyte surface [m].
    state : ndarray
        Internal state (empty for memoryless laws).
    linear_stiffness : float or None
        K_Oo [N/m] when the law is exactly ``F = -K_Oo*d`` for d > 0 (the plant then uses its
        exact piecewise-linear integrator), else None.
    """

    linear_stiffness: float | None = None

    def __init__(self, x_c: float = 0.0):
        self.x_c = float(x_c)
        self.state = np.zeros(0)

    def gap(self, x: float, w: np.ndarray) -> float:
        """Signed overlap between tip and current surface [m]; contact iff > 0."""
        return x - self.x_c

    def contact_force(self, x: float, w: np.ndarray) -> float:
        """F_Oo [N] when in contact (must vanish where ``gap`` does)."""
        raise NotImplementedError

    def state_rate(self, x: float, w: np.ndarray, contact: bool) -> np.ndarray:
        """Time derivative of the internal state."""
        return np.zeros(0)

    def force(self, x: float) -> float:
        """F_Oo [N] for the indenter at x with the current internal state."""
        return self.contact_force(x, self.state) if self.gap(x, self.state) > 0.0 else 0.0

    def reset(self) -> None:
        """Return the internal state to the undeformed oocyte."""
        self.state = np.zeros_like(self.state)


class ElasticOocyte(Oocyte):
    """The paper's dummy oocyte: ``F_Oo = -K_Oo*d`` for d > 0.

    Parameters
    ----------
    K_Oo : float
        Stiffness [N/m], the paper's range is [0, 0.05].
    x_c : float
        Surface position [m].
    """

    def __init__(self, K_Oo: float, x_c: float = 0.0):
        super().__init__(x_c)
        if not (math.isfinite(K_Oo) and K_Oo >= 0.0):
            raise ValueError(f"K_Oo must be finite and >= 0, got {K_Oo!r}")
        self.K_Oo = float(K_Oo)
        self.linear_stiffness = self.K_Oo

    def contact_force(self, x, w):
        return -self.K_Oo * max(x - self.x_c, 0.0)


class HertzOocyte(Oocyte):
    """Hertzian contact of a spherical tip: ``F_Oo = -k_H*d**1.5`` for d > 0.

    Parameters
    ----------
    k_H : float
        Hertz coefficient [N/m^1.5], ``(4/3) E/(1-nu^2) sqrt(R)`` for a sphere of radius R on a
        half space of modulus E. The default, 6.32 N/m^1.5, gives a secant stiffness
        F/d = 0.02 N/m at 10 um (middle of the paper's range) and a tangent stiffness of 0.03 N/m
        there.
    x_c : float
        Surface position [m].
    """

    def __init__(self, k_H: float = 6.32, x_c: float = 0.0):
        super().__init__(x_c)
        if not (math.isfinite(k_H) and k_H >= 0.0):
            raise ValueError(f"k_H must be finite and >= 0, got {k_H!r}")
        self.k_H = float(k_H)

    @classmethod
    def from_modulus(cls, E: float, R: float, nu: float = 0.5, x_c: float = 0.0):
        """Hertz coefficient from a Young's modulus E [Pa], tip radius R [m], Poisson ratio nu.

        nu = 0.5 (incompressible) is the usual assumption for the zona pellucida.
        """
        return cls(4.0 / 3.0 * E / (1.0 - nu * nu) * math.sqrt(R), x_c)

    def contact_force(self, x, w):
        d = max(x - self.x_c, 0.0)
        return -self.k_H * d * math.sqrt(d)


class ViscoelasticOocyte(Oocyte):
    """Standard linear solid (Zener) in contact with the tip.

    A spring ``k_inf`` in parallel with a Maxwell arm (spring ``k_1`` in series with a dashpot
    ``eta = k_1*tau``). The surface deflection ``s`` is shared by both branches; the dashpot
    extension ``u`` is the internal state (``state = [u]``). The compressive force is
    ``P = k_inf*s + k_1*(s - u)`` and ``u' = (s - u)/tau``.

    * In contact the surface follows the tip, ``s = d = x - x_c``, and ``F_Oo = -P``.
    * Free, ``P = 0`` so the surface sits at ``s_free = k_1*u/(k_inf + k_1)`` and recovers
      (creep recovery) as ``u' = -k_inf*u / ((k_inf + k_1)*tau)``.
    * Contact iff ``d > s_free``, which is exactly ``P > 0``: the oocyte can push, never pull,
      and a tip retracting faster than the surface recovers loses contact early.

    Parameters
    ----------
    k_inf : float
        Relaxed (long-time) stiffness [N/m]; default 0.02.
    k_1 : float
        Stiffness of the relaxing arm [N/m]; default 0.02, so the instantaneous stiffness
        k_inf + k_1 = 0.04 N/m stays in the paper's range.
    tau : float
        Relaxation time eta/k_1 [s]; default 0.3. ``tau = 0`` degenerates to an elastic oocyte
        of stiffness k_inf, ``tau = inf`` to one of stiffness k_inf + k_1 (arm never relaxes).
    x_c : float
        Rest surface position [m].
    """

    def __init__(self, k_inf: float = 0.02, k_1: float = 0.02, tau: float = 0.3,
                 x_c: float = 0.0):
        super().__init__(x_c)
        for name, v in (("k_inf", k_inf), ("k_1", k_1)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (tau >= 0.0):
            raise ValueError(f"tau must be >= 0, got {tau!r}")
        if k_inf + k_1 <= 0.0:
            raise ValueError("k_inf + k_1 must be > 0")
        self.k_inf, self.k_1, self.tau = float(k_inf), float(k_1), float(tau)
        # tau = 0: the dashpot follows instantly, no state; the law is linear elastic (k_inf).
        self.state = np.zeros(0 if self.tau == 0.0 else 1)
        if self.tau == 0.0:
            self.linear_stiffness = None  # integrated by the generic path, on purpose

    def _u(self, w):
        return w[0] if w.size else 0.0

    def surface_deflection(self, w: np.ndarray | None = None) -> float:
        """Free-surface deflection s_free [m] (0 for the undeformed oocyte)."""
        w = self.state if w is None else w
        return self.k_1 * self._u(w) / (self.k_inf + self.k_1)

    def gap(self, x, w):
        return x - self.x_c - self.surface_deflection(w)

    def contact_force(self, x, w):
        if self.tau == 0.0:
            return -self.k_inf * max(x - self.x_c, 0.0)
        d = x - self.x_c
        return -max((self.k_inf + self.k_1) * d - self.k_1 * w[0], 0.0)

    def state_rate(self, x, w, contact):
        if self.tau == 0.0 or math.isinf(self.tau):
            return np.zeros(w.size)
        u = w[0]
        if contact:
            return np.array([(x - self.x_c - u) / self.tau])
        return np.array([-self.k_inf * u / ((self.k_inf + self.k_1) * self.tau)])
