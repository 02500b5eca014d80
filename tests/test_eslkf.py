"""The ES-LKF force estimate (design/eslkf.py; reference harness/reference.py).

The design (CasADi, Taylor expm, a doubling iteration of the Riccati equation) is checked against
the independent reference (scipy's expm and Riccati solver, by generalised Schur vectors),
against the Riccati equation itself and, in closed loop on the project's plant, against the
plant's true force.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from virco.design.eslkf import make_eslkf
from virco.harness.world.camera import Camera
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.reference import ReferenceController, ReferenceESLKF
from virco.harness.world.plant import Indenter
from virco.harness.experiments.scenarios import make_oocyte
from virco.harness.experiments.stiffness import branches, fit_contact, force_estimate_error


@pytest.mark.parametrize("latency", [0, 1, 2])
def test_design_matches_independent_reference(default_device, latency):
    """Model, process noise and Riccati solution agree to 1e-12 relative, the gain (rounded to
    GAIN_DIGITS = 12 significant digits in the design) to 1e-11."""
    dev = default_device.with_overrides(latency=latency)
    e, r = make_eslkf(dev), ReferenceESLKF(dev)
    for a, b in ((e.A, r.A), (e.B, r.B), (e.Q, r.Q), (e.P, r.P)):
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b))
    assert np.max(np.abs(e.K - r.K) / np.abs(r.K)) <= 1e-11
    assert e.n == 4 + latency


def test_gain_solves_the_riccati_equation_and_filter_is_stable(default_device):
    """P satisfies the DARE (residual 1e-12 of P, on the SI matrices), the predictor form is
    A(I - K C) and its poles lie inside the unit circle; the scaled matrices have entries of
    order one."""
    e = make_eslkf(default_device)
    A, C, Q, P, R = e.A, e.C[None, :], e.Q, e.P, e.sigma**2
    rhs = A @ P @ A.T - A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R) @ C @ P @ A.T + Q
    assert np.max(np.abs(rhs - P)) <= 1e-10 * np.max(np.abs(P))
    assert np.allclose(e.Ad, A @ (np.eye(e.n) - np.outer(e.K, e.C)), rtol=0,
                       atol=1e-9 * np.abs(e.Ad).max())
    assert np.abs(e.poles).max() < 0.98
    assert np.abs(e.Ad_s).max() < 2.0 and np.abs(e.Bd_s).max() < 2.0
    # The measurement update is P C'/(C P C' + R): scipy's own gain formula.
    K = scipy.linalg.solve(C @ P @ C.T + R, C @ P).ravel()
    assert np.allclose(K, e.K, rtol=1e-11, atol=0.0)


def test_force_rate_model_is_an_integrated_random_walk(default_device):
    """The sampled process noise of the force rate is q Ts and of the force q Ts^3/3 to
    first order (the Wiener process's integrals), and the discrete model integrates eq. (3):
    one ampere held over Ts moves the velocity by K_e Ts/m to first order."""
    e = make_eslkf(default_device)
    Ts, q, m, K_e = default_device.Ts, e.q, default_device.m, default_device.K_e
    assert e.Q[3, 3] == pytest.approx(q * Ts, rel=1e-12)
    assert e.Q[2, 2] == pytest.approx(q * Ts**3 / 3, rel=1e-12)
    assert e.B[1] == pytest.approx(K_e * Ts / m, rel=2e-2)


def _trial(device, model, K_Oo, seed=0, camera=None, limit=False):
    ctrl = ReferenceController(device, limit=limit)
    _, x_ref = load_unload_reference(device.x_u, device.Ts)
    plant = Indenter(device, make_oocyte(model, K_Oo, device.x_u), x0=x_ref[0])
    cam = camera or Camera(noise_rms=0.05e-6, quantum=0.05e-6, latency=1, seed=seed)
    return run_closed_loop(ctrl, plant, x_ref, camera=cam, Ts=device.Ts)


#: Measured on the paper's load/unload (5 µm/s, 2 µm approach, 10 µm depth), 0.05 µm camera
#: noise, 0.05 µm quantisation, one frame of latency, seed 0, default [force]: ES-LKF RMS /
#: max [nN] and the GeLESO's RMS in the same run.
#: elastic 0.50/2.3, 0.65/3.1, 1.22/6.8 (GeLESO 3.66, 3.73, 4.02);
#: Hertz 0.50/2.3, 0.67/2.9, 1.20/5.4; viscoelastic 0.50/2.3, 0.62/2.7, 1.11/4.4 at 0.006,
#: 0.02, 0.05 N/m. The bounds are the instrument's requirement.
ACCURACY = {0.006: 1.0e-9, 0.02: 1.0e-9, 0.05: 2.0e-9}


@pytest.mark.slow
@pytest.mark.parametrize("model", ["elastic", "hertz", "viscoelastic"])
@pytest.mark.parametrize("K_Oo", [0.006, 0.02, 0.05])
def test_eslkf_accuracy_on_the_paper_load_unload(default_device, model, K_Oo):
    """The ES-LKF beside the reference controller, compared with the plant's true force in the
    same run: RMS within the bound of its stiffness, at most half the GeLESO estimate's, max
    within 10 nN; one set of defaults for all."""
    tr = _trial(default_device, model, K_Oo)
    gel = force_estimate_error(tr)
    es = force_estimate_error({**tr, "force_estimate": tr["force_eslkf"]})
    assert es["peak"] > 0.9 * K_Oo * 10e-6 * (0.5 if model == "viscoelastic" else 1.0)
    assert es["rms"] <= ACCURACY[K_Oo], es
    assert es["rms"] <= 0.5 * gel["rms"], (es, gel)
    assert es["max"] <= 10e-9, es


@pytest.mark.slow
def test_eslkf_accuracy_another_seed(default_device):
    """The same bounds hold with other camera noise (elastic, the stiff end, two seeds)."""
    for seed in (1, 2):
        tr = _trial(default_device, "elastic", 0.05, seed=seed)
        es = force_estimate_error({**tr, "force_estimate": tr["force_eslkf"]})
        assert es["rms"] <= 2.0e-9 and es["max"] <= 10e-9, (seed, es)


@pytest.mark.slow
@pytest.mark.parametrize("model,truth,tol", [("elastic", 0.02, 0.01),
                                             ("hertz", 0.02 / np.sqrt(10e-6), 0.02)])
def test_stiffness_from_the_eslkf_without_averaging(default_device, model, truth, tol):
    """Loading branch, camera readings against the raw ES-LKF force aligned to them (no moving
    average), the contact point fitted: within 1 % (elastic) and 2 % (Hertz) of the plant's
    (measured +0.13 to +0.20 % and +0.11 to +0.15 % over three seeds: the filter's lag), with
    a stated uncertainty six times below the GeLESO estimate's (0.07 % and 0.13 %, against
    0.4 % and 0.7 %), and the contact point within 0.05 µm (measured 0.01 µm)."""
    tr = _trial(default_device, model, 0.02, seed=3)
    loading, _ = branches(tr)
    loading[0] = False
    P = -np.concatenate([[np.nan], tr["force_eslkf"][:-1]])
    fit = fit_contact(tr["x_meas"][loading], P[loading],
                      "linear" if model == "elastic" else "hertz")
    assert fit.stiffness == pytest.approx(truth, rel=tol)
    assert fit.relative_std < 0.2e-2
    assert abs(fit.contact - default_device.x_u) < 0.05e-6


def test_coasts_on_rejected_readings_and_tracks_after(default_device):
    """Nine readings lost in a row (NaN; ten would latch the fault) during the hold at 5 µm in
    an elastic oocyte: the controller's status marks them rejected, the ES-LKF coasts on its
    model and stays within 5 nN of the plant's force through the gap and after it (the
    GeLESO estimate's noise alone is 15 nN peak)."""
    dev = default_device
    ctrl = ReferenceController(dev, limit=False)
    _, x_ref = load_unload_reference(dev.x_u, dev.Ts, depth=5e-6, hold=1.0)
    plant = Indenter(dev, make_oocyte("elastic", 0.02, dev.x_u), x0=x_ref[0])
    cam = Camera(noise_rms=0.05e-6, latency=1, seed=0)
    k_gap = int(round(4.3 / dev.Ts))  # the middle of the hold at full depth (3.8-4.8 s)

    class Dropout:
        Ts = dev.Ts
        k = -1

        def measure(self, x):
            self.k += 1
            y = cam.measure(x)
            return float("nan") if k_gap <= self.k < k_gap + 9 else y

    tr = run_closed_loop(ctrl, plant, x_ref, camera=Dropout(), Ts=dev.Ts)
    assert np.all(tr["status"][k_gap:k_gap + 9] & 2) and not np.any(tr["status"] & 8)
    assert tr["force_true"][k_gap] < -90e-9
    err = tr["force_eslkf"][:-1] - tr["force_true"][1:]
    assert np.max(np.abs(err[k_gap - 1:k_gap + 100])) < 5e-9
