"""The hand-written minimal controller (firmware_c/hand/) does exactly what the generated one does.

It is the benchmarks' baseline, so a ratio against it means something only if it implements the
same semantics. Tolerance: none. Every floating-point operation of the hand code is the
generated one in the same order, so every output (current, status, estimates, the whole state)
must be equal as a value, on the same inputs, in double and in float; only the sign of a zero may
differ. The inputs visit every path: tracking, saturation both ways, the anti-windup hold, the
integrator bound, rejected readings (NaN, +-inf, out of view, impossible jumps), rejected
references, a frozen camera and its re-acquisition, a re-seed after a jump, the fault latch after
a long dropout and after self-inconsistent readings, init, faulted init.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from virco.codegen.golden import GOLDEN
from virco.design.control_law import (STATUS_FAULT, STATUS_FROZEN, STATUS_MEAS_REJECTED,
                                      STATUS_REF_REJECTED, STATUS_RESEEDED, STATUS_SATURATED)
from virco.harness.runners.firmware import HOST_FLAGS, WARNING_FLAGS, Firmware, build_shared
from virco.harness.runners.hand import HandMismatch, constants_header, hand_folder

FLOAT_FLAGS = ("-Wdouble-promotion", "-Wfloat-conversion")
SHIPPED = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}


@pytest.fixture(scope="module", params=["double", "float"])
def pair(request, tmp_path_factory):
    real = request.param
    gen = Firmware(SHIPPED[real])
    folder = hand_folder(SHIPPED[real], tmp_path_factory.mktemp(f"hand_{real}"))
    flags = HOST_FLAGS + WARNING_FLAGS + (FLOAT_FLAGS if real == "float" else ())
    hand = Firmware(folder, build_shared(folder, flags=flags))
    return gen, hand


def inputs(n: int = 3000, seed: int = 3):
    """(x_meas, x_ref, events): a schedule that visits every path; events[k] is 'init' (re-init
    at x_meas[k] before step k), 'q' (put the integrator next to its bound) or ''."""
    rng = np.random.default_rng(seed)
    x_meas = np.cumsum(rng.normal(0.0, 0.3e-6, n)) * 0.2 + 4e-6 * np.sin(np.arange(n) / 40)
    x_ref = np.repeat(rng.uniform(-15e-6, 15e-6, n // 100), 100)
    x_ref[300:420] = 400e-6      # saturates high, then the integrator is held
    x_ref[500:620] = -400e-6     # saturates low
    x_meas[700:704] = [math.nan, math.inf, -math.inf, 5e-3]
    x_meas[800:803] += 40e-6     # impossible jumps: coasting
    x_ref[900:905] = [math.nan, math.inf, -math.inf, 2e-3, -2e-3]
    x_meas[1000:1015] = math.nan  # a short dropout: coasting
    x_meas[1030:1240] = math.nan  # longer than max_dropout: latches the fault ...
    events = [""] * n
    events[1250] = "init"        # ... until init
    events[1300] = "q"
    events[1600] = "init"
    x_meas[1600] = math.nan      # faulted init
    events[1700] = "init"
    x_meas[1900:1905] = -1e300
    x_meas[1255:1260] += 20e-6      # far readings in the acquisition window after init: used
    events[2200] = "q"
    x_meas[2300:2450] = x_meas[2300]  # frozen, then re-acquired
    x_ref[2460:2500] = -600e-6   # re-acquiring, the governed reference held near the estimate
    x_meas[2500:2560] += 30e-6        # a jump that stays: re-seeded there and back
    x_meas[2700:2720] += 20e-6 * (-1.0) ** np.arange(20)  # self-inconsistent: latches
    events[2800] = "init"
    return x_meas, x_ref, events


def same(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def test_hand_code_equals_the_generated_code_on_every_path(pair):
    gen, hand = pair
    design = json.loads((gen.folder / "design.json").read_text())
    table = {c["name"]: c["as_real"] for c in design["parameter_table"]}
    x_meas, x_ref, events = inputs()
    statuses, qs, grefs, leads = [], [], [], []
    for c in (gen, hand):
        c.init(0.0)
    for k, (xm, xr, ev) in enumerate(zip(x_meas, x_ref, events)):
        if ev == "init":
            for c in (gen, hand):
                c.init(xm)
        elif ev == "q":  # white-box: the integrator one step from its bound, and a 1 A
            xs = gen.state()  # disturbance estimate against it, so the current does not saturate
            sign = math.copysign(1.0, xr - gen.position_estimate())
            xs[4] = sign * table["qs_max"] * (1 - 1e-7)
            xs[2] = sign * 1.0 / table["cI_02"]
            for c in (gen, hand):
                c.set_state(xs)
        i_gen, i_hand = gen.step(xm, xr), hand.step(xm, xr)
        assert same(i_gen, i_hand), k
        assert gen.status() == hand.status(), k
        assert np.array_equal(gen.state(), hand.state()), k
        assert np.array_equal(gen.int_state(), hand.int_state()), k
        for name in ("virtual_input", "position_estimate", "force_estimate", "force_eslkf"):
            assert getattr(gen, name)() == getattr(hand, name)(), (k, name)
        statuses.append(gen.status())
        qs.append(gen.state()[4])
        grefs.append(gen.state()[10])
        xs = gen.state()
        leads.append(abs(xs[10] - (xs[0] - xs[5])))
    statuses, qs = np.array(statuses), np.abs(np.array(qs))
    # The acquisition window: the far readings after the init at 1250 are used, not re-seeded.
    assert not np.any(statuses[1255:1260] & (STATUS_MEAS_REJECTED | STATUS_RESEEDED))
    # While re-acquiring, the governed reference held reacquire_lead from the estimate.
    held_lead = np.isclose(leads, table["reacquire_lead_s"], rtol=1e-5, atol=0.0)
    assert np.count_nonzero(held_lead) >= 10, "the re-acquisition's lead was not reached"
    # The probe's path: the governed reference stepping away from the oocyte, a run of them.
    steps = np.isclose(np.diff(grefs), -table["freeze_probe_step_s"], rtol=1e-3, atol=0.0)
    assert np.count_nonzero(steps) >= 10, "the probe was not exercised"
    for bit in (STATUS_SATURATED, STATUS_MEAS_REJECTED, STATUS_REF_REJECTED, STATUS_FAULT,
                STATUS_FROZEN, STATUS_RESEEDED):
        assert np.count_nonzero(statuses & bit) >= 3, f"status bit {bit} never set"
    held = np.flatnonzero((statuses[1:] & STATUS_SATURATED) & (np.diff(qs) == 0))
    assert held.size > 10, "the anti-windup hold was not exercised"
    assert np.any(qs == np.float32(table["qs_max"]) if gen.real == "float"
                  else qs == table["qs_max"]), "the integrator bound was not reached"


def test_hand_code_equals_the_generated_code_in_closed_loop(pair):
    from virco.design.device import default_device_path, load_device
    from virco.harness.world.camera import Camera
    from virco.harness.experiments.scenarios import load_unload

    gen, hand = pair
    device = load_device(default_device_path())
    a = load_unload(gen, device, 0.02, camera=Camera(seed=1)).trace
    b = load_unload(hand, device, 0.02, camera=Camera(seed=1)).trace
    for key in ("i", "x_true", "position_estimate", "force_estimate", "force_eslkf", "status"):
        assert np.array_equal(a[key], b[key]), key


def test_hand_folder_refuses_a_device_it_was_not_written_for(tmp_path):
    design = json.loads((SHIPPED["double"] / "design.json").read_text())
    shifted = json.loads(json.dumps(design))
    next(c for c in shifted["parameter_table"] if c["name"] == "x_u")["value"] = 1e-4
    with pytest.raises(HandMismatch, match="x_u"):
        constants_header(shifted)
    denser = json.loads(json.dumps(design))
    denser["parameter_table"].append({"name": "cI_01", "value": 1.0})
    with pytest.raises(HandMismatch, match="cI_01"):
        constants_header(denser)
    assert "#define H_AD_00 R(" in constants_header(design)
