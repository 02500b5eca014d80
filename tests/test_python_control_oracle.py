"""The design figures against python-control (:mod:`control_oracle` builds the loops anew)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from control_oracle import (closed_loop_radius, controller, discrete_plant, margins_by_control,
                            noise_by_control, observer)
from virco.design.certificate import certify
from virco.design.margins import margins
from virco.design.noise import noise_figures
from virco.design.synthesis import make_design


@pytest.fixture(scope="module")
def design(default_device):
    return make_design(default_device)


@pytest.mark.slow
@pytest.mark.parametrize("gains", ["paper", "exact"])
def test_gains_and_observer_poles(default_device, gains):
    dev = default_device.with_overrides(gains=gains)
    d = make_design(dev)
    A_obs, _, L = observer(dev)
    np.testing.assert_allclose(d.L, L, rtol=1e-9)
    want = np.sort_complex(np.linalg.eigvals(A_obs))
    if gains == "exact":
        # The analytic result: a quadruple root at -w0. The design computes it in high
        # precision; numpy's double eigvals finds a quadruple root only to ~eps^(1/4)
        # relative (1.4e-4 here), its polynomial to rounding.
        np.testing.assert_allclose(d.observer_poles, -dev.w0, rtol=1e-12)
        np.testing.assert_allclose(np.sort_complex(d.observer_poles), want, rtol=3e-4)
        np.testing.assert_allclose(np.poly(d.A_obs), np.poly([-dev.w0] * 4), rtol=1e-9)
    else:
        np.testing.assert_allclose(np.sort_complex(d.observer_poles), want, rtol=1e-6)


@pytest.mark.parametrize("method,c2d", [("zoh", "zoh"), ("tustin", "tustin"), ("euler", "euler")])
def test_discretisation(default_device, method, c2d):
    dev = default_device.with_overrides(method=method)
    d = make_design(dev)
    A_obs, B_g, _ = observer(dev)
    sys = control.c2d(control.ss(A_obs, B_g, np.eye(4), np.zeros((4, 2))), dev.Ts, c2d)
    np.testing.assert_allclose(d.Ad, sys.A, rtol=1e-9, atol=1e-12 * np.abs(d.Ad).max())
    np.testing.assert_allclose(d.Bd, sys.B, rtol=1e-9, atol=1e-12 * np.abs(d.Bd).max())


@pytest.mark.slow
def test_certificate_radii(design):
    """Every latency at both ends of the stiffness grid and in the middle, every 4th corner."""
    cert = certify(design)
    for c in range(0, cert.factors.shape[0], 4):
        for k in (0, cert.K_Oo.size // 2, cert.K_Oo.size - 1):
            for j, lat in enumerate(cert.latencies):
                want = closed_loop_radius(design.device, cert.K_Oo[k], cert.factors[c], lat)
                assert cert.rho[c, k, j] == pytest.approx(want, abs=1e-8), (c, k, lat)
    # The worst case itself.
    w = cert.worst_case()
    f = [w["factors"][p] for p in ("m", "K_v", "K_m", "K_e")]
    assert cert.worst_rho == pytest.approx(
        closed_loop_radius(design.device, w["K_Oo"], f, w["latency"]), abs=1e-8)


@pytest.mark.parametrize("K_Oo,factors,latency", [
    (0.0, (1.0, 1.0, 1.0, 1.0), 0),
    (0.02, (1.0, 1.0, 1.0, 1.0), 1),
    (0.05, (0.9, 1.1, 0.9, 0.9), 1),
])
@pytest.mark.slow
def test_stability_margins(design, K_Oo, factors, latency):
    dev = design.device
    m = margins(design, K_Oo, factors, latency)
    high, low, pm, w_pm = margins_by_control(dev, K_Oo, factors, latency)
    # stability_margins goes through transfer-function coefficients, which this loop's 14
    # decades condition badly (scipy warns): it agrees to 5e-5 on the lower gain margin. The
    # closed loop's eigenvalues are exact: at each gain margin the spectral radius crosses 1.
    assert m.gain_margin_high == pytest.approx(high, rel=1e-5)
    assert m.gain_margin_low == pytest.approx(low, rel=1e-4)
    P, C = discrete_plant(dev, K_Oo, factors), controller(dev, latency)
    for g, outward in ((m.gain_margin_high, 1.0 + 1e-6), (m.gain_margin_low, 1.0 - 1e-6)):
        def radius(gain):
            return float(np.abs(control.feedback(gain * P, C, sign=+1).poles()).max())
        assert radius(g / outward) < 1.0 < radius(g * outward)
    assert m.phase_margin == pytest.approx(pm, abs=1e-3)
    assert m.gain_crossover == pytest.approx(w_pm, rel=1e-5)


@pytest.mark.parametrize("K_Oo,latency", [(0.0, 0), (0.05, 0), (0.02, 1)])
def test_noise_figures(design, K_Oo, latency):
    """1 µm RMS of white camera noise: current [A per µm] and position [µm per µm]."""
    current, position = noise_by_control(design.device, K_Oo, latency)
    got = noise_figures(design, K_Oo, None, latency)
    assert got.current == pytest.approx(current, rel=1e-5)
    assert got.position == pytest.approx(position / 1e-6, rel=1e-5)
