"""What camera noise does to the coil current and to the indenter: stationary RMS per µm.

The camera reading is ``x(t_k) + n_k`` with ``n`` white (independent from frame to frame) of
RMS ``sigma``. Through the linear closed loop of :mod:`virco.design.loop`,
``s_{k+1} = F s_k + G_noise n_k``, the stationary state covariance solves the discrete
Lyapunov equation

    P = F P F^T + sigma^2 G_noise G_noise^T

and an output ``y = H s`` has RMS ``sqrt(H P H^T)``, proportional to ``sigma``. The figures are
given per µm RMS of camera noise: multiply by the camera's noise (a tenth of a pixel, 0.05 µm, for
the paper's tracker). At w0 = 140 rad/s, K_i = 1e5 A/(m*s) that is about 12 mA RMS of coil
current for 0.05 µm (docs/design.md, "Noise").

The current noise is mostly the observer's: w0 sets how strongly a reading moves ``I_hat``,
which the law feeds straight to the coil. w0 trades this against the convergence speed of the
virtual-input estimate.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import exact
from .loop import PLANT_PARAMETERS, closed_loop
from .spectral import is_stable
from .synthesis import Design

__all__ = ["NoiseFigures", "noise_figures"]

#: The unit of camera noise the figures are given for [m].
PER = 1.0e-6


@dataclasses.dataclass(frozen=True)
class NoiseFigures:
    """Stationary RMS responses to 1 µm RMS of white camera noise, at one operating point.

    Attributes
    ----------
    K_Oo : float
        Oocyte stiffness [N/m].
    latency : int
        Camera latency [samples].
    factors : dict
        True plant parameters relative to the device's.
    current : float
        Coil current RMS [A per µm of camera noise].
    position : float
        True indenter position RMS [µm per µm]: the noise the controller puts into the
        position it is meant to hold.
    estimate : float
        Observer position estimate ``x_hat`` RMS [µm per µm]: how much of the camera noise the
        observer lets through.
    stable : bool
        Without a stable loop there is no stationary covariance; the figures are then inf.
    """

    K_Oo: float
    latency: int
    factors: dict
    current: float
    position: float
    estimate: float
    stable: bool

    def to_json(self) -> dict:
        return {
            "K_Oo": self.K_Oo,
            "latency": self.latency,
            "factors": self.factors,
            "stable": self.stable,
            "current_A_per_um": self.current if self.stable else None,
            "position_um_per_um": self.position if self.stable else None,
            "estimate_um_per_um": self.estimate if self.stable else None,
        }


def noise_figures(design: Design, K_Oo: float = 0.0, factors=None, latency: int = 0
                  ) -> NoiseFigures:
    """Coil-current, position and estimate noise per µm RMS of white camera noise.

    Parameters
    ----------
    design : Design
    K_Oo : float
        Oocyte stiffness [N/m].
    factors : array_like (4,), optional
        True plant parameters relative to the device's (default: nominal).
    latency : int
        Camera latency [samples].
    """
    loop = closed_loop(design, K_Oo, factors, latency)
    F = loop.F
    fac = np.ones(4) if factors is None else np.asarray(factors, dtype=float)
    case = dict(K_Oo=float(K_Oo), latency=int(latency),
                factors={p: float(v) for p, v in zip(PLANT_PARAMETERS, fac)})
    if not is_stable(F):
        return NoiseFigures(current=np.inf, position=np.inf, estimate=np.inf, stable=False,
                            **case)
    G = loop.G_noise * PER           # 1 µm of noise, on the scaled state (entries near 1)
    current, position, estimate = exact.rounded(
        lambda: _rms(F, G, (loop.H_current, loop.H_position / PER, loop.H_estimate / PER)))
    return NoiseFigures(current=current, position=position, estimate=estimate, stable=True,
                        **case)


def _rms(F, G, outputs) -> list:
    """``sqrt(H P H')`` of each output ``H``, with ``P = F P F' + G G'``, in :mod:`mpmath` (the
    loop's double matrices taken exactly): a function of their bits alone, which a LAPACK
    solver's result is not."""
    m = exact.mp()
    g = exact.matrix(np.asarray(G, dtype=float))
    P = exact.solve_discrete_lyapunov(F, g * g.T)
    out = []
    for H in outputs:
        h = exact.matrix(np.asarray(H, dtype=float))
        out.append(m.sqrt(max((h.T * P * h)[0, 0], m.mpf(0))))
    return out
