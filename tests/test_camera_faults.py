"""Outcomes of a failing camera on the simulated instrument: frozen, dropping out, returning.

The generated firmware (double, checked in) runs the load/unload test
(harness/experiments/scenarios.py) on
the project's plant with the three oocyte models, soft (0.006 N/m) and stiff (0.05 N/m), and a
camera of 0.05 µm pixels, one frame of latency and 0.02 µm (or no) noise, whose link fails as
harness/world/camera.py injects it. docs/firmware.md, "Safety envelope", gives the rules and the
measured margins these bounds sit near.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import hold_current, safe_currents

from virco.codegen.golden import GOLDEN
from virco.design.control_law import (STATUS_FAULT, STATUS_FROZEN, STATUS_MEAS_REJECTED,
                                      STATUS_SATURATED)
from virco.harness.world.camera import Camera
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.runners.firmware import Firmware
from virco.harness.world.plant import Indenter
from virco.harness.experiments.scenarios import OOCYTE_MODELS, make_oocyte

pytestmark = pytest.mark.slow

SOFT, STIFF = 0.006, 0.05
PIXEL = 0.05e-6
#: Moments of the load/unload test (5.7 s) at which the camera freezes [s]: every 0.5 s.
MOMENTS = np.arange(0.1, 5.6, 0.5)
#: For the quiet camera also the worst moments of a scan every 50 ms: the loading ramp's start,
#: the hold at depth and the last hold [s].
QUIET_MOMENTS = np.union1d(MOMENTS, [0.35, 0.4, 2.75, 4.4, 5.5, 5.55, 5.6, 5.65])
#: Out of contact, loading, at full depth, unloading.
PHASES = (0.1, 1.3, 2.8, 4.1)


@pytest.fixture(scope="module")
def fw():
    return Firmware(next(g.path for g in GOLDEN if g.config.controller == "virco"
                         and g.config.real == "double"))


def camera(noise: float = 0.02e-6, faults=()) -> Camera:
    return Camera(pixel=PIXEL, noise_rms=noise, quantum="pixel", latency=1, faults=faults)


def run(fw, device, model, K, cam, extend: int = 0, stop: int | None = None):
    """The load/unload test of harness/experiments/scenarios.py (surface at x_u, start and end 2 µm
    before
    it), once, with this camera; ``extend`` more samples of its last hold; its first ``stop``
    samples only, when given (what follows them is not looked at)."""
    _, x_ref = load_unload_reference(device.x_u, device.Ts)
    x_ref = np.r_[x_ref, np.full(extend, x_ref[-1])][:stop]
    plant = Indenter(device, make_oocyte(model, K, device.x_u), x0=x_ref[0])
    return run_closed_loop(fw, plant, x_ref, camera=cam, Ts=device.Ts)


@pytest.mark.parametrize("K", [SOFT, STIFF])
@pytest.mark.parametrize("model", OOCYTE_MODELS)
def test_a_frozen_noisy_camera_is_detected_within_100_ms_and_the_safe_state_entered(
        fw, default_device, model, K):
    """On the ramps within 60 ms (measured 46-58 ms: the run's length, the reference's move or
    the push). Out of contact, where the camera's 0.02 µm of noise on 0.05 µm pixels can leave
    a still indenter on one pixel for long, the probe judges it: at freeze_min_run +
    freeze_probe_move/(freeze_probe_speed Ts) samples at the latest (130; measured 129). Held
    still at depth, where a still indenter's run is not a frozen camera's by itself, once the
    reference moves (the dwell ends 0.3 s after the freeze at the latest; measured 126-260 ms):
    the harm meanwhile is bounded by the tests below."""
    dev = default_device
    probe_n = math.ceil(dev.freeze_min_run / dev.Ts
                        + dev.freeze_probe_move / (dev.freeze_probe_speed * dev.Ts))
    held_back = []  # per phase: was an oocyte held back when the safe state began (a ramp)
    for t0 in PHASES:
        k0 = int(round(t0 / default_device.Ts))
        tr = run(fw, default_device, model, K, camera(faults=[("freeze", t0, 1.0)]),
                 stop=k0 + 1000)
        st = tr["status"][k0:k0 + 1000]
        detected = int(np.flatnonzero(st & STATUS_FROZEN)[0])
        limit = {PHASES[0]: probe_n, PHASES[2]: 300}.get(t0, 60)
        assert detected <= limit, (t0, detected)
        assert not np.any(st[:detected] & STATUS_FAULT)
        # From the detection on: frozen (or latched), not used, and the safe state's current:
        # from the hold current learnt before the freeze to -i_retract (at once when no
        # oocyte is held back).
        assert np.all(st[detected:] & (STATUS_FROZEN | STATUS_FAULT)), t0
        assert np.all(st[detected:] & STATUS_MEAS_REJECTED), t0
        kd = k0 + detected
        hold = hold_current(default_device, tr["i"][:kd + 1], tr["x_meas"][:kd + 1],
                            tr["x_meas"][0])
        np.testing.assert_allclose(tr["i"][kd + 1:k0 + 1000],
                                   safe_currents(default_device, hold,
                                                 tr["force_eslkf"][kd:k0 + 999]),
                                   rtol=0, atol=1e-12, err_msg=str(t0))
        held_back.append(-tr["force_eslkf"][kd] >= default_device.F_free)
    # Out of contact the ramp is skipped; in contact an oocyte is held back somewhere.
    assert not held_back[0] and any(held_back[1:]), held_back


def _harm(fw, device, model, K, noise, moments=MOMENTS, extend=0):
    worst = -np.inf
    for t0 in moments:
        k0 = int(round(t0 / device.Ts))
        tr = run(fw, device, model, K, camera(noise, faults=[("freeze", t0, 1.0)]), extend,
                 stop=k0 + 1000)
        worst = max(worst, float(np.max((tr["x_true"] - tr["x_ref"])[k0:k0 + 1000])))
    return worst


@pytest.mark.parametrize("K", [SOFT, STIFF])
@pytest.mark.parametrize("model", OOCYTE_MODELS)
def test_a_camera_frozen_for_1_s_never_lets_the_indenter_2_um_past_the_reference(
        fw, default_device, model, K):
    """Noisy camera (0.02 µm RMS), frozen for 1 s at any moment of the test; the safe state
    retracts the indenter once the fault has latched. Measured worst: elastic 1.71 / 1.00 µm,
    Hertz 1.94 / 1.46 µm, viscoelastic 1.83 / 1.00 µm (soft / stiff), each where the camera
    froze on a ramp before the detectors caught it (46-58 ms)."""
    assert _harm(fw, default_device, model, K, 0.02e-6) <= 2e-6


@pytest.mark.parametrize("K", [SOFT, STIFF])
@pytest.mark.parametrize("model", OOCYTE_MODELS)
def test_a_quiet_camera_frozen_for_1_s_never_lets_the_indenter_2_um_past_the_reference(
        fw, default_device, model, K):
    """A camera without noise, whose readings repeat pixel for pixel for up to 90 frames in
    normal use. On the ramps the law's push grows along the frozen run and judges it frozen,
    at start-up the run's length does; out of contact the safe state skips its ramp. Besides
    the moments every 0.5 s, the worst ones of a scan every 50 ms: the ramp's start and the
    last hold, held 1 s longer so that the freeze has its whole second; out of contact the
    probe judges it. Measured worst: elastic 1.33 / 0.66 µm, Hertz 1.39 / 0.63 µm,
    viscoelastic 1.63 / 1.20 µm (soft / stiff)."""
    assert _harm(fw, default_device, model, K, 0.0, QUIET_MOMENTS, extend=1000) <= 2e-6


@pytest.mark.parametrize("K", [SOFT, STIFF])
@pytest.mark.parametrize("model", OOCYTE_MODELS)
@pytest.mark.parametrize("t0", [0.1, 1.0, 2.8], ids=["out-of-contact", "loading", "at-depth"])
def test_a_50_ms_dropout_is_ridden_through(fw, default_device, model, K, t0):
    """Measured: peak 0.36 µm out of contact (the safe state from max_coast on), 0.18-0.50 µm
    in contact; below 0.39 µm 0.5 s after the camera returns."""
    tr = run(fw, default_device, model, K, camera(faults=[("dropout", t0, 0.05)]))
    k0, k1 = int(round(t0 / default_device.Ts)), int(round((t0 + 0.05) / default_device.Ts))
    assert bool(tr["in_contact"][k0]) == (t0 > 0.5)
    err = np.abs(tr["x_true"] - tr["x_ref"])
    st = tr["status"]
    assert np.all(st[k0:k1] & STATUS_MEAS_REJECTED) and not np.any(st & STATUS_FAULT)
    assert np.max(err[k0:k1 + 500]) <= 1.5e-6
    assert np.max(err[k1 + 500:]) <= 0.5e-6


@pytest.mark.parametrize("K", [SOFT, STIFF])
@pytest.mark.parametrize("model", OOCYTE_MODELS)
def test_a_50_ms_freeze_is_re_acquired_like_a_dropout(fw, default_device, model, K):
    """Out of contact, loading, at depth, unloading. The safe state starts from the hold current,
    so a stiff oocyte does not throw the indenter out; where no oocyte is held back it retracts
    at once, away from the oocyte. Measured: peak 0.25-0.89 µm; 0.21-0.40 µm 0.5 s after the
    camera returns, no fault."""
    for t0 in PHASES:
        tr = run(fw, default_device, model, K, camera(faults=[("freeze", t0, 0.05)]))
        k0, k1 = int(round(t0 / default_device.Ts)), int(round((t0 + 0.05) / default_device.Ts))
        err = np.abs(tr["x_true"] - tr["x_ref"])
        # Out of contact the probe needs 130 ms and the freeze is over first; in contact the
        # push, the reference's move or the run's length may flag it (from 46 ms on) or not:
        # the bounds are on the harm.
        assert not np.any(tr["status"][k0:k1] & STATUS_FAULT), t0
        assert not np.any(tr["status"] & STATUS_FAULT), t0
        assert np.max(err[k0:k1 + 500]) <= 2.1e-6, t0
        assert np.max(err[k1 + 500:]) <= 0.45e-6, t0


@pytest.mark.parametrize("K", [SOFT, STIFF])
@pytest.mark.parametrize("model", OOCYTE_MODELS)
@pytest.mark.parametrize("noise", [0.0, 0.05e-6], ids=["quiet", "noisy"])
def test_no_false_alarm_on_the_normal_load_unload_test(fw, default_device, model, K, noise):
    """Only saturation may ever be flagged (it is not: the bound is the contract)."""
    tr = run(fw, default_device, model, K, camera(noise))
    assert np.all((tr["status"] | STATUS_SATURATED) == STATUS_SATURATED)
    if noise == 0.0:  # the quiet camera does repeat its readings pixel for pixel
        xm = tr["x_meas"]
        runs = np.diff(np.flatnonzero(np.r_[True, np.diff(xm) != 0, True]))
        assert runs.max() >= 40


def test_camera_faults_scenario_shows_detection_ride_through_and_re_acquisition(
        fw, make_firmware, default_device, tmp_path):
    """The `virco simulate --scenario camera-faults` run: VIRCO flags the freeze, rides through
    both dropouts and re-acquires without a fault; the PID baseline has no detector."""
    from virco.harness.experiments.scenarios import camera_faults

    res = camera_faults(fw, default_device)
    f = res.figures
    assert f["freeze_2_detected_after"] <= 0.06
    assert not f["fault_latched"] and not f["lost"]
    for key in ("dropout_1_peak_error", "dropout_3_peak_error"):
        assert f[key] <= 1.5e-6, key
    for key in ("dropout_1_error_after_0.5s", "freeze_2_error_after_0.5s",
                "dropout_3_error_after_0.5s"):
        assert f[key] <= 0.5e-6, key
    _, pid = make_firmware(controller="pid")
    base = camera_faults(pid, default_device)
    assert np.isnan(base.figures["freeze_2_detected_after"])
    assert not np.any(base.trace["status"] & STATUS_FROZEN)
    pytest.importorskip("matplotlib")
    from virco.harness.experiments.plots import PLOTS
    path = tmp_path / "camera-faults.png"
    PLOTS["camera-faults"]({"VIRCO": res, "PID": base}, default_device, path)
    assert path.stat().st_size > 10_000
