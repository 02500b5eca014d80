"""The firmware's safety envelope, path by path: frozen readings, dropouts, re-seed, the latch.

Each path is checked on the generated C against an expectation computed here from the device
values (the sample a detector must fire at, the reading a re-seed must land on, the count a
counter must hold), and the C is run back to back with the independent reference
(harness/reference.py) over the same inputs at the relative bound of
tests/test_firmware_vs_reference.py. docs/firmware.md, "Safety envelope", states the rules.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import hold_current, live, safe_currents, settle

from virco.design.control_law import (STATUS_FAULT, STATUS_FROZEN, STATUS_MEAS_REJECTED,
                                      STATUS_RESEEDED)
from virco.harness.reference import ReferenceController

REL_TOL = 1e-9


def freeze_threshold(device, mean: float) -> float:
    """The run of identical readings judged frozen, for a mean interval ``mean`` [samples]."""
    return (device.freeze_min_run / device.Ts
            + device.freeze_factor * min(mean, device.freeze_mean_max / device.Ts))


def expected_mean(device, intervals) -> float:
    """The detector's running mean after readings changing at these intervals [samples]."""
    mean = device.freeze_mean_start / device.Ts
    for n in intervals:
        mean += (n - mean) / device.freeze_memory
    return mean


@pytest.mark.parametrize("real", ["double", "float"])
def test_frozen_reading_is_flagged_at_the_detectors_threshold(make_firmware, real):
    device, fw = make_firmware(real=real)
    n_live = 300
    settle(fw, n_live, 1e-6)  # readings changing every frame: intervals of 1 sample
    # The frozen reading itself is one more change (interval 1).
    threshold = freeze_threshold(device, expected_mean(device, [1] * (n_live + 1)))
    frozen_at = None
    # A noisy camera (its reading changed every frame): judged frozen by its length alone.
    for k in range(400):
        fw.step(live(1e-6, n_live), 1e-6)  # the same reading from now on
        if fw.status() & STATUS_FROZEN and frozen_at is None:
            frozen_at = k
        if frozen_at is not None:
            assert fw.status() & STATUS_FROZEN and fw.status() & STATUS_MEAS_REJECTED, k
    # At sample k the run is k + 1 identical readings: frozen once k >= threshold.
    assert frozen_at == math.ceil(threshold)
    # Frozen readings are coasted on: the fault latches max_dropout after the detection.
    assert fw.status() & STATUS_FAULT
    # A fresh, consistent reading clears the frozen flag (re-acquisition) on a new init.
    fw.init(1e-6)
    fw.step(live(1e-6, 1), 1e-6)
    assert fw.status() == 0


@pytest.mark.parametrize("real", ["double", "float"])
def test_a_reading_that_never_changed_since_init_is_not_frozen(make_firmware, real):
    """An indenter held exactly still from the start, seen by a noise-free camera: nothing to
    compare the run with, so it is not judged frozen; the first change arms the detector."""
    device, fw = make_firmware(real=real)
    fw.init(2e-6)
    for k in range(2000):
        assert abs(fw.step(2e-6, 2e-6)) < 1e-9 and fw.status() == 0, k
    fw.step(2.05e-6, 2e-6)
    # Held still, the changed reading is still a live camera's; once the reference moves
    # away, the run is judged frozen.
    frozen = [bool(fw.step(2.05e-6, 2e-6 - 1e-8 * k) is not None
                   and fw.status() & STATUS_FROZEN) for k in range(400)]
    assert any(frozen) and not frozen[0]


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("fraction", [0.0, 0.9, 0.99, 1.01, 1.1, 3.0])
def test_a_quiet_run_is_judged_frozen_by_its_length_only_once_the_reference_has_moved(
        make_firmware, real, fraction):
    """A quiet camera on a still indenter is not a frozen camera: a run of identical readings
    of a camera whose reading changed every 10 frames (its mean interval above
    freeze_quiet_mean), as long as you like, is judged frozen by its length only once the law's
    reference has moved further than freeze_ref_move since the reading last changed (here away
    from the oocyte, so that the push detector stays out of it). Both sides of the threshold.
    No oocyte is held back here, so the probe is turned off: it has a test of its own."""
    device, fw = make_firmware(real=real, freeze_probe_speed=0.0)
    assert 10 * device.Ts > device.freeze_quiet_mean
    fw.init(1e-6)
    for k in range(1000):
        fw.step(1e-6 + 1e-9 * ((k // 10) % 2), 1e-6)
    last = 1e-6 + 1e-9 * ((999 // 10) % 2)
    move = fraction * device.freeze_ref_move
    n_ramp = 20
    statuses = []
    for k in range(3000):
        fw.step(last, 1e-6 - move * min(k + 1, n_ramp) / n_ramp)
        statuses.append(fw.status())
    frozen = np.array(statuses) & STATUS_FROZEN
    if fraction > 1.0:
        assert np.any(frozen)
    else:
        assert not np.any(np.array(statuses) & (STATUS_FROZEN | STATUS_FAULT))


@pytest.mark.parametrize("real", ["double", "float"])
def test_a_noisy_cameras_run_is_frozen_by_its_length_with_the_reference_still(make_firmware,
                                                                               real):
    """A camera whose reading changed every frame (mean interval below freeze_quiet_mean):
    a long run is improbable for it alive, so it is judged frozen at the threshold without
    any move of the reference."""
    device, fw = make_firmware(real=real)
    n_live = 300
    settle(fw, n_live, 1e-6)
    threshold = freeze_threshold(device, expected_mean(device, [1] * (n_live + 1)))
    frozen = []
    for _ in range(400):
        fw.step(live(1e-6, n_live), 1e-6)
        frozen.append(bool(fw.status() & STATUS_FROZEN))
    assert frozen.index(True) == math.ceil(threshold)


@pytest.mark.parametrize("real", ["double", "float"])
def test_quiet_readings_that_change_slowly_are_not_frozen(make_firmware, real):
    """A reading that changes every 20 samples (a quiet camera tracking a slow ramp) is never
    judged frozen: the threshold grows with the intervals seen."""
    device, fw = make_firmware(real=real)
    fw.init(0.0)
    for k in range(3000):
        fw.step((k // 20) * 0.05e-6, (k // 20) * 0.05e-6)
        assert not fw.status() & (STATUS_FROZEN | STATUS_FAULT), k


def _quiet_then_frozen(fw, device, speed: float, n_frozen: int = 400):
    """A quiet camera whose reading of an indenter at 1 µm changes every 10 samples for 1 s,
    then freezes, while the reference starts a ramp at ``speed`` [m/s]. The readings, references
    and currents, the sample whose reading last changed, and the mean interval the detector
    has by then."""
    x = 1e-6
    fw.init(x)
    n_live = 1000
    readings = [x + 1e-9 * ((k // 10) % 2) for k in range(n_live)]
    readings += [readings[-1]] * n_frozen
    refs = [x] * n_live + [x + speed * device.Ts * (k + 1) for k in range(n_frozen)]
    currents = [fw.step(r, xr) for r, xr in zip(readings[:n_live], refs[:n_live])]
    statuses, forces = [fw.status()] * n_live, [math.nan] * n_live
    for r, xr in zip(readings[n_live:], refs[n_live:]):
        forces.append(fw.force_eslkf())  # the ES-LKF's force held before the sample
        currents.append(fw.step(r, xr))
        statuses.append(fw.status())
    k_change = max(k for k in range(1, len(readings)) if readings[k] != readings[k - 1])
    # The first change after init ends no measured interval; the others are 10 apart.
    mean = expected_mean(device, [10] * (n_live // 10 - 2))
    return np.array(currents), np.array(statuses), readings, np.array(forces), k_change, mean


@pytest.mark.slow
@pytest.mark.parametrize("real", ["double", "float"])
def test_a_run_along_which_the_current_grows_is_frozen_before_its_length_would_be(
        make_firmware, real):
    """The reference ramps away from a frozen reading, so the law's current grows: from
    freeze_min_run on, the first sample whose current exceeds the current of the last change
    by more than freeze_force/K_e is frozen (long before the run's length would be), and the
    safe state follows from the next sample."""
    # The reference-move rule set out of the way (a move of 100 µm), to see the push alone.
    device, fw = make_firmware(real=real, freeze_ref_move=1e-4)
    currents, statuses, readings, forces, k_c, mean = _quiet_then_frozen(fw, device,
                                                                         speed=20e-6)
    push = device.freeze_force / device.K_e
    run_min = device.freeze_min_run / device.Ts
    grown = [k for k in range(k_c + 1, len(currents))
             if k - k_c >= run_min and currents[k] - currents[k_c] > push]
    k_det = grown[0]
    frozen = np.flatnonzero(statuses & STATUS_FROZEN)
    assert frozen[0] == k_det and k_det - k_c < freeze_threshold(device, mean) - 20
    assert np.all(statuses[k_det:] & (STATUS_FROZEN | STATUS_FAULT))
    hold = hold_current(device, currents[:k_det + 1], readings[:k_det + 1], 1e-6)
    want = safe_currents(device, hold, forces[k_det + 1:k_det + 100])
    np.testing.assert_allclose(currents[k_det + 1:k_det + 100], want, rtol=0,
                               atol=1e-12 if real == "double" else 1e-6 * device.i_max)


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("speed", [-20e-6, -2e-6])
def test_a_run_along_which_the_current_falls_is_frozen_by_the_references_move(
        make_firmware, real, speed):
    """The reference ramps the other way, so the current falls along the frozen run (as it does
    while a viscoelastic oocyte held still relaxes) and the push detector stays out of it; the
    camera is quiet (a reading changing every 10 frames), so its run's length alone judges
    nothing: the run is frozen at the first sample at least freeze_min_run into it at which
    the reference has moved more than freeze_ref_move since the reading last changed (the
    probe off: no oocyte is held back here)."""
    device, fw = make_firmware(real=real, freeze_probe_speed=0.0)
    currents, statuses, _, _, k_c, mean = _quiet_then_frozen(fw, device, speed=speed)
    assert mean * device.Ts > device.freeze_quiet_mean
    frozen = np.flatnonzero(statuses & STATUS_FROZEN)
    n_live = 1000
    refs = [1e-6 + speed * device.Ts * (k - n_live + 1) if k >= n_live else 1e-6
            for k in range(len(currents))]
    # The firmware's arithmetic in its real type (x_u = 0): r = x_ref / x_scale.
    t = np.float32 if real == "float" else np.float64
    scaled = [t(t(r) * t(1e6)) for r in refs]
    move = t(device.freeze_ref_move / 1e-6)
    want = next(k for k in range(k_c + 1, len(refs))
                if k - k_c >= device.freeze_min_run / device.Ts
                and abs(t(scaled[k] - scaled[k_c])) > move)
    assert frozen[0] == want
    assert np.max(currents[k_c + 1:frozen[0] + 1] - currents[k_c]) < 0.0


@pytest.mark.parametrize("real", ["double", "float"])
def test_consistent_returning_readings_re_seed_the_observer_bumplessly(make_firmware, real):
    device, fw = make_firmware(real=real)
    twin = type(fw)(fw.folder, fw.library)
    for c in (fw, twin):
        settle(c, 300, 1e-6)
    for c in (fw, twin):
        for _ in range(20):  # a 20 ms dropout
            c.step(math.nan, 1e-6)
    far = 1e-6 + 3 * device.max_jump  # the camera returns far from the prediction
    for j in range(device.reseed_frames):
        before = fw.virtual_input()
        fw.step(live(far, j), 1e-6)
        twin.step(math.nan, 1e-6)  # what coasting on would have given
        if j < device.reseed_frames - 1:
            assert fw.status() & STATUS_MEAS_REJECTED and not fw.status() & STATUS_RESEEDED, j
    assert fw.status() & STATUS_RESEEDED and not fw.status() & (STATUS_MEAS_REJECTED
                                                                 | STATUS_FAULT)
    x = live(far, device.reseed_frames - 1)
    tol = 1e-6 if real == "float" else 1e-12
    assert fw.position_estimate() == pytest.approx(x, rel=tol)
    # Bumpless: the estimate of eq. (11), hence the next current, is the coasting one.
    assert fw.virtual_input() == pytest.approx(twin.virtual_input(), rel=tol, abs=1e-9)
    assert before != 0.0
    fw.step(live(far, 0), 1e-6)
    assert not fw.status() & (STATUS_MEAS_REJECTED | STATUS_RESEEDED)


@pytest.mark.parametrize("real", ["double", "float"])
def test_self_inconsistent_readings_latch_the_fault(make_firmware, real):
    device, fw = make_firmware(real=real)
    readings, currents = settle(fw, 300, 1e-6)
    jump = 2 * device.max_jump
    for k in range(device.max_rejected):
        x = 1e-6 + jump * ((k + 1) % 2)  # each jumps from the one before
        i = fw.step(x, 1e-6)
        latched = bool(fw.status() & STATUS_FAULT)
        assert latched == (k == device.max_rejected - 1), k
        readings.append(x)
        currents.append(i)
    # The rejected readings changed, so the hold current learnt from them too; the latch's
    # first current is the hold current (the safe state's ramp starts there).
    hold = hold_current(device, currents[:-1], readings[:-1], 1e-6)
    assert i == pytest.approx(hold, rel=1e-6 if real == "float" else 1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("real", ["double", "float"])
def test_the_largest_count_limit_latches_exactly(make_firmware, real):
    """The schema's largest max_rejected, 2**24, in both real types: the counts are int32 in
    virco_t (never a float that would stall), and the fault latches at exactly the limit."""
    big = 2 ** 24
    device, fw = make_firmware(real=real, max_rejected=big)
    assert "int32_t ns[" in (fw.folder / "virco.h").read_text()
    settle(fw, 300, 1e-6)
    ns = fw.int_state()
    ns[3] = big - 3  # n_bad: self-inconsistent readings in a row, just below the limit
    fw.set_int_state(ns)
    for count, sign in ((big - 2, 1), (big - 1, -1)):
        fw.step(1e-6 + sign * 2 * device.max_jump, 1e-6)
        assert fw.int_state()[3] == count and not fw.status() & STATUS_FAULT
    fw.step(1e-6 + 2 * device.max_jump, 1e-6)
    assert fw.status() & STATUS_FAULT


@pytest.mark.slow
@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("probe", [{}, {"freeze_probe_speed": 2e-6, "freeze_probe_move": 0.3e-6},
                                   {"freeze_probe_speed": 0.0}],
                         ids=["default", "slow", "off"])
def test_a_quiet_run_with_no_oocyte_held_back_is_probed_then_judged_frozen(make_firmware, real,
                                                                           probe):
    """A quiet camera (a reading changing every 10 frames) with nothing pushing back, then a
    reading that stays put with the reference still: from freeze_min_run on the probe moves
    the law's reference away from the oocyte, at freeze_probe_speed, so the current falls
    (the push detector stays out of it); the run is judged frozen at exactly
    freeze_min_run + freeze_probe_move/(freeze_probe_speed Ts) samples, never with the probe
    off. The current is the independent reference's throughout."""
    device, fw = make_firmware(real=real, **probe)
    ref = ReferenceController(device)
    n_live, n_still = 1000, 1500
    x_meas = [1e-6 + 1e-9 * ((k // 10) % 2) for k in range(n_live)]
    x_meas += [x_meas[-1]] * n_still
    k_c = max(k for k in range(n_live) if k == 0 or x_meas[k] != x_meas[k - 1])
    x_ref = [1e-6] * len(x_meas)
    fw.init(1e-6)
    ref.init(1e-6)
    got, want = fw.run(np.array(x_meas), np.array(x_ref)), ref.run(x_meas, x_ref)
    np.testing.assert_array_equal(got["status"], want["status"])
    # Float against the double reference: rounding grows along 2.5 s of open-loop coasting
    # (measured up to 1.2e-3 of the largest current).
    tol = (3e-3 if real == "float" else REL_TOL) * np.max(np.abs(want["i"]))
    assert np.max(np.abs(got["i"] - want["i"])) <= tol
    frozen = np.flatnonzero(got["status"] & STATUS_FROZEN)
    assert not np.any(got["status"][:n_live] & (STATUS_FROZEN | STATUS_FAULT))
    run_min = device.freeze_min_run / device.Ts
    if device.freeze_probe_speed == 0.0:
        assert frozen.size == 0
        return
    probe_n = run_min + device.freeze_probe_move / (device.freeze_probe_speed * device.Ts)
    # Sample k holds the (k - k_c)-th reading equal to the one at k_c (the run's count + 1).
    assert frozen[0] - k_c == math.ceil(probe_n - 1e-9)
    # Probing moves the law's reference away from the oocyte: the current falls from its
    # level where the probe begins.
    k_probe = k_c + math.ceil(run_min) - 1
    assert np.all(np.diff(got["i"][k_probe + 5:frozen[0]]) < 0.0)


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("speed", [1.0, 2.0], ids=["probe-speed", "twice"])
def test_a_host_approaching_as_fast_as_the_probe_retracts_is_not_a_frozen_camera(
        make_firmware, real, speed):
    """The same quiet camera, then a still reading while the host's reference approaches the
    oocyte at the probe's speed: the probe's steps cancel the host's, the law's reference and
    so a live indenter stay put, and the reference's-move rule, which counts the law's own
    move too, does not judge the run frozen; the probe does, after its freeze_probe_move. At
    twice the probe's speed the law's reference moves towards the oocyte, and the rule judges
    the run frozen once it has moved freeze_ref_move. Statuses are the reference's."""
    device, fw = make_firmware(real=real)
    ref = ReferenceController(device)
    n_live, n_still = 1000, 400
    x_meas = [1e-6 + 1e-9 * ((k // 10) % 2) for k in range(n_live)]
    x_meas += [x_meas[-1]] * n_still
    k_c = max(k for k in range(n_live) if k == 0 or x_meas[k] != x_meas[k - 1])
    v = speed * device.freeze_probe_speed
    x_ref = [1e-6 + (v * (k - n_live) * device.Ts if k >= n_live else 0.0)
             for k in range(len(x_meas))]
    fw.init(1e-6)
    ref.init(1e-6)
    got, want = fw.run(np.array(x_meas), np.array(x_ref)), ref.run(x_meas, x_ref)
    np.testing.assert_array_equal(got["status"], want["status"])
    frozen = np.flatnonzero(got["status"] & STATUS_FROZEN)
    run_min = device.freeze_min_run / device.Ts
    probe_n = run_min + device.freeze_probe_move / (device.freeze_probe_speed * device.Ts)
    if speed == 1.0:
        assert frozen[0] - k_c == math.ceil(probe_n - 1e-9)
    else:
        # The host's ramp began n_live - k_c samples into the run, the probe at
        # freeze_min_run: the first run at which both moves exceed freeze_ref_move.
        step, probe = v * device.Ts, device.freeze_probe_speed * device.Ts
        moved_at = next(run for run in range(1, n_still) if run >= run_min
                        and step * (run - (n_live - k_c)) > device.freeze_ref_move
                        and step * (run - (n_live - k_c)) - probe * (run - run_min)
                        > device.freeze_ref_move)
        assert abs((frozen[0] - k_c) - moved_at) <= 1, (frozen[0] - k_c, moved_at)


def camera_fault_inputs(x_u: float, n: int = 2500, seed: int = 11):
    """Readings of a live camera (0.02 µm noise on 0.05 µm pixels) with a frozen stretch, a
    50 ms dropout, a return far from the prediction and a dropout beyond max_dropout."""
    rng = np.random.default_rng(seed)
    x = x_u + 4e-6 * np.sin(np.arange(n) / 300)
    x_meas = 0.05e-6 * np.floor((x + rng.normal(0.0, 0.02e-6, n)) / 0.05e-6 + 0.5)
    x_meas[100:300] = x_meas[99]         # frozen for 200 ms while the reference moves
    x_meas[900:950] = np.nan             # a 50 ms dropout
    x_meas[1200:1230] = np.nan           # a dropout after which the camera reads 20 µm away
    x_meas[1230:1600] += 20e-6
    x_meas[2200:] = np.nan               # beyond max_dropout: latches
    x_ref = x_u + 4e-6 * np.sin(np.arange(n) / 300)
    return x_meas, x_ref


@pytest.mark.slow
@pytest.mark.parametrize("variant", [{}, {"x_u": 3.3e-4}, {"reseed_frames": 1},
                                     {"freeze_factor": 0.0}],
                         ids=["default", "x_u!=0", "reseed_frames=1", "freeze_factor=0"])
def test_envelope_matches_the_reference(make_firmware, variant):
    device, fw = make_firmware(**variant)
    ref = ReferenceController(device)
    x_meas, x_ref = camera_fault_inputs(device.x_u)
    x_meas = x_meas + device.x_u
    fw.init(x_meas[0])
    ref.init(x_meas[0])
    got, want = fw.run(x_meas, x_ref), ref.run(x_meas, x_ref)
    st = want["status"]
    for bit in (STATUS_FROZEN, STATUS_RESEEDED, STATUS_MEAS_REJECTED):
        assert np.any(st[:2400] & bit), bit
    assert not np.any(st[:2400] & STATUS_FAULT) and np.all(st[-50:] & STATUS_FAULT)
    np.testing.assert_array_equal(got["status"], st)
    for key in ("i", "virtual_input", "position_estimate", "force_estimate"):
        scale = np.max(np.abs(want[key]))
        assert np.max(np.abs(got[key] - want[key])) <= REL_TOL * scale, key
