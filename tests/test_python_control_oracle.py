"""The design figures against python-control, an implementation of control theory of its own.

Every system here is built from scratch in SI units, from the device's values and the
equations of the paper, with python-control doing the work: ``acker`` for the gains,
``c2d`` for the discretisation, ``feedback`` for the closed loops, ``stability_margins`` for the
margins and ``dlyap`` for the noise. Nothing is taken from :mod:`virco.design.loop`.

The plant is eq. (4) with an elastic oocyte, ``m x'' = -K_v x' - (K_m + K_Oo)(x - x_u) + K_e i``.
The controller (docs/firmware.md, "Timing") at sample k, from the state held before it:
``i = Kff r + K_i q - I_hat(z)``, ``q+ = q + Ts (r - z1)``, ``z+ = Ad z + Bd [i, y]``, with
``I_hat = (K_m_c z1 + m z3)/K_e`` (eq. (11)); ``y`` is the camera's ``x - x_u``, one frame late
with latency 1.
"""

from __future__ import annotations

import control  # a test dependency (the "test" extra)
import numpy as np
import pytest

# python-control converts the loop to polynomial coefficients for its margins; across the loop's
# 14 decades scipy rightly calls them badly conditioned (the test bounds account for it).
pytestmark = pytest.mark.filterwarnings("ignore::scipy.signal.BadCoefficients")

from virco.design.certificate import certify
from virco.design.margins import margins
from virco.design.noise import noise_figures
from virco.design.synthesis import make_design


def _plant(dev, K_Oo, factors=(1.0, 1.0, 1.0, 1.0)):
    m, K_v, K_m, K_e = (getattr(dev, p) * f for p, f in zip(("m", "K_v", "K_m", "K_e"), factors))
    A = [[0.0, 1.0], [-(K_m + K_Oo) / m, -K_v / m]]
    return control.ss(A, [[0.0], [K_e / m]], [[1.0, 0.0]], [[0.0]])


def _observer(dev):
    """The continuous GeLESO (10), A_e - L C_e and B_g, with A_e as the paper prints it in (7)."""
    w0, m, K_e, K_v_c, K_m_c = dev.w0, dev.m, dev.K_e, dev.K_v_c, dev.K_m_c
    A_e = np.array([[0, 1, 0, 0], [0, -K_v_c / m, 1, 0], [0, -K_m_c / m, 0, 1], [0, 0, 0, 0]],
                   dtype=float)
    C_e = np.array([[1.0, 0.0, 0.0, 0.0]])
    if dev.gains == "exact":
        L = np.asarray(control.acker(A_e.T, C_e.T, [-w0] * 4)).reshape(4, 1)
    else:
        L = np.array([[4 * w0], [6 * w0**2], [4 * w0**3], [w0**4]])
    B_e = np.array([[0.0], [K_e / m], [0.0], [0.0]])
    return A_e - L @ C_e, np.hstack([B_e, L]), L.ravel()


def _controller(dev, latency=0):
    """Discrete controller from the camera reading y to the current i (r = 0)."""
    A_obs, B_g, _ = _observer(dev)
    obs = control.c2d(control.ss(A_obs, B_g, np.eye(4), np.zeros((4, 2))), dev.Ts, "zoh")
    Ad, Bd = np.asarray(obs.A), np.asarray(obs.B)
    cI = np.array([dev.K_m_c / dev.K_e, 0.0, dev.m / dev.K_e, 0.0])
    n = 5 + latency
    A = np.zeros((n, n))
    A[:4, :4] = Ad - np.outer(Bd[:, 0], cI)
    A[:4, 4] = Bd[:, 0] * dev.K_i
    A[4, 0], A[4, 4] = -dev.Ts, 1.0
    B = np.zeros((n, 1))
    C = np.zeros((1, n))
    C[0, :4], C[0, 4] = -cI, dev.K_i
    if latency:
        A[:4, 5] = Bd[:, 1]          # the observer reads the register: y one frame late
        B[5, 0] = 1.0
    else:
        B[:4, 0] = Bd[:, 1]
    return control.ss(A, B, C, np.zeros((1, 1)), dev.Ts)


def _discrete_plant(dev, K_Oo, factors=(1.0, 1.0, 1.0, 1.0)):
    return control.c2d(_plant(dev, K_Oo, factors), dev.Ts, "zoh")


@pytest.fixture(scope="module")
def design(default_device):
    return make_design(default_device)


@pytest.mark.parametrize("gains", ["paper", "exact"])
def test_gains_and_observer_poles(default_device, gains):
    dev = default_device.with_overrides(gains=gains)
    d = make_design(dev)
    A_obs, _, L = _observer(dev)
    np.testing.assert_allclose(d.L, L, rtol=1e-9)
    want = np.sort_complex(np.linalg.eigvals(A_obs))
    np.testing.assert_allclose(np.sort_complex(d.observer_poles), want, rtol=1e-6)
    if gains == "exact":
        # A quadruple root is computed to ~eps^(1/4) relative; its polynomial to rounding.
        np.testing.assert_allclose(np.poly(d.A_obs), np.poly([-dev.w0] * 4), rtol=1e-9)


@pytest.mark.parametrize("method,c2d", [("zoh", "zoh"), ("tustin", "tustin"), ("euler", "euler")])
def test_discretisation(default_device, method, c2d):
    dev = default_device.with_overrides(method=method)
    d = make_design(dev)
    A_obs, B_g, _ = _observer(dev)
    sys = control.c2d(control.ss(A_obs, B_g, np.eye(4), np.zeros((4, 2))), dev.Ts, c2d)
    np.testing.assert_allclose(d.Ad, sys.A, rtol=1e-9, atol=1e-12 * np.abs(d.Ad).max())
    np.testing.assert_allclose(d.Bd, sys.B, rtol=1e-9, atol=1e-12 * np.abs(d.Bd).max())


def _closed_loop_radius(dev, K_Oo, factors, latency) -> float:
    P = _discrete_plant(dev, K_Oo, factors)
    loop = control.feedback(P, _controller(dev, latency), sign=+1)
    return float(np.abs(loop.poles()).max())


def test_certificate_radii(design):
    """Every latency at both ends of the stiffness grid and in the middle, every 4th corner."""
    cert = certify(design)
    for c in range(0, cert.factors.shape[0], 4):
        for k in (0, cert.K_Oo.size // 2, cert.K_Oo.size - 1):
            for j, lat in enumerate(cert.latencies):
                want = _closed_loop_radius(design.device, cert.K_Oo[k], cert.factors[c], lat)
                assert cert.rho[c, k, j] == pytest.approx(want, abs=1e-8), (c, k, lat)
    # The worst case itself.
    w = cert.worst_case()
    f = [w["factors"][p] for p in ("m", "K_v", "K_m", "K_e")]
    assert cert.worst_rho == pytest.approx(
        _closed_loop_radius(design.device, w["K_Oo"], f, w["latency"]), abs=1e-8)


def _margins_by_control(dev, K_Oo, factors, latency):
    """Loop broken at the coil current: the plant gets w, the firmware runs on its own command,
    so the loop gain is L = -C P and the closed loop is 1 + L = 0."""
    L = -_controller(dev, latency) * _discrete_plant(dev, K_Oo, factors)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=True)
    # The controller's double pole at z = 1 makes python-control's frequency-response fallback
    # report spurious gain crossings near 0 rad/s: only crossings above 0.3 rad/s are real.
    gains = [g for g, w in zip(np.atleast_1d(gm), np.atleast_1d(wpc)) if w > 0.3]
    phases = [(abs(p), p, w) for p, w in zip(np.atleast_1d(pm), np.atleast_1d(wgc)) if w > 0.3]
    _, pm_min, w_pm = min(phases)
    return (min(g for g in gains if g > 1.0), max(g for g in gains if g < 1.0), pm_min, w_pm)


@pytest.mark.parametrize("K_Oo,factors,latency", [
    (0.0, (1.0, 1.0, 1.0, 1.0), 0),
    (0.02, (1.0, 1.0, 1.0, 1.0), 1),
    (0.05, (0.9, 1.1, 0.9, 0.9), 1),
])
def test_stability_margins(design, K_Oo, factors, latency):
    dev = design.device
    m = margins(design, K_Oo, factors, latency)
    high, low, pm, w_pm = _margins_by_control(dev, K_Oo, factors, latency)
    # stability_margins goes through transfer-function coefficients, which this loop's 14
    # decades condition badly (scipy warns): it agrees to 5e-5 on the lower gain margin. The
    # closed loop's eigenvalues are exact: at each gain margin the spectral radius crosses 1.
    assert m.gain_margin_high == pytest.approx(high, rel=1e-5)
    assert m.gain_margin_low == pytest.approx(low, rel=1e-4)
    P, C = _discrete_plant(dev, K_Oo, factors), _controller(dev, latency)
    for g, outward in ((m.gain_margin_high, 1.0 + 1e-6), (m.gain_margin_low, 1.0 - 1e-6)):
        def radius(gain):
            return float(np.abs(control.feedback(gain * P, C, sign=+1).poles()).max())
        assert radius(g / outward) < 1.0 < radius(g * outward)
    assert m.phase_margin == pytest.approx(pm, abs=1e-3)
    assert m.gain_crossover == pytest.approx(w_pm, rel=1e-5)


@pytest.mark.parametrize("K_Oo,latency", [(0.0, 0), (0.05, 0), (0.02, 1)])
def test_noise_figures(design, K_Oo, latency):
    """1 µm RMS of white camera noise n: i = C (y + n), y = P i; state covariance by dlyap."""
    dev = design.device
    P = _discrete_plant(dev, K_Oo)
    C = _controller(dev, latency)
    to_current = control.feedback(C, P, sign=+1)           # n -> i
    to_position = P * to_current                           # n -> x - x_u
    sigma = 1e-6
    got = noise_figures(design, K_Oo, None, latency)
    for sys, want, unit in ((to_current, got.current, 1.0), (to_position, got.position, 1e-6)):
        A, B, Cm = (np.asarray(M) for M in (sys.A, sys.B, sys.C))
        X = control.dlyap(A, sigma**2 * B @ B.T)
        rms = float(np.sqrt((Cm @ X @ Cm.T)[0, 0])) / unit
        assert want == pytest.approx(rms, rel=1e-5)
