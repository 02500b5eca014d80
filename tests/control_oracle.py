"""The loops of virco built anew with python-control: the outside oracle of the design figures.

Every system here is built from scratch in SI units, from the device's values and the
equations of the paper, with python-control doing the work: ``acker`` for the gains,
``c2d`` for the discretisation, ``feedback`` for the closed loops, ``stability_margins`` for the
margins and ``dlyap`` for the noise. Nothing is taken from :mod:`virco.design.loop`.

The plant is eq. (4) with an elastic oocyte, ``m x'' = -K_v x' - (K_m + K_Oo)(x - x_u) + K_e i``.
The controller (docs/firmware.md, "Timing") at sample k, from the state held before it:
``i = Kff r + K_i q - I_hat(z)``, ``q+ = q + Ts (r - z1)``, ``z+ = Ad z + Bd [i, y]``, with
``I_hat = (K_m_c z1 + m z3)/K_e`` (eq. (11)); ``y`` is the camera's ``x - x_u``, one frame late
with latency 1.
"""

from __future__ import annotations

import warnings

import control  # a test dependency (the "test" extra)
import numpy as np
import scipy.signal


def plant(dev, K_Oo, factors=(1.0, 1.0, 1.0, 1.0)):
    m, K_v, K_m, K_e = (getattr(dev, p) * f for p, f in zip(("m", "K_v", "K_m", "K_e"), factors))
    A = [[0.0, 1.0], [-(K_m + K_Oo) / m, -K_v / m]]
    return control.ss(A, [[0.0], [K_e / m]], [[1.0, 0.0]], [[0.0]])


def observer(dev):
    """The continuous GeLESO (10), A_e - L C_e and B_g, with A_e as the paper prints it in (7)."""
    w0, m, K_e, K_v_c, K_m_c = dev.w0, dev.m, dev.K_e, dev.K_v_c, dev.K_m_c
    A_e = np.array([[0, 1, 0, 0], [0, -K_v_c / m, 1, 0], [0, -K_m_c / m, 0, 1], [0, 0, 0, 0]],
                   dtype=float)
    C_e = np.array([[1.0, 0.0, 0.0, 0.0]])
    if dev.gains == "exact":
        L = np.asarray(control.acker(A_e.T, C_e.T, [-w0] * 4)).reshape(4, 1)
    else:
        L = np.array([[4 * w0], [6 * w0**2], [4 * w0**3], [w0**4]])
    B_e = np.array([[0.0], [K_e / m], [0.0], [0.0]])
    return A_e - L @ C_e, np.hstack([B_e, L]), L.ravel()


def controller(dev, latency=0):
    """Discrete controller from the camera reading y to the current i (r = 0)."""
    A_obs, B_g, _ = observer(dev)
    obs = control.c2d(control.ss(A_obs, B_g, np.eye(4), np.zeros((4, 2))), dev.Ts, "zoh")
    Ad, Bd = np.asarray(obs.A), np.asarray(obs.B)
    cI = np.array([dev.K_m_c / dev.K_e, 0.0, dev.m / dev.K_e, 0.0])
    n = 5 + latency
    A = np.zeros((n, n))
    A[:4, :4] = Ad - np.outer(Bd[:, 0], cI)
    A[:4, 4] = Bd[:, 0] * dev.K_i
    A[4, 0], A[4, 4] = -dev.Ts, 1.0
    B = np.zeros((n, 1))
    C = np.zeros((1, n))
    C[0, :4], C[0, 4] = -cI, dev.K_i
    if latency:
        A[:4, 5] = Bd[:, 1]          # the observer reads the register: y one frame late
        B[5, 0] = 1.0
    else:
        B[:4, 0] = Bd[:, 1]
    return control.ss(A, B, C, np.zeros((1, 1)), dev.Ts)


def discrete_plant(dev, K_Oo, factors=(1.0, 1.0, 1.0, 1.0)):
    return control.c2d(plant(dev, K_Oo, factors), dev.Ts, "zoh")


def closed_loop_radius(dev, K_Oo, factors, latency) -> float:
    P = discrete_plant(dev, K_Oo, factors)
    loop = control.feedback(P, controller(dev, latency), sign=+1)
    return float(np.abs(loop.poles()).max())


def margins_by_control(dev, K_Oo, factors, latency):
    """Loop broken at the coil current: the plant gets w, the firmware runs on its own command,
    so the loop gain is L = -C P and the closed loop is 1 + L = 0."""
    L = -controller(dev, latency) * discrete_plant(dev, K_Oo, factors)
    with warnings.catch_warnings():
        # Across the loop's 14 decades the polynomial coefficients python-control works with are
        # badly conditioned: scipy says so, and python-control falls back to its frequency-
        # response method. Both are expected; the tests' tolerances allow for them.
        warnings.filterwarnings("ignore", category=scipy.signal.BadCoefficients)
        warnings.filterwarnings("ignore", message="stability_margins: Falling back")
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=True)
    # The controller's double pole at z = 1 makes python-control's frequency-response fallback
    # report spurious gain crossings near 0 rad/s: only crossings above 0.3 rad/s are real.
    gains = [g for g, w in zip(np.atleast_1d(gm), np.atleast_1d(wpc)) if w > 0.3]
    phases = [(abs(p), p, w) for p, w in zip(np.atleast_1d(pm), np.atleast_1d(wgc)) if w > 0.3]
    _, pm_min, w_pm = min(phases)
    return (min(g for g in gains if g > 1.0), max(g for g in gains if g < 1.0), pm_min, w_pm)


def noise_by_control(dev, K_Oo, latency, sigma=1e-6):
    """RMS coil current [A] and true position [m] for white camera noise of RMS ``sigma``:
    ``i = C (y + n)``, ``y = P i``, the stationary covariance by ``dlyap``."""
    P = discrete_plant(dev, K_Oo)
    to_current = control.feedback(controller(dev, latency), P, sign=+1)   # n -> i
    to_position = P * to_current                                           # n -> x - x_u
    out = []
    for sys in (to_current, to_position):
        A, B, Cm = (np.asarray(M) for M in (sys.A, sys.B, sys.C))
        X = control.dlyap(A, sigma**2 * B @ B.T)
        out.append(float(np.sqrt((Cm @ X @ Cm.T)[0, 0])))
    return tuple(out)
