"""The CasADi design against the paper's numbers, closed forms and an independent scipy path."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from virco.design import discretize as disc
from virco.design.synthesis import X_SCALE, make_design


def close_to(poles, expected, tol):
    got = sorted(np.asarray(poles, complex), key=lambda c: (round(c.real, 6), c.imag))
    want = sorted(np.asarray(expected, complex), key=lambda c: (round(c.real, 6), c.imag))
    return np.allclose(got, want, rtol=0, atol=tol)


# The paper prints poles to 3 significant digits; docs/design.md gives them to 3 decimals.
# Tolerances: half a unit of the last printed digit there (5e-4), and of the paper's.
def test_plant_poles_match_the_paper_and_the_recomputed_figures(default_device):
    d = make_design(default_device)
    assert close_to(d.plant_poles, [-16.546, 7.396], 5e-4)
    assert close_to(d.plant_poles, [-16.5, 7.3], 0.1)  # the paper truncates 7.396 to 7.3
    assert close_to(d.plant_poles_at(0.006), [-4.575 + 24.631j, -4.575 - 24.631j], 5e-4)
    assert close_to(d.plant_poles_at(0.05), [-4.575 + 78.145j, -4.575 - 78.145j], 5e-4)
    assert close_to(d.plant_poles_at(0.05), [-4.57 + 78.1j, -4.57 - 78.1j], 0.05)


def test_target_model_poles(default_device):
    d = make_design(default_device)
    assert close_to(d.target_poles, [-13.75 + 20.879j, -13.75 - 20.879j], 5e-4)
    assert close_to(d.target_poles, [-13.7 + 20.8j, -13.7 - 20.8j], 0.1)


def test_paper_gains_do_not_place_the_poles_at_minus_w0(default_device):
    d = make_design(default_device)
    w0 = 140.0
    np.testing.assert_allclose(d.L, [4 * w0, 6 * w0**2, 4 * w0**3, w0**4], rtol=1e-15)
    # docs/design.md, "Observer gains", to 4 significant digits.
    assert close_to(d.observer_poles, [-231.1 + 129.8j, -231.1 - 129.8j,
                                       -62.6 + 39.3j, -62.6 - 39.3j], 0.06)
    mod = np.sort(np.abs(d.observer_poles_d))
    np.testing.assert_allclose(mod, [0.794, 0.794, 0.939, 0.939], atol=5e-4)


@pytest.mark.slow
def test_exact_gains_put_all_four_poles_at_minus_w0(default_device):
    for w0 in (140.0, 100.0, 333.0):
        d = make_design(default_device.with_overrides(w0=w0, gains="exact"))
        a = default_device.K_v_c / default_device.m
        b = default_device.K_m_c / default_device.m
        L1 = 4 * w0 - a
        closed_form = [L1, 6 * w0**2 - b - a * L1, 4 * w0**3 - b * L1, w0**4]
        np.testing.assert_allclose(d.L, closed_form, rtol=1e-13)
        # A four-fold root moves by eps**(1/4) under rounding, so compare the characteristic
        # polynomial, not the eigenvalues: (s + w0)^4.
        np.testing.assert_allclose(np.poly(d.A_obs), np.poly([-w0] * 4), rtol=1e-9)
    d = make_design(default_device.with_overrides(gains="exact"))
    np.testing.assert_allclose(d.L, [532.5, 1.0233e5, 1.0643e7, 3.8416e8], rtol=5e-5)


def test_zoh_matches_scipy(default_device):
    d = make_design(default_device)
    Ad, Bd, *_ = scipy.signal.cont2discrete((d.A_obs, d.B_g, np.eye(4), np.zeros((4, 2))),
                                            default_device.Ts, method="zoh")
    # Entries span 1e-6..1e5 in SI units; compare each column relative to its own scale.
    for ref, got in ((Ad, d.Ad), (Bd, d.Bd)):
        scale = np.max(np.abs(ref), axis=0)
        assert np.max(np.abs(got - ref) / scale) < 1e-12
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(Ad)),
                               np.sort_complex(np.exp(d.observer_poles * default_device.Ts)),
                               rtol=1e-10)


@pytest.mark.parametrize("method,scipy_method", [("tustin", "bilinear"), ("euler", "euler")])
def test_other_methods_match_scipy_and_report_their_poles(default_device, method,
                                                          scipy_method):
    d = make_design(default_device.with_overrides(method=method))
    Ts = default_device.Ts
    Ad, Bd, *_ = scipy.signal.cont2discrete((d.A_obs, d.B_g, np.eye(4), np.zeros((4, 2))),
                                            Ts, method=scipy_method)
    for ref, got in ((Ad, d.Ad), (Bd, d.Bd)):
        scale = np.max(np.abs(ref), axis=0)
        assert np.max(np.abs(got - ref) / scale) < 1e-12
    p = d.observer_poles
    expected = (1 + p * Ts / 2) / (1 - p * Ts / 2) if method == "tustin" else 1 + p * Ts
    assert close_to(d.observer_poles_d, expected, 1e-10)
    assert d.to_json()["discretisation"] == method


def test_scaling_conditions_the_observer(default_device):
    d = make_design(default_device)
    assert np.linalg.cond(d.Ad) > 1e11  # docs/design.md, "Scaling": near 1.5e11 in SI units
    assert np.linalg.cond(d.Ad_s) < 10
    S = d.S
    np.testing.assert_allclose(d.Ad_s, d.Ad * S[None, :] / S[:, None], rtol=1e-12, atol=1e-15)
    assert S[0] == X_SCALE


def test_expm_against_series_limits():
    rng = np.random.default_rng(1)
    for scale in (1e-3, 1.0, 30.0):
        A = rng.standard_normal((5, 5)) * scale
        import scipy.linalg
        ref = scipy.linalg.expm(A)
        assert np.max(np.abs(disc.expm(A) - ref)) / np.max(np.abs(ref)) < 1e-12
    np.testing.assert_array_equal(disc.expm(np.zeros((3, 3))), np.eye(3))
    with pytest.raises(ValueError, match="sampling.method"):
        disc.discretize(np.eye(2), np.ones((2, 1)), 1e-3, "rk4")
