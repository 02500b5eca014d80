"""Force estimate and stiffness extraction (harness/experiments/stiffness.py).

Everything is checked against the simulated plant's truth (its force, its stiffness, its
contact point) or against synthetic data whose parameters are known.
"""

from __future__ import annotations

import numpy as np
import pytest

from virco.harness.world.camera import Camera
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.world.plant import Indenter
from virco.harness.experiments.scenarios import make_oocyte
from virco.harness.experiments.stiffness import branches, fit_contact, force_estimate_error

#: Camera noise of the instrument [m RMS] (a tenth of a pixel).
NOISE = 0.05e-6


def _synthetic(model, k, x0, sigma, rho, seed, n=2000):
    """A loading branch from 2 µm before contact to 10 µm, AR(1) noise of RMS sigma [N]."""
    rng = np.random.default_rng(seed)
    x = np.linspace(-2e-6, 10e-6, n)
    expo = 1.0 if model == "linear" else 1.5
    w = rng.standard_normal(n)
    noise = np.empty(n)
    noise[0] = w[0]
    for i in range(1, n):
        noise[i] = rho * noise[i - 1] + np.sqrt(1 - rho * rho) * w[i]
    return x, k * np.maximum(x - x0, 0.0) ** expo + sigma * noise


@pytest.mark.parametrize("model,k", [("linear", 0.02), ("hertz", 6.32)])
@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_fit_recovers_synthetic_parameters_within_its_uncertainty(model, k, rho):
    """Known k and contact point 0.3 µm, 4 nN of noise (the VIRCO estimate's, white or
    correlated like an observer output). Over 20 seeds the fitted k lies within 2 standard
    errors of the truth in at least 80 % of them (95 % expected for a correct error) and the
    contact point is found within 0.1 µm (linear; 0.2 µm for Hertz, whose force leaves the
    axis with zero slope): the uncertainty is honest, also for correlated noise."""
    hits = 0
    for seed in range(20):
        x, P = _synthetic(model, k, 0.3e-6, 4e-9, rho, seed)
        fit = fit_contact(x, P, model)
        hits += abs(fit.stiffness - k) <= 2 * fit.stiffness_std
        assert abs(fit.contact - 0.3e-6) < (0.1e-6 if model == "linear" else 0.2e-6)
        assert fit.relative_std < 0.05
    assert hits >= 16, hits


def _run(make_firmware, model, K_Oo, camera, ramp_time=1.0, controller="virco"):
    device, fw = make_firmware(controller=controller)
    x_c = device.x_u
    _, x_ref = load_unload_reference(x_c, device.Ts, ramp_time=ramp_time)
    plant = Indenter(device, make_oocyte(model, K_Oo, x_c), x0=x_ref[0])
    return device, run_closed_loop(fw, plant, x_ref, camera=camera, Ts=device.Ts)


@pytest.mark.slow
@pytest.mark.parametrize("model,truth", [("elastic", 0.02), ("hertz", 0.02 / np.sqrt(10e-6))])
def test_stiffness_from_simulated_test_within_5_percent(make_firmware, model, truth):
    """VIRCO's load-unload with 0.05 µm camera noise; the loading branch (readings against the
    aligned force estimate) fitted with the model's law and the contact point found from the
    data. Recovers the plant's K_Oo (elastic) or k_H (Hertz) within 5 %
    (measured: 0.05 % and 0.2 %), with a stated uncertainty below 2 %, and the surface
    within 0.1 µm (a fifth of a pixel)."""
    device, tr = _run(make_firmware, model, 0.02, Camera(noise_rms=NOISE, seed=3))
    loading, _ = branches(tr)
    loading[0] = False
    P_hat = -np.concatenate([[np.nan], tr["force_estimate"][:-1]])
    law = "linear" if model == "elastic" else "hertz"
    fit = fit_contact(tr["x_meas"][loading], P_hat[loading], law)
    assert fit.stiffness == pytest.approx(truth, rel=0.05)
    assert fit.relative_std < 0.02
    assert abs(fit.contact - device.x_u) < 0.1e-6


#: Error bounds of the force estimate over a whole load-unload test [N]: (RMS, max), per
#: controller, with an ideal camera (the dynamic error alone) and with 0.05 µm of camera noise.
#: The ramps run at 10 µm/s (elastic) and 20 µm/s (Hertz, viscoelastic: their plant costs
#: 0.35 ms a step), 2x and 4x the paper's 5 µm/s; the dynamic error grows with the speed.
#: Measured: VIRCO ideal 0.33 / 0.64 / 0.75 nN RMS, 2.4 / 2.0 / 5.1 nN max (elastic / Hertz /
#: viscoelastic), noisy 3.6-3.7 nN RMS, 13-14 nN max; the PID's quasi-static estimate ideal
#: 2.9 / 4.1 / 5.2 nN RMS, 15 / 19 / 24 nN max (it neglects inertia and friction, which matter
#: while its indenter oscillates out of contact). The noisy RMS bound, 4.5 nN, is K_e times
#: VIRCO's 12 mA of current noise: the estimate of the force the current rejects is about as
#: noisy as that current. The others leave ~25-50 % over the measured worst case.
FORCE_BOUNDS = {("virco", "ideal"): (1e-9, 7e-9), ("virco", "noisy"): (4.5e-9, 20e-9),
                ("pid", "ideal"): (7e-9, 32e-9)}


@pytest.mark.slow
@pytest.mark.parametrize("model", ["elastic", "hertz", "viscoelastic"])
@pytest.mark.parametrize("controller,camera", [("virco", "ideal"), ("virco", "noisy"),
                                               ("pid", "ideal")])
def test_force_estimate_error_bound(make_firmware, model, controller, camera):
    """F_hat against the plant's true F_Oo, sample by sample, on each oocyte model (the
    estimate after step k against the true force at t_{k+1}), within FORCE_BOUNDS."""
    cam = Camera(noise_rms=NOISE, seed=0) if camera == "noisy" else None
    ramp = 1.0 if model == "elastic" else 0.5  # the Hertz/viscoelastic plant costs 0.35 ms/step
    _, tr = _run(make_firmware, model, 0.02, cam, ramp_time=ramp, controller=controller)
    err = force_estimate_error(tr)
    rms, mx = FORCE_BOUNDS[(controller, camera)]
    assert err["peak"] > 90e-9  # the test really pressed: ~100-200 nN
    assert err["rms"] <= rms and err["max"] <= mx, err
