"""Plausible ranges of the device keys, unit-slip hints, and the nonlinear hold check."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from virco.design.device import (SCHEMA, CAMERA_PIXEL, DeviceError, Device, default_device_path,
                                 load_device)


def virco(*args):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True)


def test_every_number_has_a_range_with_its_unit_and_the_default_device_is_inside():
    dev = load_device(default_device_path())
    for f in SCHEMA:
        if f.choices or f.pattern:  # a choice or a free-text key (the serial) is no number
            continue
        assert f.lo is not None and f.hi is not None and f.lo < f.hi, f.name
        assert f.unit, f.name
        assert f.lo <= dev.values[f.name] <= f.hi, f.name
        assert f.check(f.lo) and f.check(f.hi) or f.lo == 0.0, f.name


@pytest.mark.parametrize("setting,needle", [
    ("i_max=2000", "controller.i_max = 2000.0 A is outside the plausible range [0.01, 20] A; "
                   "did you type mA (2000 mA = 2 A)?"),
    ("Ts=1.0", "sampling.Ts = 1.0 s is outside the plausible range [1e-05, 0.01] s; did you "
               "type ms (1 ms = 0.001 s)?"),
    ("m=8", "plant.m = 8.0 kg is outside the plausible range [1e-07, 0.001] kg; did you type mg "
            "(8 mg = 8e-06 kg)?"),
    ("m=0.008", "did you type g (0.008 g = 8e-06 kg)?"),
    ("x_u=120", "plant.x_u = 120.0 m is outside the plausible range [-0.01, 0.01] m; did you "
                "type µm (120 µm = 0.00012 m)?"),
    ("K_m=-0.979", "did you type mN/m (-0.979 mN/m = -0.000979 N/m)?"),
    ("K_v=-7.32e-5", "plant.K_v = -7.32e-05 [N*s/m] breaks the rule: must be finite and >= 0; "
                     "the sign looks wrong"),
    ("max_jump=1e-7", "faults.max_jump = 1e-07 m is outside the plausible range [1e-06, 0.001] m"),
    ("max_rejected=16777217", "faults.max_rejected = 16777217 [-] breaks the rule: must be a "
                              "whole number in [1, 16777216]"),
    ("n_K_Oo=10001", "certificate.n_K_Oo = 10001 [-] breaks the rule: must be a whole number in "
                     "[2, 10000]"),
    ("w0=1e5", "observer.w0 = 100000.0 rad/s is outside the plausible range [1, 10000] rad/s"),
])

@pytest.mark.slow
def test_implausible_values_are_refused_in_one_line_with_a_hint(tmp_path, setting, needle):
    out = tmp_path / "out"
    r = virco("generate", "--set", setting, "--out", out)
    assert r.returncode == 2 and needle in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert "spectral radius" not in r.stderr  # refused by the range, before the certificate
    assert not out.exists()


@pytest.mark.slow
def test_certificate_work_is_bounded_across_keys(tmp_path):
    r = virco("generate", "--set", "n_K_Oo=1000", "--set", "latency_max=9", "--out",
              tmp_path / "out")
    assert r.returncode == 2 and "certificate.n_K_Oo = 1000, certificate.latency_max = 9 breaks " \
        "the rule: certificate.n_K_Oo * (certificate.latency_max + 1)^2 <= 40000" in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_value_without_an_explaining_slip_gets_no_hint():
    with pytest.raises(DeviceError) as err:
        load_device(default_device_path()).with_overrides(i_max=3e7)
    assert str(err.value).endswith("is outside the plausible range [0.01, 20] A")


def test_every_unit_slip_of_the_default_device_is_named():
    """Each value of the default device typed in a smaller unit (x 10^3, 10^6, 10^9 where the
    unit has that prefix) is either still plausible or refused with that very unit among the
    ones the hint names."""
    from virco.design.device import _slips

    dev = load_device(default_device_path())
    named = 0
    for f in SCHEMA:
        value = dev.values[f.name]
        if f.choices or f.integer or value == 0.0:
            continue
        for unit, factor in _slips(f.unit):
            typed = value * factor
            if f.lo <= typed <= f.hi:
                continue  # a slip the range cannot see (tau_max in ms, say)
            with pytest.raises(DeviceError) as err:
                dev.with_overrides(**{f.key: typed})
            hint = str(err.value).split("; did you type ", 1)[1]
            assert f"{unit} (" in hint, str(err.value)
            named += 1
    assert named >= 30


@pytest.mark.slow
def test_identify_mass_has_the_same_range(tmp_path):
    r = virco("identify", "--free-response", tmp_path / "none.csv", "--mass", "8e-3",
              "--out", tmp_path / "SN.toml")
    assert r.returncode == 2
    assert "--mass 0.008: plant.m = 0.008 kg is outside the plausible range" in r.stderr
    assert "did you type g" in r.stderr


# -- the hold check ----------------------------------------------------------------------------

def _hold(device):
    from virco.design.control_law import make_control_law
    from virco.design.hold import hold_check
    from virco.design.synthesis import make_design

    design = make_design(device)
    return hold_check(design, make_control_law(design))


@pytest.mark.slow
def test_hold_check_agrees_with_the_independent_reference(default_device):
    """The same protocol run by the numpy reference controller on the exact piecewise plant,
    reading the same camera noise: the maximum tracking error agrees within 0.05 µm."""
    from virco.design import hold
    from virco.harness.experiments.closed_loop import run_closed_loop
    from virco.harness.world.oocyte import ElasticOocyte
    from virco.harness.world.plant import Indenter
    from virco.harness.reference import ReferenceController

    res = _hold(default_device)
    x_ref = hold.reference(default_device.x_u, default_device.Ts)
    plant = Indenter(default_device, ElasticOocyte(default_device.K_Oo_max, default_device.x_u),
                     x0=x_ref[0])
    class SameNoise:  # the hold check's camera: true position plus its seeded draws
        Ts = default_device.Ts
        draws = iter(hold.camera_noise(x_ref.size))

        def measure(self, x_true):
            return x_true + next(self.draws)

    out = run_closed_loop(ReferenceController(default_device), plant, x_ref, camera=SameNoise())
    ref_error = float(np.max(np.abs(out["x_true"] - out["x_ref"])))
    assert res.passed and res.samples == x_ref.size
    assert res.max_error == pytest.approx(ref_error, abs=0.05e-6)
    assert 0.25e-6 < res.max_error < 0.45e-6
    assert res.peak_current == pytest.approx(np.max(np.abs(out["i"])), rel=0.02)
    # Static force balance at the deepest point: (K_m + K_Oo_max) * 10 µm = K_e * i.
    d = default_device
    assert res.i_needed == pytest.approx((d.K_m + d.K_Oo_max) * 10e-6 / d.K_e, rel=1e-12)
    assert res.i_needed == pytest.approx(1.3142, abs=1e-4)


def test_the_run_in_chunks_is_the_run_in_one_mapaccum():
    """design.hold.run_steps against CasADi's mapaccum over a whole run, uneven chunks too."""
    import casadi as ca

    from virco.design import hold

    x, u = ca.SX.sym("x", 2), ca.SX.sym("u")
    step = ca.Function("f", [x, u], [ca.vertcat(0.9 * x[0] + ca.sin(x[1]) + u,
                                                 ca.if_else(x[0] > 0, x[1] - u, 0.5 * x[0])),
                                     x[0] * x[1]])
    inputs = np.random.default_rng(1).standard_normal((1, 2 * hold.CHUNK + 17))
    _, whole = step.mapaccum("all", inputs.shape[1])(ca.DM([0.1, -0.2]), ca.DM(inputs))
    got = hold.run_steps(step, ca.DM([0.1, -0.2]), inputs)
    assert got.shape == (1, inputs.shape[1]) and np.array_equal(got, np.array(whole))


def test_the_hold_checks_law_with_the_limit_moved_is_the_law_built_for_it(default_device):
    """The hold check runs with the force limit out of its way: assess() moves the limit of the
    law it is given by its parameter table's entries alone. The constants are those of the law
    built anew for the device with the limit moved, and so is the check's every figure."""
    import dataclasses

    from virco.design import assurance
    from virco.design.control_law import make_control_law
    from virco.design.eslkf import make_eslkf
    from virco.design.hold import hold_check
    from virco.design.synthesis import make_design

    device = default_device.with_overrides(F_max=3e-7)  # would stop the check short of depth
    unlimited = dataclasses.replace(device, values={**device.values, "safety.F_max": 1e-4})
    design = make_design(device)
    law = make_control_law(design)
    moved = assurance._limit_moved(law, unlimited, make_eslkf(device))
    built = make_control_law(make_design(unlimited))
    assert moved.constants == built.constants and moved.int_constants == built.int_constants
    assert moved.constants != law.constants
    assert hold_check(design, moved) == hold_check(design, built)
    assert assurance._hold(design, law) == hold_check(design, built)


@pytest.mark.slow
@pytest.mark.parametrize("overrides,needle", [
    ({"i_max": 1.0}, "the coils must give 1.31 A, more than i_max = 1 A"),
    ({"i_max": 1.3}, "the coils must give 1.31 A, more than i_max = 1.3 A"),
    ({"K_Oo_max": 0.1}, "(K_Oo_max = 0.1 N/m) the coils must give 2.65 A"),
])
def test_generate_refuses_a_certified_design_that_cannot_hold(tmp_path, default_device,
                                                              overrides, needle):
    from virco.design.certificate import certify
    from virco.design.synthesis import make_design

    device = default_device.with_overrides(**overrides)
    assert certify(make_design(device)).passed  # the linear certificate alone would let it pass
    assert not _hold(device).passed
    out = tmp_path / "out"
    words = [w for k, v in overrides.items() for w in ("--set", f"{k}={v}")]
    r = virco("generate", *words, "--out", out)
    assert r.returncode == 2 and "cannot hold the indenter" in r.stderr and needle in r.stderr, \
        r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()


def test_hold_check_passes_just_above_the_static_need(default_device):
    res = _hold(default_device.with_overrides(i_max=1.35))   # 1.314 A needed
    assert res.passed and res.saturated > 0  # saturates on the way in, still holds


@pytest.mark.slow
def test_a_max_jump_finer_than_the_pixels_rejects_readings(default_device):
    """Below the schema's range (which refuses it first): the closed loop finds it too."""
    values = dict(default_device.values)
    values["faults.max_jump"] = 0.1 * CAMERA_PIXEL
    res = _hold(Device(name="fine", values=values))
    assert not res.passed and res.rejected > 0
    assert "ordinary readings rejected" in res.refusal()


@pytest.mark.slow
def test_design_json_records_the_hold_check(tmp_path):
    import json

    out = tmp_path / "out"
    assert virco("generate", "--out", out).returncode == 0
    h = json.loads((out / "design.json").read_text())["hold"]
    assert h["passed"] and h["rejected_samples"] == 0 and h["depth"] == 10e-6
    assert h["i_max"] == 2.0 and math.isclose(h["i_needed"], 1.3142, abs_tol=1e-4)


@pytest.mark.slow
def test_an_implausible_identified_value_names_its_records_and_the_mass(tmp_path):
    """The largest plausible mass on the example records (8.1 mg in truth) scales the fitted
    K_m to -0.125 N/m, beyond its range: refused, naming the record, not the base file."""
    from pathlib import Path

    examples = Path(__file__).resolve().parents[1] / "examples"
    out = tmp_path / "SN.toml"
    r = virco("identify", "--free-response", examples / "SN0042_free.csv", "--mass", "1e-3",
              "--out", out)
    assert r.returncode == 2 and not out.exists()
    assert "free response SN0042_free.csv: identified plant.K_m = -0.125622 N/m is outside the " \
        "plausible range [-0.1, 0.1] N/m (is the mass, 0.001 kg, right?" in r.stderr, r.stderr
    assert "did you type" not in r.stderr
