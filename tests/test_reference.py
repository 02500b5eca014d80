"""The independent Python reference of the firmware (virco.harness.reference).

Every number is checked against something computed another way: the paper / docs/design.md
figures, closed-form pole maps, a fine Runge-Kutta integration, or hand-written control-law
arithmetic.
"""

import numpy as np
import pytest

from virco.design.device import default_device_path, load_device
from virco.harness.experiments.closed_loop import run_closed_loop
from virco.harness.world.oocyte import ElasticOocyte
from virco.harness.world.plant import Indenter
from virco.harness.reference import ReferenceController, reference_design


@pytest.fixture(scope="module")
def dev():
    return load_device(default_device_path())


def _match(a, b):
    """Pair each eigenvalue of a with the nearest of b (greedy); returns b reordered."""
    b = list(b)
    out = []
    for x in a:
        j = int(np.argmin([abs(x - y) for y in b]))
        out.append(b.pop(j))
    return np.array(out)


# -- observer design ----------------------------------------------------------------------------

def test_paper_gain_poles(dev):
    r = reference_design(dev)
    assert r.gains == "paper" and r.w0 == 140.0
    np.testing.assert_allclose(r.L, [560.0, 117600.0, 1.0976e7, 3.8416e8], rtol=1e-15)
    expected = np.array([-231.1 + 129.8j, -231.1 - 129.8j, -62.6 + 39.3j, -62.6 - 39.3j])
    got = _match(expected, r.poles_c)
    # docs/design.md quotes one decimal: agreement to within half a unit of the last digit.
    assert np.all(np.abs(got.real - expected.real) <= 0.05)
    assert np.all(np.abs(got.imag - expected.imag) <= 0.05)
    # Discrete moduli quoted to three decimals at Ts = 1 ms.
    mod = np.sort(np.abs(r.poles_d))
    np.testing.assert_allclose(mod, [0.794, 0.794, 0.939, 0.939], atol=5e-4)


@pytest.mark.parametrize("gains", ["paper", "exact"])
def test_discrete_poles_map_continuous(dev, gains):
    lam = None
    for method, cmap in (("zoh", lambda s, T: np.exp(s * T)),
                         ("tustin", lambda s, T: (1 + s * T / 2) / (1 - s * T / 2)),
                         ("euler", lambda s, T: 1 + s * T)):
        r = reference_design(dev.with_overrides(gains=gains, method=method))
        lam = r.poles_c
        expected = cmap(lam, r.Ts)
        got = _match(expected, r.poles_d)
        if gains == "paper":
            # Distinct poles: eigenvalues are well conditioned; 1e-10 leaves 4 decades over
            # the ~1e-14 rounding seen.
            np.testing.assert_allclose(got, expected, rtol=1e-10)
        else:
            # A quadruple pole is perturbed by ~eps^(1/4) ~ 1e-4 relative in either matrix, so
            # compare the characteristic polynomials instead (well conditioned coefficients):
            # det(zI - Ad) must equal prod(z - map(-w0)) = (z - map(-w0))^4.
            zc = cmap(-r.w0, r.Ts)
            for z in (0.0, 0.5, -1.0, 2.0):
                np.testing.assert_allclose(np.linalg.det(z * np.eye(4) - r.Ad), (z - zc) ** 4,
                                           rtol=1e-9, atol=1e-12)


def test_exact_gains_place_four_poles_at_minus_w0(dev):
    r = reference_design(dev.with_overrides(gains="exact"))
    # docs/design.md values are printed to 4-5 significant figures: rel 1e-4 covers the rounding.
    np.testing.assert_allclose(r.L, [532.5, 1.0233e5, 1.0643e7, 3.8416e8], rtol=1e-4)
    w0 = r.w0
    for s in (0.0, 10.0, -50.0, 1000.0, 3.0 + 7.0j):
        # det(sI - A_obs) = (s + w0)^4 is a polynomial identity; LU determinants are accurate to
        # ~1e-13 relative here.
        det = np.linalg.det(s * np.eye(4) - r.A_obs)
        np.testing.assert_allclose(det, (s + w0) ** 4, rtol=1e-10)
    # The computed eigenvalues of a defective quadruple root scatter by ~eps^(1/4)*w0 ~ 0.02.
    assert np.all(np.abs(r.poles_c + w0) < 0.1)


def test_exact_gains_at_other_w0(dev):
    r = reference_design(dev.with_overrides(gains="exact", w0=100.0))
    for s in (0.0, 25.0, 300.0):
        np.testing.assert_allclose(np.linalg.det(s * np.eye(4) - r.A_obs), (s + 100.0) ** 4,
                                   rtol=1e-10)


@pytest.mark.parametrize("gains", ["paper", "exact"])
def test_zoh_matches_fine_rk4(dev, gains):
    """Ad, Bd against classical RK4 of Zdot = A_obs Z + B_g U with U held over Ts."""
    r = reference_design(dev.with_overrides(gains=gains))
    A, B, Ts = r.A_obs, r.B_g, r.Ts
    n = 4000
    h = Ts / n
    Z = np.hstack([np.eye(4), np.zeros((4, 2))])   # columns: unit states, then unit inputs
    U = np.hstack([np.zeros((2, 4)), np.eye(2)])
    for _ in range(n):
        k1 = A @ Z + B @ U
        k2 = A @ (Z + h / 2 * k1) + B @ U
        k3 = A @ (Z + h / 2 * k2) + B @ U
        k4 = A @ (Z + h * k3) + B @ U
        Z = Z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # RK4 truncation ~(|lambda| h)^4 ~ 2e-17 and rounding ~n*eps ~ 1e-12 at worst: elementwise
    # 1e-11 relative (every entry of Ad and Bd is nonzero here).
    np.testing.assert_allclose(r.Ad, Z[:, :4], rtol=1e-11)
    np.testing.assert_allclose(r.Bd, Z[:, 4:], rtol=1e-11)


# -- control law semantics ------------------------------------------------------------------------

def test_bumpless_init_first_current_exactly_zero(dev):
    for x_u in (0.0, 3.7e-4):
        c = ReferenceController(dev.with_overrides(x_u=x_u))
        for x in (x_u, x_u - 2e-6, x_u + 1.234567e-5):
            c.init(x)
            assert c.step(x, x) == 0.0          # exact, not approximately
            assert c.status() == 0


def test_init_state(dev):
    c = ReferenceController(dev.with_overrides(x_u=1e-4))
    c.init(1.3e-4)
    np.testing.assert_array_equal(c.z, [1.3e-4 - 1e-4, 0.0, 0.0, 0.0])
    assert c.q == 0.0 and c.status() == 0
    assert c.position_estimate() == 1.3e-4 - 1e-4 + 1e-4
    z = c.z
    z[0] = 99.0                                 # copy semantics: the controller is unaffected
    assert c.z[0] == 1.3e-4 - 1e-4


def test_step_uses_state_before_measurement(dev):
    """Update order (docs/firmware.md): i_k depends on z_k, not on x_meas_k; x_meas_k shows up in
    i_{k+1}."""
    a, b = ReferenceController(dev), ReferenceController(dev)
    a.init(0.0)
    b.init(0.0)
    assert a.step(1e-6, 0.5e-6) == b.step(-3e-6, 0.5e-6)
    assert a.step(0.0, 0.5e-6) != b.step(0.0, 0.5e-6)


def test_control_law_by_hand(dev):
    """One step recomputed from the written semantics with independent arithmetic."""
    d = dev.with_overrides(x_u=2e-5)
    c = ReferenceController(d)
    r = c.design
    z = np.array([1e-6, -2e-5, 3e-2, -4.0])
    c.z = z
    c.q = 2e-8
    x_meas, x_ref = 2.2e-5, 2.15e-5
    I_hat = (d.K_m_c * z[0] + d.m * z[2]) / d.K_e
    u = d.K_m_c / d.K_e * (x_ref - d.x_u) + d.K_i * 2e-8 - I_hat
    assert abs(u) < d.i_max
    i = c.step(x_meas, x_ref)
    # Only rounding differs (different but equivalent expression order): rel 1e-12.
    assert i == pytest.approx(u, rel=1e-12)
    assert c.q == pytest.approx(2e-8 + d.Ts * (x_ref - (z[0] + d.x_u)), rel=1e-12)
    np.testing.assert_allclose(c.z, r.Ad @ z + r.Bd @ [i, x_meas - d.x_u], rtol=1e-12)
    # Accessors of the new state, from eq. (11) and the eq. (3) - eq. (6) force formula.
    zn = c.z
    I_new = (d.K_m_c * zn[0] + d.m * zn[2]) / d.K_e
    assert c.virtual_input() == pytest.approx(I_new, rel=1e-12)
    assert c.position_estimate() == pytest.approx(zn[0] + d.x_u, rel=1e-15)
    F = d.K_e * I_new + (d.K_v - d.K_v_c) * zn[1] + (d.K_m - d.K_m_c) * zn[0]
    assert c.force_estimate() == pytest.approx(F, rel=1e-12, abs=1e-22)


def test_anti_windup_conditional_integration(dev):
    dev = dev.with_overrides(K_i=1e5)  # the K_i*q figures below are at K_i = 1e5
    c = ReferenceController(dev)
    Ts, i_max = dev.Ts, dev.i_max
    # Saturated high, error positive (e*u > 0): q frozen exactly, current at the limit.
    # After each init one sample at rest ends the re-acquisition (the governed reference
    # has arrived), so that the law then sees the reference asked for.
    c.init(0.0)
    c.step(0.0, 0.0)
    c.q = 1e-9
    assert c.step(0.0, 1e-3) == i_max            # u = Kff*1e-3 ~ 13 A > i_max
    assert c.q == 1e-9 and c.status() == 1
    # Saturated low, error negative (e*u > 0): frozen.
    c.init(0.9e-3)
    c.step(0.9e-3, 0.9e-3)
    c.q = -1e-9
    assert c.step(0.9e-3, -0.1e-3) == -i_max     # u ~ Kff*(-0.1e-3 - 0.9e-3) ~ -13 A
    assert c.q == -1e-9 and c.status() == 1
    # Saturated high by the integrator while the error is negative (e*u < 0): integrates.
    # (|K_i q| <= i_max, so an estimate I_hat = -0.6 A helps it over the limit.)
    c.init(1e-6)
    c.step(1e-6, 1e-6)
    c.z = [1e-6, 0.0, (-0.6 - c.Kff * 1e-6) * dev.K_e / dev.m, 0.0]
    c.q = 1.5e-5                                # K_i*q = 1.5 A, u = 1.5 + 0.6 = 2.1 A
    assert c.step(1e-6, 0.0) == i_max
    assert c.q == 1.5e-5 + Ts * (0.0 - 1e-6) and c.status() == 1
    # Not saturated: integrates and the status bit clears.
    c.init(0.0)
    c.step(0.0, 0.0)
    c.q = 0.0
    i = c.step(0.0, 1e-7)
    assert abs(i) < i_max and c.status() == 0
    assert c.q == Ts * 1e-7


def test_run_matches_step_by_step(dev):
    rng = np.random.default_rng(1)
    # Readings within reseed_jump of each other (a camera in spec): no re-seeds on the way.
    xm = 0.1e-6 * rng.standard_normal(300)
    xr = np.linspace(0, 1e-5, 300)
    xr[100:110] = 1e-3                          # drive saturation for a while
    a, b = ReferenceController(dev), ReferenceController(dev)
    a.init(xm[0])
    b.init(xm[0])
    out = a.run(xm, xr)
    assert set(out) == {"i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf",
                        "status"}
    for k in range(300):
        assert out["i"][k] == b.step(xm[k], xr[k])
        assert out["virtual_input"][k] == b.virtual_input()
        assert out["position_estimate"][k] == b.position_estimate()
        assert out["force_estimate"][k] == b.force_estimate()
        assert out["status"][k] == b.status()
    # Open loop the measurements ignore the current, so saturation recurs later too (the rejection
    # integrates);
    # only the forced window is certain.
    assert out["status"][100:110].all()


def test_x_u_shift_invariance(dev):
    """x_u in the output injection: shifting x_u, x_meas and x_ref together leaves the current
    unchanged."""
    rng = np.random.default_rng(7)
    n = 2000
    xm = 2e-6 * rng.standard_normal(n)
    xr = 5e-6 * np.sin(np.arange(n) * 2e-3)
    shift = 3.5e-4
    a = ReferenceController(dev)
    b = ReferenceController(dev.with_overrides(x_u=shift))
    a.init(xm[0])
    b.init(xm[0] + shift)
    oa = a.run(xm, xr)
    ob = b.run(xm + shift, xr + shift)
    # Adding then subtracting 3.5e-4 m rounds positions by ~eps*3.5e-4 ~ 8e-20 m against signals
    # of ~1e-6 m (1e-13 relative); the integrator modes (docs/design.md) keep that far below 1e-9.
    scale = np.abs(oa["i"]).max()
    assert np.abs(oa["i"] - ob["i"]).max() <= 1e-9 * scale
    np.testing.assert_allclose(ob["position_estimate"] - shift, oa["position_estimate"],
                               rtol=0, atol=1e-9 * 1e-6)
    fs = np.abs(oa["force_estimate"]).max()
    assert np.abs(oa["force_estimate"] - ob["force_estimate"]).max() <= 1e-9 * fs


@pytest.mark.slow
def test_force_estimate_converges_at_rest_in_contact(dev):
    """Held in contact, F_hat -> true F_Oo = -K_Oo*d (eq. (3) sign), for x_u != 0 too."""
    for x_u, K in ((0.0, 0.02), (1e-4, 0.05)):
        d = dev.with_overrides(x_u=x_u)
        x_c = x_u + 1e-6
        plant = Indenter(d, ElasticOocyte(K, x_c=x_c), x0=x_c + 5e-6)
        c = ReferenceController(d)
        out = run_closed_loop(c, plant, np.full(6000, x_c + 5e-6))
        F_true = plant.force()                  # at t_N, the time the last estimate predicts
        assert F_true == pytest.approx(-K * (plant.x - x_c), rel=1e-12)
        assert F_true < 0
        print(f"x_u={x_u} K_Oo={K}: F_hat={out['force_estimate'][-1]:.6e} N, "
              f"F_true={F_true:.6e} N")
        # The ZOH observer's steady state is exact (DC gain preserved), so only the decaying
        # closed-loop transient remains after 6 s (slowest mode |z| = 0.998 per sample gives
        # e^-12 ~ 6e-6 of the initial error): 1e-4 relative leaves margin.
        assert out["force_estimate"][-1] == pytest.approx(F_true, rel=1e-4)
        assert c.position_estimate() == pytest.approx(plant.x, rel=0, abs=1e-4 * 5e-6)
