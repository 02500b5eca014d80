"""The robust-stability certificate: reference points, firmware semantics, refusal, settings."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg

from virco.codegen import generate as gen
from virco.design.certificate import CertificateError, certify, corners, spectral_radius
from virco.design.device import DeviceError, device_from_mapping
from virco.design.loop import closed_loop
from virco.design.synthesis import make_design
from virco.harness.world.camera import Camera
from virco.harness.world.oocyte import ElasticOocyte
from virco.harness.world.plant import Indenter
from virco.harness.reference import ReferenceController, reference_design

K_GRID = np.linspace(0.0, 0.05, 201)  # the certified range, the default grid


def nominal_max(device, latency: int) -> float:
    """Largest radius over K_Oo in [0, 0.05] for the nominal plant, one latency."""
    return float(spectral_radius(make_design(device), K_GRID, None, latency, 1).max())


# -- the reference points (docs/design.md, "The integral gain")
# --------------------------------------

def test_default_design_passes_with_the_issue_worst_radius(default_device, device_ki_1e5):
    default = certify(make_design(default_device))
    cert = certify(make_design(device_ki_1e5))
    # The default K_i = 7e4 is certified with more margin than K_i = 1e5.
    assert default.passed and default.worst_rho < cert.worst_rho
    assert cert.passed
    # docs/design.md: worst rho 0.99829 at K_i = 1e5 with the default ±10 % box and latency 0-1.
    assert cert.worst_rho == pytest.approx(0.99829, abs=5e-6)
    w = cert.worst_case()
    assert w["K_Oo"] == 0.05 and w["latency"] == 1, w  # the stiffest oocyte, delayed camera
    assert cert.bound == pytest.approx(np.exp(-1e-3 / 1.0)) and cert.rho.shape == (17, 201, 2)


@pytest.mark.parametrize("K_i,expected,tol", [
    (1e5, 0.9980, 5e-5),     # 4 digits: +-half a unit of the last one
    (2e5, 0.99997, 5e-6),
    (3e5, 1.0011, 5e-5),
])
def test_nominal_radius_over_the_stiffness_range_matches_the_design_figures(default_device, K_i,
                                                                          expected, tol):
    dev = default_device.with_overrides(K_i=K_i)
    rho0 = nominal_max(dev, 0)
    assert rho0 == pytest.approx(expected, abs=tol)
    # "One sample of camera latency changes this by about 4e-5" (we find 3.3e-5 to 6.3e-5).
    assert 2e-5 <= nominal_max(dev, 1) - rho0 <= 8e-5


def test_stiff_oocytes_make_a_large_integral_gain_unstable_and_it_is_refused(default_device):
    cert = certify(make_design(default_device.with_overrides(K_i=3e5)))
    assert not cert.passed and cert.worst_rho > 1.0
    assert cert.worst_case()["K_Oo"] >= 0.04
    # Soft oocytes alone would be fine: the instability lives at the stiff end.
    assert cert.rho[:, cert.K_Oo <= 0.01, :].max() < cert.bound


# -- the closed loop is the firmware's -------------------------------------------------------------

def naive_closed_loop(device, K_Oo, factors, latency):
    """The loop written out from scratch in SI units from the reference's own discretisation.

    State [x - x_u, v, z1..z4, q] (+ [y_{k-1}] with latency 1), firmware order: the current of
    sample k comes from z_k, q_k; z_{k+1} = Ad z_k + Bd [i_k, y_{k-latency}].
    """
    r = reference_design(device)
    m, K_v, K_m, K_e = (getattr(device, p) * f for p, f in zip(("m", "K_v", "K_m", "K_e"),
                                                                factors))
    A = np.array([[0.0, 1.0], [-(K_m + K_Oo) / m, -K_v / m]])
    M = np.zeros((3, 3))
    M[:2, :2], M[1, 2] = A * device.Ts, K_e / m * device.Ts
    E = scipy.linalg.expm(M)
    n = 7 + latency
    irow = np.zeros(n)
    irow[2:6] = -np.array([r.K_m_c / r.K_e, 0.0, r.m / r.K_e, 0.0])
    irow[6] = r.K_i
    F = np.zeros((n, n))
    F[0:2] = np.outer(E[:2, 2], irow)
    F[0:2, 0:2] += E[:2, :2]
    F[2:6] = np.outer(r.Bd[:, 0], irow)
    F[2:6, 2:6] += r.Ad
    F[2:6, 0 if latency == 0 else 7] += r.Bd[:, 1]
    if latency:
        F[7, 0] = 1.0
    F[6, 6], F[6, 2] = 1.0, -device.Ts
    return F


@pytest.mark.slow
def test_vectorised_loop_equals_a_naive_construction(default_device):
    design = make_design(default_device)
    cases = [(K, f, lat) for K in (0.0, 9.79e-4, 0.02, 0.05)
             for f in ((1, 1, 1, 1), (0.9, 1.1, 0.9, 0.9), (1.1, 0.9, 1.1, 1.1)) for lat in (0, 1)]
    K, f, lat = (np.array(v) for v in zip(*cases))
    got = spectral_radius(design, K, f, lat, 1)
    want = [np.abs(np.linalg.eigvals(naive_closed_loop(default_device, *c))).max()
            for c in cases]
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=0)


@pytest.mark.parametrize("latency", [0, 1])
def test_loop_reproduces_the_reference_controller_on_the_simulated_indenter(default_device,
                                                                              latency):
    """One-step map of the linear loop == the reference firmware + harness plant + camera.

    In contact with an elastic oocyte touching at x_u and unsaturated, the harness is exactly
    the linear loop, so every sample's full state must map to the next by F (the timing of the
    firmware, the exact ZOH and the camera latency all enter this).
    """
    dev = default_device.with_overrides(x_u=2e-5)  # x_u != 0 must not matter (docs/design.md)
    K_Oo = 0.02
    loop = closed_loop(make_design(dev), K_Oo, None, latency, 1)
    F, G = loop.to_si(loop.F), loop.G_ref * loop.scale
    plant = Indenter(dev, ElasticOocyte(K_Oo, x_c=dev.x_u), x0=dev.x_u + 8e-6, v0=1e-5)
    camera = Camera.ideal(dev.Ts) if latency == 0 else Camera(noise_rms=0.0, latency=1)
    ctrl = ReferenceController(dev)
    states, refs = [], []
    previous = None
    for k in range(400):
        x_ref = dev.x_u + 10e-6 + (2e-6 if k >= 150 else 0.0)
        d = plant.x - dev.x_u
        y = camera.measure(plant.x)
        if k == 0:
            ctrl.init(y)
            previous = d   # the camera repeats its first frame: y_{-1} = y_0
        states.append(np.r_[d, plant.v, ctrl.z, ctrl.q, previous])
        i = ctrl.step(y, x_ref)
        # The reference the law followed: after virco_init the re-acquisition governs it
        # towards x_ref (docs/firmware.md, "Re-acquisition"), a prefilter outside the loop.
        refs.append(ctrl.x_ref_effective - dev.x_u)
        assert abs(i) < dev.i_max and plant.in_contact
        plant.step(i)
        previous = d
    S = np.array(states)[:, :loop.n]
    pred = S[:-1] @ F.T + np.outer(refs[:-1], G)
    scale = np.abs(S).max(axis=0)
    np.testing.assert_allclose(pred / scale, S[1:] / scale, rtol=0, atol=1e-9)


# -- settings, refusal and design.json ---------------------------------------------------------

def test_certificate_settings_come_from_the_device_file(default_device, device_ki_1e5):
    dev = default_device.with_overrides(uncertainty=0.0, latency_max=0, n_K_Oo=11,
                                        K_Oo_min=0.006, K_Oo_max=0.02)
    cert = certify(make_design(dev))
    assert cert.rho.shape == (1, 11, 1) and cert.K_Oo[0] == 0.006 and cert.K_Oo[-1] == 0.02
    assert corners(0.1).shape == (17, 4) and corners(0.0).shape == (1, 4)
    # A slow settling requirement lets w0 = 100 through (its slowest mode takes 1.65 s).
    slow = device_ki_1e5.with_overrides(w0=100.0)
    assert not certify(make_design(slow)).passed
    assert certify(make_design(slow.with_overrides(tau_max=2.0))).passed


def test_zero_integral_gain_is_not_refused_for_its_idle_integrator(default_device):
    """With K_i = 0 the integrator feeds nothing back; its eigenvalue 1 is no loop mode."""
    cert = certify(make_design(default_device.with_overrides(K_i=0.0)))
    assert cert.passed and cert.worst_rho < 0.999


@pytest.mark.slow
def test_render_refuses_and_design_json_records_the_certificate(default_device, device_ki_1e5):
    with pytest.raises(CertificateError) as err:
        gen.render(default_device.with_overrides(K_i=3e5))
    assert isinstance(err.value, ValueError)
    doc = gen.render(device_ki_1e5).design_json
    c = doc["certificate"]
    assert c["passed"] is True and c["bound"] == pytest.approx(0.9990005, abs=1e-7)
    assert c["worst_case"]["spectral_radius"] == pytest.approx(0.99829, abs=5e-6)
    assert c["worst_case"]["latency"] == 1 and c["worst_case"]["K_Oo"] == 0.05
    assert set(c["worst_case"]["factors"]) == {"m", "K_v", "K_m", "K_e"}
    assert c["grid"] == {"K_Oo_min": 0.0, "K_Oo_max": 0.05, "n_K_Oo": 201, "latencies": [0, 1],
                         "uncertainty": 0.1, "corners": "centre and the 16 corners of the box",
                         "uncertain_parameters": ["m", "K_v", "K_m", "K_e"], "cases": 6834}
    assert doc["device"]["certificate"]["tau_max"] == 1.0


@pytest.mark.slow
def test_cli_refuses_an_unstable_design_names_the_worst_case_and_writes_nothing(tmp_path):
    out = tmp_path / "fw"
    r = subprocess.run([sys.executable, "-m", "virco", "generate", "--set", "K_i=3e5", "--out",
                        str(out)], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    msg = lines[0]
    for needle in ("certificate refused", "spectral radius 1.00", "bound", "0.999000",
                   "K_Oo = 0.05 N/m", "latency 1 sample", "m = 7.2e-06 kg (-10 %)",
                   "K_e = 3.357e-07 N/A (-10 %)", "unstable"):
        assert needle in msg, msg
    assert not out.exists() and list(tmp_path.iterdir()) == []


# -- the [certificate] keys of the device schema ------------------------------------------------

def minimal(**certificate) -> dict:
    data = {
        "plant": {"m": 8.0e-6, "K_v": 7.32e-5, "K_m": -9.79e-4, "K_e": 3.73e-7, "x_u": 0.0},
        "target": {"K_m_c": 5.0e-3, "K_v_c": 2.2e-4},
        "observer": {"w0": 140.0},
        "controller": {"K_i": 1.0e5, "i_max": 2.0},
        "sampling": {"Ts": 1.0e-3},
    }
    if certificate:
        data["certificate"] = certificate
    return data


def test_certificate_keys_have_the_issue_defaults():
    d = device_from_mapping(minimal())
    assert (d.K_Oo_min, d.K_Oo_max, d.n_K_Oo, d.uncertainty, d.latency_max, d.tau_max) == \
        (0.0, 0.05, 201, 0.10, 1, 1.0)
    assert isinstance(d.n_K_Oo, int) and isinstance(d.latency_max, int)
    assert device_from_mapping(minimal(n_K_Oo=51.0, latency_max=2)).n_K_Oo == 51


@pytest.mark.parametrize("keys,needle", [
    ({"K_Oo_min": -0.001}, "certificate.K_Oo_min = -0.001 [N/m] breaks the rule: must be "
                           "finite and >= 0"),
    ({"K_Oo_min": 0.03, "K_Oo_max": 0.02}, "certificate.K_Oo_min = 0.03, certificate.K_Oo_max "
                                           "= 0.02 breaks the rule: certificate.K_Oo_min <= "
                                           "certificate.K_Oo_max"),
    ({"n_K_Oo": 1}, "certificate.n_K_Oo = 1 [-] breaks the rule: must be a whole number in "
                    "[2, 10000]"),
    ({"n_K_Oo": 20.5}, "certificate.n_K_Oo = 20.5 must be a whole number"),
    ({"uncertainty": 1.0}, "certificate.uncertainty = 1.0 [-] breaks the rule: must be finite, "
                           ">= 0 and < 1"),
    ({"uncertainty": -0.1}, "certificate.uncertainty = -0.1"),
    ({"latency_max": -1}, "certificate.latency_max = -1 [samples] breaks the rule"),
    ({"latency_max": 11}, "must be a whole number in [0, 10]"),
    ({"tau_max": 0.0}, "certificate.tau_max = 0.0 [s] breaks the rule: must be finite and > 0"),
    ({"K_Oo_max": float("inf")}, "certificate.K_Oo_max = inf"),
])
def test_bad_certificate_settings_name_file_key_value_rule(keys, needle):
    with pytest.raises(DeviceError) as err:
        device_from_mapping(minimal(**keys), source="dev.toml")
    assert str(err.value).startswith("dev.toml: ") and needle in str(err.value), str(err.value)


def test_default_design_json_of_the_golden_folder_is_certified():
    from virco.codegen.golden import GOLDEN
    doc = json.loads((GOLDEN[0].path / "design.json").read_text())
    assert doc["certificate"]["passed"] is True


def test_corner_product_is_the_box():
    f = corners(0.1)
    assert np.array_equal(f[0], np.ones(4))
    assert {tuple(np.round(c, 12)) for c in f[1:]} == \
        set(itertools.product((0.9, 1.1), repeat=4))
