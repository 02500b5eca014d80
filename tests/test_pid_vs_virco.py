"""The PID baseline of Section III against VIRCO, with numbers.

Both controllers are generated through the same codegen path and C ABI and run in the same
harness. The PID is designed for K_Oo = 0.02 N/m by exact discrete pole placement
(design/pid.py); VIRCO has its one tuning of Table I. The checks:

* the PID is what its design says (poles, transfer function of the generated C), checked
  against scipy, independently of the design code;
* tuned at one stiffness, the PID degrades at others (RMS > 0.5 µm at 0.05 N/m) and goes
  unstable at soft ones (K_Oo <= 0.003 N/m) where VIRCO stays within 0.5 µm RMS;
* the PID cannot hold the free indenter (out of contact), VIRCO can;
* so the PID must start and end in contact (a preload, a residual indentation), VIRCO does not.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import scipy.signal

from virco.codegen.config import FirmwareConfig
from virco.codegen.generate import render
from virco.design.pid import pid_design
from virco.harness.world.camera import Camera
from virco.harness.experiments.scenarios import (free_response, load_unload_test,
                                                 minimum_contact_depth)

RMS_BOUND = 0.5e-6  # m: the tracking bound for VIRCO over the whole range, with one tuning


@pytest.fixture(scope="module")
def controllers(make_firmware):
    device, virco = make_firmware()
    _, pid = make_firmware(controller="pid")
    return device, virco, pid


def _plant_tf(device, K_Oo):
    """Model (4) under a zero-order hold, by scipy's expm (not by the design code).

    The transfer function is formed from the discrete state space by hand,
    ``(z - a11) b0 + a01 b1`` over ``det(zI - Ad)``: scipy's own tf route (ss2tf) loses
    8 digits of the numerator to cancellation."""
    A = np.array([[0.0, 1.0], [-(device.K_m + K_Oo) / device.m, -device.K_v / device.m]])
    B = np.array([[0.0], [device.K_e / device.m]])
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), device.Ts,
                                            method="zoh")
    b = Bd[:, 0]
    num = np.array([b[0], Ad[0, 1] * b[1] - Ad[1, 1] * b[0]])
    return num, np.array([1.0, -np.trace(Ad), np.linalg.det(Ad)])


def _pid_tf(device, pid):
    """C(z) of the documented PID from its gains (Kp, Ki, Kd, Tf) alone."""
    Ts = device.Ts
    a = math.exp(-Ts / pid.Tf)
    kd = pid.Kd * (1 - a) / Ts
    num = np.polyadd(np.polyadd(pid.Kp * np.polymul([1, -1], [1, -a]),
                                pid.Ki * Ts * np.array([1, -a])),
                     kd * np.polymul([1, -1], [1, -1]))
    return num, np.polymul([1, -1], [1, -a])


def _closed_loop_poles(device, pid, K_Oo):
    bp, ap = _plant_tf(device, K_Oo)
    bc, ac = _pid_tf(device, pid)
    return np.roots(np.polyadd(np.polymul(ac, ap), np.polymul(bc, bp)))


def test_pid_places_the_requested_poles(default_device):
    """At K_Oo_nominal the four closed-loop poles are exp(p Ts) of the [pid] section's poles.

    Tolerance 1e-9 on z: the four roots are well separated (|z| 0.91 to 0.97, 0.03 apart), so
    rounding in the gains and in np.roots moves them by ~1e-13."""
    d = default_device
    pid = pid_design(d)
    w, z = d.omega_n, d.zeta
    wanted = np.exp(np.array([complex(-z * w, w * math.sqrt(1 - z * z)),
                              complex(-z * w, -w * math.sqrt(1 - z * z)),
                              -d.p_3, -d.p_4]) * d.Ts)
    got = _closed_loop_poles(d, pid, d.K_Oo_nominal)
    for p in wanted:
        assert np.min(np.abs(got - p)) < 1e-9, (got, wanted)
    # A plain PID: positive gains, a derivative filter faster than the loop (Tf < 1/omega_n).
    assert pid.Kp > 0 and pid.Ki > 0 and pid.Kd > 0 and 0 < pid.Tf < 1 / w


def test_generated_pid_is_its_transfer_function(controllers):
    """The generated C computes C(z) e, e = x_ref - x^m, to double rounding.

    Fed x^m = x_u and a small random reference (no saturation, nothing rejected), its output
    equals scipy.signal.lfilter of the documented C(z) to 1e-12 of its size (double arithmetic
    over 2000 samples of a stable recursion, |a| = 0.82, plus the integrator's running sum)."""
    device, _, fw = controllers
    pid = pid_design(device)
    rng = np.random.default_rng(1)
    e = 0.2e-6 * rng.standard_normal(2000)
    fw.init(device.x_u)
    out = fw.run(np.full(e.size, device.x_u), device.x_u + e)
    bc, ac = _pid_tf(device, pid)
    expected = scipy.signal.lfilter(bc, ac, e)
    assert np.all(out["status"] == 0)
    np.testing.assert_allclose(out["i"], expected, rtol=0, atol=1e-12 * np.max(np.abs(expected)))
    # Estimates: no virtual input, the last reading, and eq. (3) quasi-statically.
    assert fw.virtual_input() == 0.0 and fw.position_estimate() == device.x_u
    assert fw.force_estimate() == pytest.approx(-device.K_e * out["i"][-1], rel=1e-12)


@pytest.mark.slow
def test_pid_headers_say_baseline_not_for_flashing(default_device):
    """The PID is rendered without the VIRCO certificate and says so; VIRCO is certified."""
    pid = render(default_device, FirmwareConfig(controller="pid"))
    virco = render(default_device, FirmwareConfig())
    assert pid.assurance is None and virco.assurance is not None
    for name in ("virco.h", "virco.c"):
        assert "NOT FOR FLASHING" in pid.files[name] and "NOT FOR FLASHING" not in virco.files[name]
    assert "baseline" in pid.design_json and "certificate" not in pid.design_json
    # A [pid] retune cannot change the product: the section is left out of VIRCO's files.
    retuned = render(default_device.with_overrides(omega_n=30.0), FirmwareConfig())
    assert retuned.files == virco.files


def test_pid_is_stable_only_where_it_was_tuned(controllers):
    """Closed-loop spectral radius over the paper's stiffness range [0, 0.05] N/m.

    Independent of the design code (scipy ZOH + the PID's gains), and equal to the design's own
    analysis to 1e-9. Unstable (> 1) on the free indenter and on soft oocytes up to 0.003
    N/m; stable over the paper's [0.006, 0.05]."""
    device, _, _ = controllers
    pid = pid_design(device)
    rho = {K: float(np.max(np.abs(_closed_loop_poles(device, pid, K))))
           for K in (0.0, 0.002, 0.003, 0.006, 0.02, 0.05)}
    for K, r in rho.items():
        assert r == pytest.approx(pid.spectral_radius(K), abs=1e-9)
    assert rho[0.0] > 1.003 and rho[0.002] > 1.0 and rho[0.003] > 1.0
    assert all(rho[K] < 1.0 for K in (0.006, 0.02, 0.05))


@pytest.mark.slow
def test_one_tuning_vs_one_stiffness(controllers):
    """The paper's load-unload test (Fig. 5, from out of contact), 0.05 µm camera noise.

    Measured (seed 0): VIRCO 0.068 / 0.074 / 0.088 µm RMS at 0.006 / 0.02 / 0.05 N/m; the PID
    0.39 / 0.45 / 0.75 µm. Bounds: VIRCO within 0.5 µm everywhere and within 1.2 x what was
    measured; the PID beyond
    it at 0.05 N/m and at least 4x VIRCO's error everywhere (both measured ratios are > 5)."""
    device, virco, pid = controllers
    measured = {0.006: 0.0682e-6, 0.02: 0.0738e-6, 0.05: 0.0880e-6}
    for K in (0.006, 0.02, 0.05):
        v = load_unload_test(virco, device, "elastic", K, Camera(seed=0)).figures
        p = load_unload_test(pid, device, "elastic", K, Camera(seed=0)).figures
        assert v["rms_error"] <= RMS_BOUND and not v["lost"]
        assert v["rms_error"] <= 1.2 * measured[K], (K, v["rms_error"])  # a 20 % regression
        assert p["rms_error"] > 4 * v["rms_error"], (K, p["rms_error"], v["rms_error"])
        if K == 0.05:
            assert p["rms_error"] > RMS_BOUND
    # A soft oocyte (0.002 N/m, inside Table I's range): the PID's loop is unstable even in
    # contact and the indenter is lost; VIRCO tracks the same test within 0.5 µm. (With a
    # camera that shows noise: an ideal one's readings of the settled indenter become
    # bit-identical, which the frozen-camera detector cannot tell from a hung camera.)
    p = load_unload_test(pid, device, "elastic", 0.002, Camera(seed=0), start_depth=1e-6,
                         hold=1.0).figures
    v = load_unload_test(virco, device, "elastic", 0.002, Camera(seed=0), start_depth=1e-6,
                         hold=1.0).figures
    assert p["lost"] and p["max_error"] > 20e-6
    assert not v["lost"] and v["rms_error"] <= RMS_BOUND


def test_only_virco_holds_the_free_indenter(controllers):
    """Switched on out of contact and asked to hold for 2 s (the operator then brings the
    oocyte): the PID loses the indenter (free-space loop pole 1.0034, an e-folding time of
    0.29 s), VIRCO holds it within 0.1 µm RMS (measured 0.05 µm with 0.05 µm camera noise)."""
    device, virco, pid = controllers
    v = free_response(virco, device, Camera(seed=0), hold=2.0, max_time=0.01).figures
    p = free_response(pid, device, Camera(seed=0), hold=2.0, max_time=0.01).figures
    assert not v["lost"] and v["rms_error"] < 0.1e-6
    assert p["lost"]


def test_preload_and_residual_indentation(controllers):
    """VIRCO starts and ends out of contact: zero preload and zero residual indentation,
    exactly (the true force is 0 out of contact). The PID, which cannot wait out of contact,
    must be switched on resting in the oocyte: the smallest start depth that keeps contact
    through the whole test is > 0, and it leaves that preload and residual indentation.

    (The simulation's minimum, ~0.02 µm and ~0.3 nN at 0.02 N/m, is far below the paper's
    10 nN and 1.5 µm: see docs/experiments.md.)"""
    device, virco, pid = controllers
    for model in ("elastic", "viscoelastic"):
        v = load_unload_test(virco, device, model, 0.02, ramp_time=1.0).figures
        assert v["preload"] == 0.0 and v["residual_indentation"] == 0.0 and not v["lost"]
    d_min = minimum_contact_depth(pid, device, "elastic", 0.02, Camera(seed=0), tol=0.01e-6)
    assert 0.0 < d_min < 1e-6
    p = load_unload_test(pid, device, "elastic", 0.02, Camera(seed=0), start_depth=d_min).figures
    assert p["preload"] > 0.0 and p["residual_indentation"] > 0.0 and not p["lost"]
    # The preload is the resting oocyte's force at that depth, F = K_Oo d (elastic).
    assert p["preload"] == pytest.approx(0.02 * d_min, rel=1e-9)


def _printed(text: str) -> tuple[float, float]:
    """A figure as the page prints it and half a unit of its last digit."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return float(text), 0.5 * 10.0 ** -decimals


@pytest.mark.slow
def test_the_docs_table_is_what_the_runs_give(controllers):
    """docs/experiments.md, "PID vs VIRCO": each RMS / max tracking error of the load-unload
    table and the coil current noise, as printed, is the run's figure rounded (seed 0, the
    camera noise `virco simulate` defaults to)."""
    from pathlib import Path

    device, virco, pid = controllers
    page = (Path(__file__).resolve().parents[1] / "docs" / "experiments.md").read_text(
        encoding="utf-8").split("## PID vs VIRCO", 1)[1].split("\n## ", 1)[0]
    rows = {float(k): v for k, v in re.findall(
        r"^\| (0\.\d+) \| ([\d.]+ / [\d.]+ \| [\d.]+ / [\d.]+) \|$", page, re.M)}
    assert sorted(rows) == [0.006, 0.02, 0.05], page
    noise = re.search(r"^\| coil current noise \| ([\d.]+) mA \| ([\d.]+) mA \|$", page, re.M)
    assert noise, "the page no longer gives the coil current noise"
    for K, cells in rows.items():
        for controller, cell in zip((virco, pid), cells.split(" | ")):
            f = load_unload_test(controller, device, "elastic", K, Camera(seed=0)).figures
            for key, text in zip(("rms_error", "max_error"), cell.split(" / ")):
                value, half = _printed(text)
                assert abs(f[key] * 1e6 - value) <= half + 1e-12, (K, key, f[key], text)
            if K == 0.02:
                value, half = _printed(noise.group(1 if controller is virco else 2))
                assert abs(f["current_noise"] * 1e3 - value) <= half + 1e-12, (
                    "current noise", f["current_noise"], value)
