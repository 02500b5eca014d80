"""Faults the firmware survives: bad readings, bad references, the fault latch, integrator bound.

Each behaviour is checked against an equivalent run built independently (a rejected reading must
act exactly as the observer's own prediction fed in its place; a rejected reference as the last
valid one), so the expectations are exact (bit-for-bit on the same library). The readings of a
settled indenter dither by a nanometre, as a live camera's do: identical readings for long are a
frozen camera (tests/test_safety_envelope.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import hold_current, live, safe_currents, settle

from virco.design.control_law import (STATUS_FAULT, STATUS_MEAS_REJECTED, STATUS_REF_REJECTED,
                                      STATUS_SATURATED)


BAD_READINGS = [math.nan, math.inf, -math.inf, 2e-3, -2e-3, 1e300, -1e-300 * 0 + 1e-3 + 1e-9]


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("bad", BAD_READINGS + ["jump"], ids=str)
def test_rejected_reading_coasts_on_the_prediction(make_firmware, real, bad):
    device, fw = make_firmware(real=real)
    twin = type(fw)(fw.folder, fw.library)
    for c in (fw, twin):
        settle(c, 200, 1e-6)
    bad_value = fw.position_estimate() + 2 * device.max_jump if bad == "jump" else bad
    i_bad = fw.step(bad_value, 2e-6)
    assert fw.status() & STATUS_MEAS_REJECTED and not fw.status() & STATUS_FAULT
    # The twin is fed the prediction itself: the observer input a coasting observer uses.
    i_twin = twin.step(twin.position_estimate(), 2e-6)
    assert math.isfinite(i_bad) and abs(i_bad) <= device.i_max
    assert i_bad == i_twin
    assert fw.position_estimate() == twin.position_estimate()
    assert fw.virtual_input() == twin.virtual_input()
    # One good reading later the controller runs normally again.
    fw.step(1e-6, 2e-6)
    assert fw.status() & STATUS_MEAS_REJECTED == 0


@pytest.mark.parametrize("real", ["double", "float"])
def test_a_dropout_beyond_max_dropout_latches_a_fault_until_init(make_firmware, real):
    """Blind, the law coasts on its prediction for max_coast, then the safe state takes over
    (the unstable spring makes a blind prediction drift); at max_dropout the fault latches and
    the safe state goes on, its ramp unbroken, until virco_init (docs/firmware.md)."""
    device, fw = make_firmware(real=real)
    readings, currents = settle(fw, 200, 1e-6)
    n = round(device.max_dropout / device.Ts)
    n_coast = round(device.max_coast / device.Ts)
    assert 0 < n_coast < n
    tol = 1e-6 * device.i_max if real == "float" else 1e-12
    coasted = []
    for k in range(n_coast):
        coasted.append(fw.step(math.nan, 1e-6))
        assert fw.status() & STATUS_MEAS_REJECTED and not fw.status() & STATUS_FAULT, k
        assert math.isfinite(coasted[-1]) and abs(coasted[-1]) <= device.i_max
    # Holding still, the prediction stays put: the law's current is the one that held it.
    assert abs(coasted[-1] - currents[-1]) <= 1e-3 * device.i_max
    hold = hold_current(device, currents, readings, 1e-6)
    assert hold != 0.0
    forces, safe = [], []
    for k in range(n - n_coast):
        forces.append(fw.force_eslkf())
        safe.append(fw.step(math.nan, 1e-6))
        assert fw.status() & STATUS_MEAS_REJECTED and not fw.status() & STATUS_FAULT, k
    # Latched: the safe state goes on, and good readings do not clear the latch.
    n_ramp = round(device.retract_ramp / device.Ts)
    forces.append(fw.force_eslkf())
    safe.append(fw.step(math.nan, 3e-6))
    assert fw.status() & STATUS_FAULT
    for k in range(n_ramp + 20):
        forces.append(fw.force_eslkf())
        safe.append(fw.step(live(1e-6, k), 3e-6))
        assert fw.status() & STATUS_FAULT, k
    np.testing.assert_allclose(safe, safe_currents(device, hold, forces), rtol=0, atol=tol)
    for f in (fw.position_estimate, fw.virtual_input, fw.force_estimate):
        assert math.isfinite(f())
    fw.init(1e-6)
    assert fw.status() == 0 and fw.step(1e-6, 1e-6) == 0.0 and fw.status() == 0
    assert fw.step(live(1e-6, 1), 3e-6) != 0.0


def test_rejections_that_do_not_follow_each_other_do_not_latch(make_firmware):
    device, fw = make_firmware()
    settle(fw, 200, 0.0)
    for k in range(5 * round(device.max_dropout / device.Ts)):
        fw.step(math.nan, 0.0)
        fw.step(live(0.0, k), 0.0)
    assert not fw.status() & STATUS_FAULT


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 5e-3, -1e30])
def test_rejected_reference_holds_the_last_valid_one(make_firmware, bad):
    device, fw = make_firmware()
    twin = type(fw)(fw.folder, fw.library)
    for c in (fw, twin):
        settle(c, 200, 0.0)
        c.step(0.0, 4e-6)
    a = fw.step(0.0, bad)
    assert fw.status() & STATUS_REF_REJECTED
    b = twin.step(0.0, 4e-6)
    assert a == b and fw.position_estimate() == twin.position_estimate()


@pytest.mark.parametrize("bad", [math.nan, math.inf, 1.0])
def test_impossible_first_reading_starts_faulted(make_firmware, bad):
    device, fw = make_firmware()
    fw.init(bad)
    assert fw.status() & STATUS_FAULT
    # The safe state with nothing learnt: from 0 A to -i_retract.
    forces, currents = [], []
    for _ in range(round(device.retract_ramp / device.Ts) + 5):
        forces.append(fw.force_eslkf())
        currents.append(fw.step(0.0, 0.0))
    np.testing.assert_allclose(currents, safe_currents(device, 0.0, forces), rtol=0,
                               atol=1e-12)
    assert currents[0] == 0.0 and currents[-1] == -device.i_retract
    for f in (fw.position_estimate, fw.virtual_input, fw.force_estimate):
        assert math.isfinite(f())


@pytest.mark.parametrize("real", ["double", "float"])
def test_integrator_is_bounded(make_firmware, real):
    """|K_i q| <= i_max. Anti-windup alone keeps q in range whenever the output saturates, so the
    bound is a safety net for states anti-windup does not see; put the integrator just below it
    (white box) with the output unsaturated and an error that pushes it up."""
    device, fw = make_firmware(real=real)
    table = {c["name"]: c["as_real"] for c in fw.design["parameter_table"]}
    qs_max = table["qs_max"]
    assert qs_max == pytest.approx(device.i_max / (device.K_i * 1e-6), rel=1e-7)
    xs = np.zeros(len(fw.design["state"]))
    step = device.Ts * 0.1  # Ts * e in µm s for e = 0.1 µm
    xs[4] = qs_max - step / 2  # half a step below the bound: K_i q = i_max - 5 µA
    xs[2] = 0.01 / table["cI_02"]  # I_hat = +10 mA, so u = i_max - 10 mA + Kff*0.1 µm
    fw.set_state(xs)
    i = fw.step(0.0, 1e-7)  # e = +0.1 µm pushes q past the bound while unsaturated
    assert fw.status() == 0 and abs(i) < device.i_max
    assert fw.state()[4] == qs_max  # clamped exactly at the bound, not qs + Ts e
    fw.set_state(-xs)
    fw.step(0.0, -1e-7)
    assert fw.state()[4] == -qs_max


def test_saturation_flag_is_cleared_by_a_fault(make_firmware):
    device, fw = make_firmware()
    settle(fw, 200, 0.0)
    fw.step(live(0.0, 1), 9e-4)
    assert fw.status() & STATUS_SATURATED
    for _ in range(round(device.max_dropout / device.Ts) + 1):
        fw.step(math.nan, 9e-4)
    assert fw.status() == STATUS_MEAS_REJECTED | STATUS_FAULT
