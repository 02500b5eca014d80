"""How fast the GeLESO's virtual-input estimate converges: the speed side of the w0 trade-off.

Two figures, both for a relative tolerance ``tol`` (default 1 %):

* :func:`slowest_mode_time`: ``ln(1/tol) / min |Re p|`` over the continuous observer poles
  ``p``, the time the slowest observer mode takes to decay by ``tol``;
* :func:`convergence_time`: the *measured* settling time of ``I_hat`` in the discrete observer
  alone, fed the exact samples of the equivalent model (6) after a unit step of the virtual
  input (no coil current). It includes what the poles do not show: the modes' residues (the
  paper's gains leave two pole pairs, docs/design.md "Observer gains") and the discretisation.
"""

from __future__ import annotations

import math

import numpy as np

from .discretize import expm
from .synthesis import Design

__all__ = ["virtual_input_step", "convergence_time", "slowest_mode_time"]


def virtual_input_step(design: Design, n: int) -> np.ndarray:
    """``I_hat_k`` [A] for ``k = 0..n-1`` after a 1 A step of the virtual input at ``t = 0``.

    The true indenter follows eq. (6) with ``i = 0`` and ``I = 1 A`` from rest at ``x_u``; the
    observer starts from ``z = 0`` (its value at rest) and reads ``x(t_k)`` exactly.
    ``I_hat_k`` comes from ``z_k``, the state held before sample k, as in the firmware.
    """
    dev = design.device
    m, K_e = dev.m, dev.K_e
    # Eq. (6) with the step held: [x - x_u, x'] over one sample, zero-order hold of I = 1 A.
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0] = -dev.K_m_c / m
    M[1, 1] = -dev.K_v_c / m
    M[1, 2] = K_e / m
    E = expm(M * dev.Ts)
    Phi, Gam = E[:2, :2], E[:2, 2]
    c_I = np.array([dev.K_m_c / K_e, 0.0, m / K_e, 0.0])
    x = np.zeros(2)
    z = np.zeros(4)
    out = np.empty(n)
    for k in range(n):
        out[k] = c_I @ z
        z = design.Ad @ z + design.Bd[:, 1] * x[0]
        x = Phi @ x + Gam
    return out


def slowest_mode_time(design: Design, tol: float = 1e-2) -> float:
    """Time for the slowest continuous observer mode to decay by ``tol`` [s]."""
    return math.log(1.0 / tol) / float(np.min(np.abs(design.observer_poles.real)))


def convergence_time(design: Design, tol: float = 1e-2) -> float:
    """Settling time of ``I_hat`` after a step of the virtual input, within ``tol`` of it [s].

    The first sample time after which ``|I_hat - I| <= tol |I|`` holds for good; ``inf`` if it
    does not settle within the search window. The window is ten times the decay time of the
    slowest mode of the experiment, the observer's *or* the target model's (5): the step moves
    the indenter along the target model's slow poles (about -13.75 rad/s for Table I), and the
    estimate's error follows that motion, so at large w0 it settles in about 270 ms although
    the observer's own modes decay in 20 ms.
    """
    Ts = design.device.Ts
    slowest = float(np.min(np.abs(np.concatenate([design.observer_poles.real,
                                                  design.target_poles.real]))))
    n = max(200, int(math.ceil(10.0 * math.log(1.0 / tol) / slowest / Ts)))
    err = np.abs(virtual_input_step(design, n) - 1.0)
    outside = np.flatnonzero(err > tol)
    if outside.size == 0:
        return 0.0
    if outside[-1] >= n - 1:
        return math.inf
    return float((outside[-1] + 1) * Ts)
