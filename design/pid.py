"""The PID baseline of Section III: a discrete PID with a filtered derivative, for simulation only.

The paper compares VIRCO with "a PID controller designed from the identified parameters of a
linear model of the system dynamics". This module is that baseline, designed for *one* nominal
oocyte stiffness ``K_Oo_nominal`` and expressed as a :class:`~virco.design.control_law.ControlLaw`
with the same C ABI as VIRCO, so the harness runs both on the same simulated instrument. It is
not certified (``design/certificate.py`` certifies VIRCO only) and its generated files say it is
not for flashing.

Control law at sample k (``e_k = x_ref_k - x^m_k``, the paper's "position error")::

    D_k     = a D_{k-1} + Kd' (e_k - e_{k-1})        filtered derivative, Kd' = Kd (1 - a) / Ts
    u_k     = Kp e_k + I_k + D_k
    i_k     = clamp(u_k, -i_max, i_max)              SATURATED when |u_k| > i_max
    I_{k+1} = clamp(I_k + Ki Ts e_k, -i_max, i_max)  held when saturated and e_k u_k > 0

i.e. ``C(z) = Kp + Ki Ts/(z - 1) + Kd' (z - 1)/(z - a)``, with ``a = exp(-Ts/Tf)`` the pole of a
first-order derivative filter of time constant ``Tf``. Unlike VIRCO (whose current uses the state
held *before* the sample) the PID uses the reading of the sample itself: a textbook PID, and a
sample less of delay than VIRCO has.

Design method: exact discrete pole placement
--------------------------------------------
The plant is model (4) at ``K = K_m + K_Oo_nominal``, discretised exactly under the zero-order
hold of the coil current: ``G(z) = B(z)/A(z)``, ``B`` of degree 1, ``A`` monic of degree 2.
Writing the controller over its denominator, ``C(z) = R(z) / ((z - 1)(z - a))`` with
``R = r0 z^2 + r1 z + r2``, the closed-loop characteristic polynomial is

    P(z) = (z - 1)(z - a) A(z) + B(z) R(z)

which is *linear* in the four unknowns ``(a, r0, r1, r2)``: matching its four non-leading
coefficients to those of the desired monic polynomial is a 4x4 linear system (non-singular when
``A`` and ``B`` are coprime and ``B(1) != 0``). The four desired poles are the continuous poles
``-zeta omega_n +- j omega_n sqrt(1 - zeta^2)``, ``-p_3``, ``-p_4`` of the device's ``[pid]``
section mapped by ``z = exp(s Ts)``. ``(Kp, Ki Ts, Kd')`` then follow from ``R`` by a 3x3 linear
system, and the derivative filter's time constant is ``Tf = -Ts / ln a``: an *output* of the
placement, not a choice (the placement uses all four degrees of freedom of the PID).

Default tuning (device ``[pid]``): omega_n = 45 rad/s, zeta = 0.7, p_3 = 45, p_4 = 90 rad/s at
K_Oo_nominal = 0.02 N/m. It is (to round numbers) the best-tracking design of this family with
zeta = 0.7 whose coil current noise does not exceed VIRCO's (about 12 mA RMS for 0.05 um RMS of
camera noise; it has 10.8 mA), so the two controllers are compared at equal noise.
``docs/experiments.md`` gives the trade-off: faster placements stabilise the free indenter too,
at two to four times the noise.

Estimates (the ABI's accessors)
-------------------------------
* virtual input: 0 (a PID has none);
* position: the last valid reading;
* force: the quasi-static balance of eq. (3), ``F_Oo = K_m (x - x_u) - K_e i``, with the last
  reading and the last current. It neglects inertia and friction (``m x''``, ``K_v x'``), which
  during the paper's slow ramps are small, but not the noise: the reading's noise enters it
  times ``K_m`` and the current's times ``K_e``.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from .control_law import (STATUS_MEAS_REJECTED, STATUS_REF_REJECTED, STATUS_SATURATED,
                          ControlLaw, _Table)
from .device import Device
from .eslkf import make_eslkf
from .force_law import eslkf_force, eslkf_state_names, eslkf_step
from .loop import plant_zoh
from .synthesis import X_SCALE

__all__ = ["PIDDesign", "pid_design", "make_pid_law", "plant_polynomials", "PID_STATE_NAMES",
           "PID_STATUS_BITS"]

#: The PID's controller state, positions in µm (x_scale), currents in A.
PID_STATE_NAMES = ("I: integral action [A]", "D: filtered derivative action [A]",
                   "dx: last valid (x^m - x_u)/x_scale", "dref: last valid (x_ref - x_u)/x_scale",
                   "i: last current [A] (for the force estimate)")

PID_STATUS_BITS = {
    "SATURATED": (STATUS_SATURATED, "the last step's command was clamped to +-VIRCO_I_MAX"),
    "MEAS_REJECTED": (STATUS_MEAS_REJECTED, "the last camera reading was not finite or outside "
                      "the field of view; the PID used the previous valid reading"),
    "REF_REJECTED": (STATUS_REF_REJECTED, "the last x_ref was not finite or outside the field "
                     "of view; the previous valid reference was held"),
}


def plant_polynomials(device: Device, K_Oo: float, latency: int = 0
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``G(z) = B(z)/A(z)`` of model (4) under a zero-order hold, highest power first.

    Parameters
    ----------
    device : Device
        m, K_v, K_m, K_e, Ts.
    K_Oo : float
        Elastic oocyte stiffness [N/m] (0: the free, unstable indenter).
    latency : int
        Whole samples of camera latency (``z^-latency`` in ``G``).

    Returns
    -------
    B : ndarray (2,)
        ``[b1, b0]`` [m/A].
    A : ndarray (3 + latency,)
        Monic denominator ``z^latency (z^2 + a1 z + a0)``.
    """
    Ap, Bp = plant_zoh(device.m, device.K_v, device.K_m, device.K_e, K_Oo, device.Ts)
    # C adj(zI - Ap) Bp with C = [1, 0]: (z - Ap11) Bp0 + Ap01 Bp1.
    B = np.array([Bp[0], Ap[0, 1] * Bp[1] - Ap[1, 1] * Bp[0]])
    A = np.array([1.0, -np.trace(Ap), np.linalg.det(Ap)])
    return B, np.concatenate([A, np.zeros(int(latency))])


@dataclasses.dataclass(frozen=True)
class PIDDesign:
    """A PID baseline designed for one stiffness (SI units).

    Attributes
    ----------
    device : Device
    K_Oo_nominal : float
        Design stiffness [N/m].
    Kp : float
        Proportional gain [A/m].
    Ki : float
        Integral gain [A/(m*s)].
    Kd : float
        Derivative gain [A*s/m] of ``Kd s / (Tf s + 1)``.
    Tf : float
        Derivative filter time constant [s].
    a : float
        Discrete filter pole ``exp(-Ts/Tf)``.
    Kd_d : float
        ``Kd' = Kd (1 - a)/Ts`` [A/m], the gain on the error difference.
    R : ndarray (3,)
        Controller numerator ``[r0, r1, r2]`` over ``(z - 1)(z - a)``.
    poles_c, poles_d : ndarray (4,) complex
        Desired continuous poles [1/s] and their images ``exp(s Ts)``.
    """

    device: Device
    K_Oo_nominal: float
    Kp: float
    Ki: float
    Kd: float
    Tf: float
    a: float
    Kd_d: float
    R: np.ndarray
    poles_c: np.ndarray
    poles_d: np.ndarray

    def characteristic(self, K_Oo: float, latency: int = 0) -> np.ndarray:
        """Closed-loop characteristic polynomial on an elastic oocyte ``K_Oo`` [N/m]."""
        B, A = plant_polynomials(self.device, K_Oo, latency)
        return np.polyadd(np.polymul([1.0, -(1.0 + self.a), self.a], A),
                          np.polymul(B, self.R))

    def closed_loop_poles(self, K_Oo: float, latency: int = 0) -> np.ndarray:
        """Discrete closed-loop poles of the unsaturated PID loop at ``K_Oo``."""
        return np.roots(self.characteristic(K_Oo, latency))

    def spectral_radius(self, K_Oo: float, latency: int = 0) -> float:
        """Largest closed-loop pole modulus at ``K_Oo`` (> 1: unstable)."""
        return float(np.max(np.abs(self.closed_loop_poles(K_Oo, latency))))

    def to_json(self) -> dict:
        """Gains and poles for ``design.json``."""
        def cplx(p):
            return [[float(c.real), float(c.imag)] for c in p]
        return {"method": "exact discrete pole placement on model (4) at K_Oo_nominal, "
                          "ZOH of the coil current",
                "K_Oo_nominal": self.K_Oo_nominal, "Kp": self.Kp, "Ki": self.Ki,
                "Kd": self.Kd, "Tf": self.Tf, "a": self.a, "Kd_d": self.Kd_d,
                "R": self.R.tolist(), "poles_continuous": cplx(self.poles_c),
                "poles_discrete": cplx(self.poles_d)}


def desired_poles(device: Device) -> np.ndarray:
    """The continuous closed-loop poles the ``[pid]`` section asks for [1/s]."""
    w, z = device.omega_n, device.zeta
    pair = w * complex(-z, math.sqrt(1.0 - z * z))
    return np.array([pair, pair.conjugate(), -device.p_3, -device.p_4])


def pid_design(device: Device) -> PIDDesign:
    """Design the PID baseline of a device by exact discrete pole placement (module docstring).

    Raises
    ------
    ValueError
        If the placement needs a derivative filter pole outside (0, 1): no PID with a
        first-order derivative filter realises those poles.
    """
    Ts = device.Ts
    K_nom = device.K_Oo_nominal
    B, A = plant_polynomials(device, K_nom)
    poles_c = desired_poles(device)
    poles_d = np.exp(poles_c * Ts)
    target = np.real(np.poly(poles_d))
    # P(z) = (z^2 - z) A - a (z - 1) A + B (r0 z^2 + r1 z + r2); columns: a, r0, r1, r2.
    base = np.polymul([1.0, -1.0, 0.0], A)
    columns = [np.polymul([-1.0, 1.0], A), np.polymul(B, [1.0, 0.0, 0.0]),
               np.polymul(B, [1.0, 0.0]), B]
    M = np.column_stack([np.pad(c, (5 - c.size, 0)) for c in columns])[1:]
    a, r0, r1, r2 = np.linalg.solve(M, (target - base)[1:])
    if not 0.0 < a < 1.0:
        raise ValueError(f"[pid] poles {poles_c}: the placement needs a derivative filter pole "
                         f"a = {a:.6g}, outside (0, 1); choose faster p_4 or slower omega_n")
    # R = Kp (z - 1)(z - a) + Ki Ts (z - a) + Kd' (z - 1)^2, coefficient by coefficient.
    S = np.array([[1.0, 0.0, 1.0], [-(1.0 + a), 1.0, -2.0], [a, -a, 1.0]])
    Kp, KiTs, Kd_d = np.linalg.solve(S, [r0, r1, r2])
    Tf = -Ts / math.log(a)
    return PIDDesign(device=device, K_Oo_nominal=K_nom, Kp=float(Kp), Ki=float(KiTs / Ts),
                     Kd=float(Kd_d * Ts / (1.0 - a)), Tf=Tf, a=float(a), Kd_d=float(Kd_d),
                     R=np.array([r0, r1, r2]), poles_c=poles_c, poles_d=poles_d)


def make_pid_law(design) -> ControlLaw:
    """The PID baseline as firmware functions (same signatures as VIRCO's).

    Parameters
    ----------
    design : virco.design.synthesis.Design or Device
        Only its device is read (the registry of laws passes VIRCO's design object).
    """
    dev = design if isinstance(design, Device) else design.device
    pid = pid_design(dev)
    t = _Table()
    x_u = t.scalar("x_u", dev.x_u, "unstable equilibrium in the camera frame [m]")
    inv_x_scale = t.scalar("inv_x_scale", 1.0 / X_SCALE, "1/x_scale [1/m]")
    x_scale = t.scalar("x_scale", X_SCALE, "internal position unit [m]")
    kp = t.scalar("Kp_s", pid.Kp * X_SCALE, "Kp*x_scale, proportional gain [A per µm]")
    ki = t.scalar("KiTs_s", pid.Ki * dev.Ts * X_SCALE, "Ki*Ts*x_scale, integral gain per "
                  "sample [A per µm]")
    kd = t.scalar("Kdd_s", pid.Kd_d * X_SCALE, "Kd*(1-a)/Ts*x_scale, gain on the error "
                  "difference [A per µm]")
    a = t.scalar("a", pid.a, "derivative filter pole exp(-Ts/Tf)")
    i_max = t.scalar("i_max", dev.i_max, "coil current limit [A]")
    x_min = t.scalar("x_min", dev.x_min, "lower edge of the field of view [m]")
    x_max = t.scalar("x_max", dev.x_max, "upper edge of the field of view [m]")
    K_m_s = t.scalar("K_m_s", dev.K_m * X_SCALE, "K_m*x_scale, magnetic spring [N per µm]")
    K_e = t.scalar("K_e", dev.K_e, "coil electric stiffness [N/A]")

    # The ES-LKF observes the baseline's loop as it observes VIRCO's: the same ABI.
    eslkf = make_eslkf(dev)
    state_names = PID_STATE_NAMES + eslkf_state_names(eslkf)
    xs = ca.SX.sym("xs", len(state_names))
    I, D, dx_last, dref_last, i_last = (xs[k] for k in range(5))
    es = xs[len(PID_STATE_NAMES):]
    x_meas = ca.SX.sym("x_meas")
    x_ref = ca.SX.sym("x_ref")

    # Every comparison with NaN is false, so NaN and +-inf fail the range tests; if_else
    # selects, so a rejected value cannot leak into the state.
    meas_ok = ca.logic_and(x_meas >= x_min, x_meas <= x_max)
    ref_ok = ca.logic_and(x_ref >= x_min, x_ref <= x_max)
    dx = ca.if_else(meas_ok, (x_meas - x_u) * inv_x_scale, dx_last)
    dref = ca.if_else(ref_ok, (x_ref - x_u) * inv_x_scale, dref_last)
    e = dref - dx
    D_next = a * D + kd * (e - (dref_last - dx_last))
    u = kp * e + I + D_next
    high = u > i_max
    low = u < -i_max
    i = ca.if_else(high, i_max, ca.if_else(low, -i_max, u))
    saturated = ca.logic_or(high, low)
    # Conditional integration: the integrator holds while it would push further into the
    # limit, and alone never asks for more than the full current.
    hold = ca.logic_and(saturated, e * u > 0)
    I_int = I + ki * e
    I_next = ca.if_else(hold, I, ca.if_else(I_int > i_max, i_max,
                                            ca.if_else(I_int < -i_max, -i_max, I_int)))
    # The ES-LKF runs after the step, in a function of its own (as VIRCO's).
    es_inputs, es_next = eslkf_step(t, eslkf, x_u, inv_x_scale)
    xs_next = ca.vertcat(I_next, D_next, dx, dref, i)
    F_eslkf = eslkf_force(t, eslkf, es)
    p = t.vector()
    status = (ca.if_else(saturated, STATUS_SATURATED, 0)
              + ca.if_else(meas_ok, 0, STATUS_MEAS_REJECTED)
              + ca.if_else(ref_ok, 0, STATUS_REF_REJECTED))
    # No integer state and no integer table: the baseline has no counts.
    ns, ip = ca.SX.sym("ns", 0), ca.SX.sym("ip", 0)
    step = ca.Function("pid_core_step", [xs, ns, x_meas, x_ref, p, ip],
                       [i, ca.SX(0, 1), status, ca.if_else(meas_ok, 1, 0), xs_next],
                       ["xs", "ns", "x_meas", "x_ref", "p", "ip"],
                       ["i", "ns_next", "status", "flags", "xs_next"])
    eslkf_f = ca.Function("pid_core_eslkf", [*es_inputs, p], [es_next],
                          ["es", "i", "x_meas", "flags", "p"], ["es_next"])

    # Bumpless: e_{-1} := 0 (dref = dx), so at rest with x_ref = x^m the first current is 0.
    init_ok = ca.logic_and(x_meas >= x_min, x_meas <= x_max)
    start = ca.if_else(init_ok, (x_meas - x_u) * inv_x_scale, 0)
    init = ca.Function("pid_core_init", [x_meas, p, ip],
                       [ca.vertcat(0, 0, start, start, 0, start, 0, 0, 0,
                                   *([start] * eslkf.latency)), ca.SX(0, 1),
                        ca.if_else(init_ok, 0, STATUS_MEAS_REJECTED)],
                       ["x_meas", "p", "ip"], ["xs", "ns", "status"])
    # Quasi-static eq. (3): 0 = K_e i + F_Oo - K_m (x - x_u).
    estimates = ca.Function("pid_core_estimates", [xs, p],
                            [ca.SX(0), x_scale * dx_last + x_u, K_m_s * dx_last - K_e * i_last,
                             F_eslkf],
                            ["xs", "p"], ["I_hat", "x_hat", "F_hat", "F_eslkf"])
    return ControlLaw(step=step, init=init, estimates=estimates, constants=tuple(t.constants),
                      state_names=state_names, status_bits=PID_STATUS_BITS, eslkf=eslkf_f,
                      n_law_state=len(PID_STATE_NAMES), view=(dev.x_min, dev.x_max))
