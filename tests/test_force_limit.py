"""Force-limited indentation: the limiter in the reference and the stability of its loop.

The outcome is checked on the project's plant (the true force), the stability check of
design/force_limit.py against the reference itself: the limited loop's one-step map is
identified from the reference controller, ES-LKF, camera and plant, and its eigenvalues
compared with the check's.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from virco.design.eslkf import make_eslkf
from virco.design.force_limit import check_limited_loop, limited_loop
from virco.design.synthesis import make_design
from virco.harness.world.camera import Camera
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.world.oocyte import ElasticOocyte
from virco.harness.world.plant import Indenter
from virco.harness.reference import LIMITED, ReferenceController
from virco.harness.experiments.scenarios import make_oocyte

F_MAX = 3e-7


def _limited_run(device, model="elastic", K_Oo=0.05, seed=0):
    dev = device.with_overrides(F_max=F_MAX)
    ctrl = ReferenceController(dev)
    _, x_ref = load_unload_reference(dev.x_u, dev.Ts, depth=15e-6, ramp_time=3.0, hold=1.0)
    plant = Indenter(dev, make_oocyte(model, K_Oo, dev.x_u, 15e-6), x0=x_ref[0])
    cam = Camera(noise_rms=0.05e-6, quantum=0.05e-6, latency=1, seed=seed)
    return run_closed_loop(ctrl, plant, x_ref, camera=cam, Ts=dev.Ts)


def _ripple(tr, settle=0.2):
    """RMS of the true force on the oocyte about F_max while limited, from `settle` s after
    the limit first held to the last limited sample."""
    lim = (tr["status"] & LIMITED) != 0
    idx = np.flatnonzero(lim)
    k0, k1 = idx[0] + int(round(settle / 1e-3)), idx[-1]
    P = -tr["force_true"][k0:k1 + 1]
    return float(np.sqrt(np.mean((P - F_MAX) ** 2))), k1 - k0


@pytest.mark.parametrize("seed", [0, 1])
def test_15_um_into_a_stiff_oocyte_stops_at_F_max(default_device, seed):
    """15 µm asked of a 0.05 N/m oocyte (750 nN) with F_max = 300 nN and the instrument's
    camera: the true force peaks within 1.05 F_max (measured 307.9 and 308.7 nN; 315.8 without
    the brake, limit_brake = 0), the ripple while limited is within 2.2 nN RMS
    (measured 2.01 and 2.11 nN: the loop's own position noise, 0.03 µm, times the stiffness,
    and the brake's share of the speed estimate's noise), and the limit holds for the ~4.6 s
    that the reference asks for more than 6 µm."""
    tr = _limited_run(default_device, seed=seed)
    assert -tr["force_true"].min() <= 1.05 * F_MAX
    ripple, n = _ripple(tr)
    assert ripple <= 2.2e-9 and n > 4000, (ripple, n)
    # The limit lets go: out of contact at the end, back on the reference.
    assert tr["force_true"][-1] == 0.0 and not tr["status"][-1] & LIMITED
    assert abs(tr["x_true"][-1] - tr["x_ref"][-1]) < 0.3e-6


@pytest.mark.slow
@pytest.mark.parametrize("model", ["hertz", "viscoelastic"])
def test_limit_holds_on_the_other_oocyte_models(default_device, model):
    """The same reference into the Hertz and viscoelastic oocytes of secant or instantaneous
    stiffness 0.05 N/m at 15 µm: the peak stays within 1.05 F_max (measured 309.7 and
    303.5 nN) and the ripple within 2.7 nN (2.18 and 2.47 nN: the creeping viscoelastic oocyte
    keeps the indenter moving, and the brake holds the force below F_max by K limit_brake v)."""
    tr = _limited_run(default_device, model)
    assert -tr["force_true"].min() <= 1.05 * F_MAX
    assert np.count_nonzero(tr["status"] & LIMITED) > 2000
    assert _ripple(tr)[0] <= 2.7e-9


@pytest.mark.slow
def test_tracking_unchanged_when_not_limited(default_device):
    """The paper's load/unload at 0.05 N/m (500 nN < F_max = 1 µN) with the instrument's
    camera: the current of every sample is bit-identical to the controller's alone and the
    LIMITED bit never set."""
    _, x_ref = load_unload_reference(default_device.x_u, default_device.Ts)
    runs = []
    for ctrl in (ReferenceController(default_device),
                 ReferenceController(default_device, limit=False)):
        plant = Indenter(default_device, ElasticOocyte(0.05, default_device.x_u), x0=x_ref[0])
        cam = Camera(noise_rms=0.05e-6, quantum=0.05e-6, latency=1, seed=0)
        runs.append(run_closed_loop(ctrl, plant, x_ref, camera=cam, Ts=default_device.Ts))
    assert -runs[0]["force_true"].min() > 450e-9
    assert np.array_equal(runs[0]["i"], runs[1]["i"])
    assert not np.any(runs[0]["status"] & LIMITED)


@pytest.mark.slow
def test_limited_loop_check_passes_for_the_default_and_refuses_a_weak_limit(default_device):
    """Default device: stable over the certificate's grid from the stiffness that can reach
    F_max in the field of view (1e-3 N/m) up to 0.05 N/m, every latency and plant corner.
    A K_limit five times softer than the stiffest oocyte over-drives the capped loop: the
    check says so, at the stiff end."""
    dev = default_device
    check = check_limited_loop(make_design(dev), make_eslkf(dev))
    assert check.passed, check.message()
    assert check.K_Oo[0] == pytest.approx(1e-3) and check.K_Oo[-1] == 0.05
    assert 0.99 < check.at_stiffest()["spectral_radius"] < 0.9975
    weak = dev.with_overrides(K_limit=0.01)
    bad = check_limited_loop(make_design(weak), make_eslkf(weak))
    assert not bad.passed and bad.worst_case()["K_Oo"] == 0.05


def _state(ctrl, plant, cam):
    return np.concatenate([[plant.x - plant.x_u, plant.v], ctrl.z,
                           [ctrl.q, cam._frames[-1] - plant.x_u], ctrl.eslkf.s])


def _set_state(ctrl, plant, cam, s):
    plant.x, plant.v = s[0] + plant.x_u, s[1]
    ctrl.z = s[2:6]
    ctrl.q = s[6]
    cam._frames.clear()
    cam._frames.append(s[7] + plant.x_u)
    ctrl.eslkf.s = s[8:].copy()


@pytest.mark.slow
@pytest.mark.parametrize("K_Oo", [0.006, 0.05])
def test_limited_loop_eigenvalues_match_the_reference(default_device, K_Oo):
    """The reference controller, its ES-LKF and limiter, an ideal camera of one frame's
    latency and the exact plant, held at the limit in an elastic oocyte: one step from 40
    perturbed states gives the loop's affine one-step map by least squares. Its spectral
    radius equals that of design/force_limit.py's model to 1e-10 (measured 1e-12 and 3e-12;
    the models share no code)."""
    dev = default_device.with_overrides(F_max=F_MAX)
    ctrl = ReferenceController(dev)
    # A little noise while settling keeps the readings changing (an exactly still reading
    # would be judged frozen); the one-step maps are then taken with an ideal camera.
    cam = Camera(noise_rms=1e-9, latency=1)
    depth = F_MAX / K_Oo
    plant = Indenter(dev, ElasticOocyte(K_Oo, dev.x_u), x0=dev.x_u + depth)
    x_ref = dev.x_u + depth + 5e-6
    ctrl.init(cam.measure(plant.x))
    for _ in range(20000 if K_Oo < 0.01 else 4000):  # settle at the limit
        i = ctrl.step(cam.measure(plant.x), x_ref)
        plant.step(i)
    assert ctrl.status() & LIMITED
    cam.noise_rms = 0.0
    base = _state(ctrl, plant, cam)
    # Perturbation sizes per state: 10 nm, 10 nm/ms, and the observers' own scales.
    scale = np.abs(base) * 1e-3 + np.concatenate(
        [[1e-8, 1e-5], [1e-8, 1e-5, 1e-3, 1e-1], [1e-11, 1e-8], [1e-8, 1e-5, 1e-11, 1e-9, 1e-8]])
    rng = np.random.default_rng(0)
    X0, X1 = [], []
    for _ in range(40):
        c, p, m = copy.deepcopy(ctrl), copy.deepcopy(plant), copy.deepcopy(cam)
        s0 = base + scale * rng.standard_normal(base.size)
        _set_state(c, p, m, s0)
        i = c.step(m.measure(p.x), x_ref)
        p.step(i)
        assert c.status() & LIMITED and p.in_contact
        X0.append(np.append(s0 / scale, 1.0))
        X1.append(_state(c, p, m) / scale)
    M, *_ = np.linalg.lstsq(np.array(X0), np.array(X1), rcond=None)
    rho_ref = np.abs(np.linalg.eigvals(M.T[:, :-1])).max()
    rho = np.abs(np.linalg.eigvals(limited_loop(make_design(dev), make_eslkf(dev), K_Oo,
                                                latency=1))).max()
    assert rho_ref == pytest.approx(rho, abs=1e-10)


def test_invalid_inputs_are_handled_as_by_the_controller_alone(default_device):
    """Readings and references with NaN, infinities and values outside the field of view,
    far from the force limit: the limited reference gives the controller's currents and status
    words exactly, through a latched fault and a new init (the limiter validates the reference
    as the controller does, and caps the last valid one)."""
    rng = np.random.default_rng(1)
    n = 3000
    x_meas = 0.2e-6 * rng.standard_normal(n)
    x_ref = 2e-6 * rng.standard_normal(n)
    for arr in (x_meas, x_ref):
        bad = rng.random(n) < 0.05
        arr[bad] = rng.choice([np.nan, np.inf, -np.inf, 2e-3, -2e-3], bad.sum())
    x_meas[1000:1900] = np.nan  # a dropout longer than max_dropout latches the fault
    a, b = ReferenceController(default_device), ReferenceController(default_device, limit=False)
    for c in (a, b):
        c.init(0.0)
    seen = 0
    for k in range(n):
        if k == 2000:
            a.init(0.0), b.init(0.0)
        ia, ib = a.step(x_meas[k], x_ref[k]), b.step(x_meas[k], x_ref[k])
        assert ia == ib and a.status() == b.status(), k
        seen |= a.status()
    assert seen & (2 | 4 | 8) == 2 | 4 | 8, seen  # both rejections and the fault occurred


def test_run_is_step_by_step(default_device):
    """ReferenceController.run gives what step and the accessors give, sample by sample."""
    rng = np.random.default_rng(2)
    xm, xr = 0.3e-6 * rng.standard_normal(200), np.linspace(0.0, 3e-6, 200)
    a, b = ReferenceController(default_device), ReferenceController(default_device)
    a.init(0.0), b.init(0.0)
    out = a.run(xm, xr)
    for k in range(200):
        assert out["i"][k] == b.step(xm[k], xr[k]) and out["status"][k] == b.status()
        assert out["force_eslkf"][k] == b.force_eslkf()
        assert out["force_estimate"][k] == b.force_estimate()


def test_not_armed_below_half_F_max(default_device):
    """Out of contact a 200 µm reference step (and back; it saturates the current) is tracked
    exactly as without the limit: below F_max/2 the cap is not even armed."""
    dev = default_device
    runs = []
    for c in (ReferenceController(dev), ReferenceController(dev, limit=False)):
        plant = Indenter(dev, None, x0=dev.x_u)
        # At rest first (the re-acquisition after init ends), then the step.
        k = np.arange(1600)
        x_ref = np.where((k >= 100) & (k < 900), dev.x_u + 200e-6, dev.x_u)
        runs.append(run_closed_loop(c, plant, x_ref, camera=Camera(seed=0), Ts=dev.Ts))
    assert np.array_equal(runs[0]["i"], runs[1]["i"])
    assert not np.any(runs[0]["status"] & LIMITED) and np.any(runs[0]["status"] & 1)


@pytest.mark.slow
@pytest.mark.parametrize("real", ["double", "float"])
def test_the_generated_firmware_limits_the_force(make_firmware, real):
    """The same outcome from the generated firmware (double and float) on the plant: 15 µm
    asked of 0.05 N/m with F_max = 300 nN peaks within 1.1 F_max, ripples within 2.1 nN RMS
    while limited (measured 2.01 nN, double), and flags LIMITED as the reference does."""
    device, fw = make_firmware(real=real, F_max=F_MAX)
    _, x_ref = load_unload_reference(device.x_u, device.Ts, depth=15e-6, ramp_time=3.0, hold=1.0)
    plant = Indenter(device, make_oocyte("elastic", 0.05, device.x_u, 15e-6), x0=x_ref[0])
    cam = Camera(noise_rms=0.05e-6, quantum=0.05e-6, latency=1, seed=0)
    tr = run_closed_loop(fw, plant, x_ref, camera=cam, Ts=device.Ts)
    assert -tr["force_true"].min() <= 1.1 * F_MAX
    ripple, n = _ripple(tr)
    assert ripple <= 2.1e-9 and n > 4000, (ripple, n)
