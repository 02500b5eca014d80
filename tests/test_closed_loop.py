"""The generated firmware closing the loop on the simulated indenter.

The paper's test: start 2 µm before an elastic oocyte (out of contact, where free space is
unstable), load it 10 µm over 2 s, unload back out of contact.
"""

from __future__ import annotations

import numpy as np
import pytest

from virco.harness.world.camera import Camera
from virco.harness.reference import ReferenceController
from virco.harness.experiments.scenarios import LOST_DISTANCE, load_unload

STIFFNESSES = (0.006, 0.02, 0.05)  # N/m: the paper's range of oocyte stiffness
RMS_BOUND = 0.5e-6  # m, the tracking requirement
#: Regression bounds: 1.2 x the RMS error measured with the ideal camera (0.066 / 0.072 /
#: 0.086 µm at 0.006 / 0.02 / 0.05 N/m; docs/design.md's K_i table), so a 20 % regression fails.
MEASURED_RMS = {0.006: 0.0658e-6, 0.02: 0.0716e-6, 0.05: 0.0859e-6}
REGRESSION = 1.2


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("K_Oo", STIFFNESSES)
def test_load_unload_tracks_within_half_a_micron(make_firmware, real, K_Oo):
    device, fw = make_firmware(real=real)
    r = load_unload(fw, device, K_Oo)
    f = r.figures
    assert f["rms_error"] <= RMS_BOUND, r.format()
    assert f["rms_error"] <= REGRESSION * MEASURED_RMS[K_Oo], r.format()
    assert not f["lost"] and f["max_error"] < LOST_DISTANCE
    assert f["rejected_samples"] == 0 and f["saturated_samples"] == 0
    trace = r.trace
    # It really went through contact and back: out at both ends, 10 µm deep in the middle.
    assert not trace["in_contact"][0] and not trace["in_contact"][-1]
    depth = np.max(trace["x_true"] - device.x_u)
    assert depth == pytest.approx(10e-6, abs=0.5e-6)
    assert f["peak_current"] <= device.i_max


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [{"w0": 100.0}, {"x_u": 3.3e-4},
                                       {"gains": "exact"}],
                         ids=["w0=100", "x_u!=0", "exact"])
def test_retuned_and_shifted_devices_track(make_firmware, overrides):
    """Within 0.5 µm, and within 1.2 x what was measured: w0 = 100 0.066 / 0.077 / 0.114 µm,
    x_u shifted as the default (the shift must not matter), exact gains 0.066 / 0.071 /
    0.084 µm."""
    measured = {"w0": (0.0661e-6, 0.0774e-6, 0.1136e-6), "x_u": tuple(MEASURED_RMS.values()),
                "gains": (0.0661e-6, 0.0713e-6, 0.0837e-6)}[next(iter(overrides))]
    device, fw = make_firmware(**overrides)
    for K_Oo, want in zip(STIFFNESSES, measured):
        r = load_unload(fw, device, K_Oo)
        assert r.figures["rms_error"] <= RMS_BOUND and not r.figures["lost"], r.format()
        assert r.figures["rms_error"] <= REGRESSION * want, r.format()


@pytest.mark.slow
@pytest.mark.parametrize("overrides", [{}, {"w0": 100.0}, {"x_u": 3.3e-4}],
                         ids=["default", "w0=100", "x_u!=0"])
def test_closed_loop_matches_reference(make_firmware, overrides):
    """C and reference each close the loop on their own copy of the plant, with the same seeded
    noisy camera. The plant is stable in contact, so rounding differences (1e-13) do not grow
    beyond what the tolerance of the module test_firmware_vs_reference allows (1e-9)."""
    device, fw = make_firmware(**overrides)
    runs = [load_unload(c, device, 0.02, camera=Camera(seed=3, latency=1))
            for c in (fw, ReferenceController(device))]
    got, want = runs[0].trace, runs[1].trace
    for key in ("i", "x_true", "virtual_input", "position_estimate", "force_estimate"):
        dev = np.max(np.abs(got[key] - want[key])) / np.max(np.abs(want[key] - (
            device.x_u if key in ("x_true", "position_estimate") else 0.0)))
        assert dev <= 1e-9, key
    np.testing.assert_array_equal(got["status"], want["status"])


def test_force_estimate_tracks_the_true_force(make_firmware):
    """During the hold at full depth the estimate of F_Oo (eq. 3 sign) matches the plant's true
    force within 2 % of its magnitude: the observer's steady-state error for a constant virtual
    input is zero, what remains is the transient after the ramp's corner (and rounding)."""
    device, fw = make_firmware()
    r = load_unload(fw, device, 0.02)
    t, tr = r.trace["t"], r.trace
    hold = (t > 0.3 + 2.4 + 0.15) & (t < 0.3 + 2.4 + 0.3)  # last half of the deep hold
    F = tr["force_true"][hold]
    assert np.all(F < 0), "the oocyte pushes the indenter back: F_Oo < 0"
    err = np.max(np.abs(tr["force_estimate"][hold] - F))
    assert err < 0.02 * np.max(np.abs(F))
    free = ~tr["in_contact"]
    free[:100] = False  # the observer converges after init
    assert np.max(np.abs(tr["force_estimate"][free])) < 0.02 * np.max(np.abs(tr["force_true"]))


def test_current_noise_is_about_12_mA(make_firmware):
    """docs/design.md, "Noise": 0.05 µm RMS of position noise gives about 12 mA RMS of current at
    w0 = 140, K_i = 1e5; the observer dominates it, and at the default K_i = 7e4 it is the same
    to 1 %. The run has 5700 correlated samples; the observer's correlation time is
    ~15 samples, so ~380 independent ones: the RMS estimate is good to ~4 % (1/sqrt(2*380)),
    and +-10 % covers the rounding ("about 12") as well."""
    device, fw = make_firmware()
    r = load_unload(fw, device, 0.02, camera=Camera(seed=5, noise_rms=0.05e-6))
    assert r.figures["current_noise"] == pytest.approx(12e-3, rel=0.10)
