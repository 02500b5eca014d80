"""The Monte Carlo certification sweep of ``virco sweep``: what each trial draws.

Each trial is a row of :data:`virco.harness.runners.batch.TRIAL_DTYPE`: the oocyte model and
stiffness, the camera's noise and latency, and the true m, K_v, K_m, K_e within the
certificate's box. :func:`draw_trials` makes them, reproducibly per ``(seed, trial)``, and
:func:`virco.harness.runners.batch.run_parallel` runs them in C against the load/unload
reference of :func:`reference`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..runners.batch import MODELS, TRIAL_DTYPE
from .closed_loop import load_unload_reference

__all__ = ["Ranges", "reference", "draw_trials"]


@dataclasses.dataclass(frozen=True)
class Ranges:
    """What a sweep trial draws, uniformly unless said otherwise.

    Attributes
    ----------
    stiffness : (float, float)
        Oocyte stiffness [N/m], the paper's measured range: K_Oo of the elastic oocyte; the
        secant stiffness F/d at 10 µm of the Hertz oocyte (k_H = K/sqrt(10 µm)); the
        instantaneous stiffness k_inf + k_1 of the viscoelastic one (k_inf = k_1 = K/2).
    tau : (float, float)
        Relaxation time of the viscoelastic oocyte [s] (harness/world/oocyte.py: 0.1-1 s).
    noise_rms : (float, float)
        Camera tracking noise RMS [m]: up to a fifth of the 0.5 µm pixel.
    latency : (int, int)
        Camera latency [frames], inclusive; by default up to the certificate's latency_max.
    uncertainty : float or None
        Relative box of m, K_v, K_m, K_e around the device values; None: the device file's
        [certificate] uncertainty (the box the certificate covers).
    """

    stiffness: tuple[float, float] = (0.006, 0.05)
    tau: tuple[float, float] = (0.1, 1.0)
    noise_rms: tuple[float, float] = (0.0, 0.1e-6)
    latency: tuple[int, int] | None = None
    uncertainty: float | None = None


def reference(device, approach: float = 2e-6, depth: float = 10e-6) -> np.ndarray:
    """The paper's load/unload reference (the surface at x_u), as ``virco simulate`` runs it."""
    return load_unload_reference(device.x_u, device.Ts, approach, depth)[1]


def draw_trials(device, n: int, seed: int, ranges: Ranges = Ranges(), first: int = 0,
                x0: float | None = None) -> np.ndarray:
    """Trials ``first .. first + n - 1`` of a sweep with ``seed`` (TRIAL_DTYPE rows).

    Every trial draws, from its own generator ``default_rng([seed, k])`` and in this order: the
    oocyte model, its stiffness, its relaxation time, the camera noise and latency, the four
    relative deviations of m, K_v, K_m, K_e, and the camera's noise seed.
    """
    u = device.uncertainty if ranges.uncertainty is None else ranges.uncertainty
    lat = ranges.latency if ranges.latency is not None else (0, int(device.latency_max))
    x0 = reference(device)[0] if x0 is None else x0
    out = np.zeros(n, TRIAL_DTYPE)
    for row, k in zip(out, range(first, first + n)):
        rng = np.random.default_rng([seed, k])
        model = int(rng.integers(0, len(MODELS)))
        K = rng.uniform(*ranges.stiffness)
        tau = rng.uniform(*ranges.tau)
        noise = rng.uniform(*ranges.noise_rms)
        latency = int(rng.integers(lat[0], lat[1] + 1))
        f = rng.uniform(1.0 - u, 1.0 + u, 4)
        row["m"], row["K_v"] = device.m * f[0], device.K_v * f[1]
        row["K_m"], row["K_e"] = device.K_m * f[2], device.K_e * f[3]
        row["x_u"], row["x_c"], row["x0"] = device.x_u, device.x_u, x0
        row["model"], row["latency"], row["noise_rms"] = model, latency, noise
        row["seed"] = int(rng.integers(0, 2**63))
        if MODELS[model] == "elastic":
            row["k"] = K
        elif MODELS[model] == "hertz":
            row["k"] = K / np.sqrt(10e-6)
        else:
            row["k"], row["k1"], row["tau"] = K / 2, K / 2, tau
    return out
