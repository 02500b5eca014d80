"""Noise figures: about 12 mA of current noise (docs/design.md), and the Lyapunov solution against
Monte Carlo."""

from __future__ import annotations

import numpy as np
import pytest

from control_oracle import noise_by_control
from virco.codegen import generate as gen
from virco.design.loop import closed_loop
from virco.design.noise import noise_figures
from virco.design.synthesis import make_design

CAMERA_NOISE = 0.05e-6  # m RMS: a tenth of the paper's 0.5 µm pixel


@pytest.fixture(scope="module")
def design(default_device):
    return make_design(default_device)


@pytest.mark.parametrize("K_Oo", [0.0, 0.02, 0.05])
def test_current_noise_is_about_12_mA(design, K_Oo):
    """Item 7: 0.05 µm RMS of position noise gives about 12 mA RMS at w0 = 140, K_i = 1e5."""
    n = noise_figures(design, K_Oo)
    assert n.stable and n.current * CAMERA_NOISE / 1e-6 == pytest.approx(12e-3, rel=0.05)


@pytest.mark.parametrize("K_Oo,latency", [(0.0, 0), (0.05, 1)])
def test_lyapunov_matches_a_monte_carlo_run_of_the_linear_loop(design, K_Oo, latency):
    """400 independent chains of the loop driven by white Gaussian camera noise.

    Each chain's mean square after a burn-in is one estimate; the chains are independent, so
    their spread gives the standard error of the mean, and the Lyapunov figure must lie within
    4 standard errors (plus 0.5 % for the burn-in's remaining transient, which is below 1e-4).
    """
    loop = closed_loop(design, K_Oo, None, latency)
    F, G = loop.F, loop.G_noise * 1e-6          # 1 µm RMS of camera noise
    chains, burn, keep = 400, 3000, 3000         # slowest mode |z| ~ 0.998: 3000 samples ~ 6 tau
    rng = np.random.default_rng(12345)
    s = np.zeros((chains, loop.n))
    sq_i = np.zeros(chains)
    sq_x = np.zeros(chains)
    for k in range(burn + keep):
        s = s @ F.T + rng.standard_normal((chains, 1)) * G
        if k >= burn:
            sq_i += (s @ loop.H_current) ** 2
            sq_x += (s @ loop.H_position / 1e-6) ** 2
    n = noise_figures(design, K_Oo, None, latency)
    for sq, want in ((sq_i / keep, n.current ** 2), (sq_x / keep, n.position ** 2)):
        mean, se = sq.mean(), sq.std(ddof=1) / np.sqrt(chains)
        assert abs(mean - want) <= 4 * se + 5e-3 * want, (mean, want, se)


@pytest.mark.slow
def test_noise_grows_with_w0_and_is_in_design_json(default_device):
    """w0 trades convergence speed for noise (docs/design.md, "Noise")."""
    low = noise_figures(make_design(default_device.with_overrides(w0=120.0)), 0.0)
    high = noise_figures(make_design(default_device.with_overrides(w0=200.0)), 0.0)
    assert low.current < high.current
    doc = gen.render(default_device).design_json["noise"]
    for key, K in (("K_Oo_min", 0.0), ("K_Oo_max", 0.05)):
        current, position = noise_by_control(default_device, K, 0)   # python-control's dlyap
        assert doc[key]["K_Oo"] == K
        assert doc[key]["current_A_per_um"] == pytest.approx(current, rel=1e-5)
        assert doc[key]["position_um_per_um"] == pytest.approx(position / 1e-6, rel=1e-5)


def test_unstable_loop_has_infinite_noise(default_device):
    n = noise_figures(make_design(default_device.with_overrides(K_i=3e5)), 0.05)
    assert not n.stable and n.current == np.inf and n.to_json()["current_A_per_um"] is None
