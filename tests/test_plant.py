"""The simulated instrument (plant, oocytes, camera, driver) and the reference in closed loop.

Each numeric check is against an independent result: the closed-form free response, the paper's
poles, scipy's expm, an event-driven solve_ivp written here, a force balance solved with brentq,
the limits of the viscoelastic law, or the statistics a configured camera must have.
"""

import math

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.optimize

from virco.design.device import default_device_path, load_device
from virco.harness.world.camera import Camera, CoilDriver
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.world.oocyte import ElasticOocyte, HertzOocyte, ViscoelasticOocyte
from virco.harness.world.plant import Indenter, LinearRegion
from virco.harness.reference import ReferenceController


@pytest.fixture(scope="module")
def dev():
    return load_device(default_device_path())


# -- free indenter ---------------------------------------------------------------------------------

def test_free_poles(dev):
    p = Indenter(dev)
    poles = np.sort(np.linalg.eigvals(p.free.A).real)
    # Recomputed values to 3 decimals (docs/design.md): half a unit of the last digit. (Paper:
    # -16.5, 7.3.)
    np.testing.assert_allclose(poles, [-16.546, 7.396], atol=5e-4)
    np.testing.assert_allclose(np.sort(p.free.poles.real), poles, rtol=1e-12)


@pytest.mark.parametrize("x_u, i", [(0.0, 0.0), (2e-4, 0.01)])
def test_free_response_two_exponentials(dev, x_u, i):
    d = dev.with_overrides(x_u=x_u)
    x0, v0 = x_u + 1e-6, -3e-6
    p = Indenter(d, x0=x0, v0=v0)
    # x - x_p = c1 e^(p1 t) + c2 e^(p2 t), x_p = x_u + K_e i / K_m the (unstable) equilibrium.
    p1, p2 = np.roots([1.0, d.K_v / d.m, d.K_m / d.m])
    x_p = x_u + d.K_e * i / d.K_m
    c1, c2 = np.linalg.solve([[1.0, 1.0], [p1, p2]], [x0 - x_p, v0])
    n = 500
    xs = np.empty(n)
    for k in range(n):
        p.step(i)
        xs[k] = p.x
    t = d.Ts * np.arange(1, n + 1)
    xa = x_p + c1 * np.exp(p1 * t) + c2 * np.exp(p2 * t)
    # Both sides are closed forms; 500 steps of rounding grown by the unstable mode
    # (e^(7.4*0.5) ~ 40): 1e-11 of the excursion is ample.
    scale = np.abs(xa - x_u).max()
    assert np.abs(xs - xa).max() <= 1e-11 * scale
    assert p.t == pytest.approx(n * d.Ts, rel=1e-12)


# -- elastic oocyte: exact piecewise-linear integrator --------------------------------------------

@pytest.mark.parametrize("K_Oo, w", [(0.006, 24.631), (0.05, 78.145)])
def test_contact_region_poles(dev, K_Oo, w):
    p = Indenter(dev, ElasticOocyte(K_Oo))
    lam = np.linalg.eigvals(p.contact.A)
    lam = lam[np.argsort(lam.imag)]
    # Recomputed, 3 decimals (paper -4.57 +- 24.6i and +- 78.1i).
    np.testing.assert_allclose(lam.real, [-4.575, -4.575], atol=5e-4)
    np.testing.assert_allclose(lam.imag, [-w, w], atol=5e-4)


@pytest.mark.parametrize("a0, a1", [(-122.375, 9.15), (625.0, 9.15), (6875.0, 9.15),
                                    (4.0, 4.0)])
def test_closed_form_transition_matches_expm(a0, a1):
    """Putzer form against scipy's expm, incl. real, complex and critically damped (4, 4)."""
    reg = LinearRegion(a0, a1)
    for t in (1e-4, 1e-3, 0.05):
        # Both are accurate to a few eps of the matrix norm: 1e-13 relative.
        np.testing.assert_allclose(reg.transition(t), scipy.linalg.expm(reg.A * t),
                                   rtol=1e-13, atol=1e-13 * np.abs(reg.A).max() * t)


def _piecewise_ivp(d, K, x_c, x0, v0, currents, dt, rtol=1e-10):
    """Independent event-driven integration of eq. (3) with an elastic oocyte, per held sample."""
    m, K_v, K_m, K_e, x_u = d.m, d.K_v, d.K_m, d.K_e, d.x_u
    y = np.array([x0, v0])
    out, crossings = [y.copy()], 0
    for i in currents:
        t, contact = 0.0, (y[0] > x_c or (y[0] == x_c and y[1] > 0))
        while True:
            def f(_t, y, c=contact, i=i):
                F = -K * (y[0] - x_c) if c else 0.0
                return [y[1], (K_e * i - K_v * y[1] - K_m * (y[0] - x_u) + F) / m]

            def ev(_t, y):
                return y[0] - x_c
            ev.terminal, ev.direction = True, (-1 if contact else 1)
            s = scipy.integrate.solve_ivp(f, (t, dt), y, method="DOP853", rtol=rtol,
                                          atol=1e-20, events=ev)
            if s.status == 1:
                t, y, contact = s.t_events[0][0], s.y_events[0][0], not contact
                crossings += 1
                continue
            y = s.y[:, -1]
            break
        out.append(y.copy())
    return np.array(out), crossings


def test_exact_integrator_crossings_match_solve_ivp(dev):
    K, x_c = 0.02, 0.0
    n = 600
    k = np.arange(n)
    currents = 0.05 + 0.12 * np.sin(k / 15.0)   # held per sample; pushes in and lets go
    ref, n_cross = _piecewise_ivp(dev, K, x_c, -2e-6, 0.0, currents, dev.Ts)
    p = Indenter(dev, ElasticOocyte(K, x_c), x0=-2e-6)
    assert p.method == "exact"
    xs = [p.x]
    vs = [p.v]
    for i in currents:
        p.step(i)
        xs.append(p.x)
        vs.append(p.v)
    xs, vs = np.array(xs), np.array(vs)
    print(f"surface crossings: solve_ivp {n_cross}, exact {p.transitions}")
    assert n_cross >= 4 and p.transitions == n_cross
    # solve_ivp at rtol 1e-10, accumulated over 600 steps and grown by the unstable free phases
    # (< e^(7.4*0.6) ~ 85): 1e-8 of the excursion (observed ~1e-13).
    assert np.abs(xs - ref[:, 0]).max() <= 1e-8 * np.abs(ref[:, 0]).max()
    assert np.abs(vs - ref[:, 1]).max() <= 1e-8 * np.abs(ref[:, 1]).max()


def test_grazing_contact_inside_one_step_is_seen(dev):
    """Enter and leave within one sample: invisible at the step ends, still integrated."""
    K, x0, v0, i = 0.05, -1e-9, 2e-5, -2.0   # decelerates at ~0.09 m/s^2: ~0.4 ms in contact
    p = Indenter(dev, ElasticOocyte(K, 0.0), x0=x0, v0=v0)
    p.step(i)
    assert p.transitions == 2 and p.x < 0.0
    ref, n_cross = _piecewise_ivp(dev, K, 0.0, x0, v0, [i], dev.Ts, rtol=1e-12)
    free = Indenter(dev, None, x0=x0, v0=v0)
    free.step(i)
    assert n_cross == 2
    effect = abs(free.v - ref[-1, 1])           # what the contact changed (~2e-9 m/s)
    # The contact's effect must be resolved: agreement to 1e-3 of it.
    assert abs(p.v - ref[-1, 1]) <= 1e-3 * effect
    assert abs(p.x - ref[-1, 0]) <= 1e-3 * abs(free.x - ref[-1, 0])


def test_generic_ivp_path_agrees_with_exact(dev):
    n = 200
    currents = 0.05 + 0.12 * np.sin(np.arange(n) / 15.0)
    a = Indenter(dev, ElasticOocyte(0.02), x0=-2e-6, method="exact")
    b = Indenter(dev, ElasticOocyte(0.02), x0=-2e-6, method="ivp")
    for i in currents:
        a.step(i)
        b.step(i)
    assert a.transitions == b.transitions >= 1
    # ivp path at rtol 1e-10 over 200 steps: 1e-8 relative.
    assert b.x == pytest.approx(a.x, rel=1e-8)
    assert b.v == pytest.approx(a.v, rel=1e-8)


def test_surface_moved_mid_run(dev):
    """Withdrawing the oocyte removes the force at once; the indenter then moves freely."""
    p = Indenter(dev, ElasticOocyte(0.02, 0.0), x0=3e-6)
    assert p.in_contact and p.force() == pytest.approx(-0.02 * 3e-6, rel=1e-15)
    p.oocyte.x_c = 50e-6
    assert not p.in_contact and p.force() == 0.0
    free = Indenter(dev, None, x0=3e-6)
    for _ in range(100):
        p.step(0.01)
        free.step(0.01)
    assert p.x == pytest.approx(free.x, rel=1e-14)
    p.oocyte.x_c = 0.0                          # pushed back in: contact regained
    assert p.in_contact


# -- nonlinear oocytes (solve_ivp path) -----------------------------------------------------------

def test_hertz_static_equilibrium(dev):
    k_H, i = 6.32, 0.3
    p = Indenter(dev, HertzOocyte(k_H, 0.0), x0=1e-6)
    assert p.method == "ivp"
    for _ in range(12):
        p.step(i, 0.5)                          # long held-current chunks: one solve each
    # Force balance at rest with x_c = x_u = 0: K_e i - k_H d^1.5 = K_m d.
    d_star = scipy.optimize.brentq(lambda d: dev.K_e * i - k_H * d**1.5 - dev.K_m * d,
                                   0.0, 1e-3, xtol=1e-22)
    # Transient decays as e^(-4.575 t): e^-27 after 6 s; plus rtol 1e-10: 1e-8 relative.
    assert p.x == pytest.approx(d_star, rel=1e-8)
    assert p.force() == pytest.approx(-k_H * d_star**1.5, rel=1e-8)


def test_hertz_from_modulus():
    E, R, nu = 8.26e3, 1e-6, 0.5
    oo = HertzOocyte.from_modulus(E, R, nu)
    assert oo.k_H == pytest.approx(4 / 3 * E / (1 - nu**2) * math.sqrt(R), rel=1e-15)
    assert oo.force(oo.x_c + 4e-6) == pytest.approx(-oo.k_H * 8e-9, rel=1e-14)
    assert oo.force(oo.x_c - 1e-6) == 0.0


@pytest.mark.parametrize("tau, K_equiv", [(0.0, 0.02), (math.inf, 0.035)])
def test_viscoelastic_limits_equal_elastic(dev, tau, K_equiv):
    """tau = 0: relaxed spring k_inf; tau = inf: the arm never relaxes, k_inf + k_1."""
    n = 300
    currents = 0.05 + 0.12 * np.sin(np.arange(n) / 15.0)
    visco = Indenter(dev, ViscoelasticOocyte(k_inf=0.02, k_1=0.015, tau=tau), x0=-2e-6)
    elastic = Indenter(dev, ElasticOocyte(K_equiv), x0=-2e-6)
    assert visco.method == "ivp" and elastic.method == "exact"
    for i in currents:
        visco.step(i)
        elastic.step(i)
    assert visco.transitions == elastic.transitions >= 1
    # Two different integrators; the ivp one at rtol 1e-10 over 300 steps: 1e-8 relative.
    assert visco.x == pytest.approx(elastic.x, rel=1e-8)
    assert visco.v == pytest.approx(elastic.v, rel=1e-8)


def test_viscoelastic_relaxed_equilibrium(dev):
    k_inf, k_1, tau, i = 0.02, 0.02, 0.3, 0.3
    oo = ViscoelasticOocyte(k_inf, k_1, tau, 0.0)
    p = Indenter(dev, oo, x0=1e-6)
    for _ in range(60):
        p.step(i, 0.5)
    # At rest the dashpot has relaxed (u = d) and only k_inf carries load:
    # K_e i = (K_m + k_inf) d. Creep time constant ~tau*(K_m+k_inf+k_1)/(K_m+k_inf) ~ 0.6 s,
    # so 30 s leaves e^-48; solver rtol 1e-10: 1e-8 relative.
    d_star = dev.K_e * i / (dev.K_m + k_inf)
    assert p.x == pytest.approx(d_star, rel=1e-8)
    assert oo.state[0] == pytest.approx(d_star, rel=1e-8)
    assert p.force() == pytest.approx(-k_inf * d_star, rel=1e-7)


def test_viscoelastic_surface_lags_on_fast_retraction(dev):
    """The oocyte can push, never pull: retracting fast, contact is lost before d = 0."""
    oo = ViscoelasticOocyte(0.02, 0.02, 0.3, 0.0)
    p = Indenter(dev, oo, x0=1e-6)
    for _ in range(10):
        p.step(0.3, 0.5)                        # relaxed at ~5.9 um
    seen = False
    for _ in range(200):
        p.step(-0.5)
        if not p.in_contact and p.x > oo.x_c:
            seen = True
            # Out of contact the force is exactly zero and the surface sits ahead of the tip.
            assert p.force() == 0.0
            assert oo.x_c + oo.surface_deflection() > p.x
            break
    assert seen


# -- camera and driver ----------------------------------------------------------------------------

def test_camera_noise_rms_and_seed():
    n = 20000
    cam = Camera(noise_rms=0.05e-6, seed=42)
    x = np.array([cam.measure(1e-5) for _ in range(n)]) - 1e-5
    # The RMS of n Gaussian samples has relative standard error 1/sqrt(2n) = 0.5 %: 3 % is 6 SE.
    assert np.sqrt(np.mean(x**2)) == pytest.approx(0.05e-6, rel=0.03)
    # The mean has standard error 0.05 um/sqrt(n) = 3.5e-10 m: 5 SE.
    assert abs(x.mean()) < 5 * 0.05e-6 / math.sqrt(n)
    again = Camera(noise_rms=0.05e-6, seed=42)
    y = np.array([again.measure(1e-5) for _ in range(n)]) - 1e-5
    np.testing.assert_array_equal(x, y)
    cam.reset()
    np.testing.assert_array_equal([cam.measure(1e-5) - 1e-5 for _ in range(5)], x[:5])
    other = Camera(noise_rms=0.05e-6, seed=43)
    assert other.measure(1e-5) != x[0] + 1e-5


def test_camera_quantisation():
    cam = Camera(noise_rms=0.0, quantum="pixel")
    for x, q in ((0.74e-6, 0.5e-6), (0.76e-6, 1.0e-6), (-0.3e-6, -0.5e-6), (2.1e-6, 2.0e-6)):
        assert cam.measure(x) == pytest.approx(q, rel=1e-15)
    # With noise, rounding to a 0.05 um sub-pixel grid adds ~q^2/12 of variance:
    # total RMS sqrt(0.05^2 + 0.05^2/12) um; every reading is on the grid.
    q = 0.05e-6
    cam = Camera(noise_rms=0.05e-6, quantum=q, seed=5)
    r = np.array([cam.measure(0.123e-6) for _ in range(20000)])
    np.testing.assert_allclose(r / q, np.round(r / q), rtol=0, atol=1e-9)
    rms = np.sqrt(np.mean((r - 0.123e-6) ** 2))
    assert rms == pytest.approx(math.sqrt(0.05e-6**2 + q**2 / 12), rel=0.03)  # 6 SE as above


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_camera_latency(latency):
    cam = Camera(noise_rms=0.0, latency=latency)
    xs = 1e-7 * np.arange(20)
    got = [cam.measure(x) for x in xs]
    want = [xs[max(k - latency, 0)] for k in range(20)]
    assert got == want


def test_coil_driver():
    assert CoilDriver().segments(0.7, 1e-3) == [(1e-3, 0.7)]
    drv = CoilDriver(i_max=2.0, dac_bits=12)
    step = 4.0 / 4095
    assert drv.command(5.0) == pytest.approx(2.0, abs=step / 2)
    assert drv.command(0.001) / step == pytest.approx(round(0.001 / step), abs=1e-9)
    # First-order lag from 0 to 1 A: the impulse over one sample is exactly
    # Ts - tau (1 - e^(-Ts/tau)) A*s, and the current at the end 1 - e^(-Ts/tau).
    tau, Ts = 2e-4, 1e-3
    lag = CoilDriver(tau=tau, substeps=7)
    segs = lag.segments(1.0, Ts)
    assert sum(h for h, _ in segs) == pytest.approx(Ts, rel=1e-14)
    assert sum(h * i for h, i in segs) == pytest.approx(Ts - tau * (1 - math.exp(-Ts / tau)),
                                                        rel=1e-13)
    assert lag.current == pytest.approx(1 - math.exp(-Ts / tau), rel=1e-14)


# -- closed loop with the reference controller ----------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("K_Oo", [0.006, 0.02, 0.05])
def test_closed_loop_load_unload(dev, K_Oo):
    """Acceptance: RMS tracking <= 0.5 um, never lost, starting out of contact."""
    x_c = dev.x_u
    t, x_ref = load_unload_reference(x_c, dev.Ts)
    plant = Indenter(dev, ElasticOocyte(K_Oo, x_c), x0=x_ref[0])
    out = run_closed_loop(ReferenceController(dev), plant, x_ref)
    err = out["x_true"] - out["x_ref"]
    rms = math.sqrt(np.mean(err**2))
    worst = np.abs(err).max()
    print(f"K_Oo={K_Oo}: RMS {rms * 1e6:.4f} um, max {worst * 1e6:.4f} um, "
          f"peak |i| {np.abs(out['i']).max():.3f} A, saturated {int(out['status'].sum())}, "
          f"contact {out['in_contact'].mean():.2f}")
    assert not out["in_contact"][0] and out["in_contact"].any() and not out["in_contact"][-1]
    assert rms <= 0.5e-6
    assert worst <= 20e-6


@pytest.mark.slow
def test_closed_loop_noise_gives_design_note_current_noise(dev):
    """docs/design.md, "Noise": 0.05 um RMS camera noise -> ~12 mA RMS coil current at w0 = 140, K_i
    = 1e5."""
    dev = dev.with_overrides(K_i=1e5)
    plant = Indenter(dev, ElasticOocyte(0.02, 0.0), x0=3e-6)
    out = run_closed_loop(ReferenceController(dev), plant, np.full(8000, 3e-6),
                          camera=Camera(noise_rms=0.05e-6, seed=3))
    i_rms = np.std(out["i"][3000:])
    print(f"current noise: {i_rms * 1e3:.2f} mA RMS")
    # 5000 correlated samples: a few % statistical spread; the note gives "about 12 mA".
    assert i_rms == pytest.approx(12e-3, rel=0.1)


@pytest.mark.slow
def test_closed_loop_survives_withdrawal(dev):
    """Oocyte withdrawn (contact lost) and brought back: the indenter is never lost.
    (The final-error bound was set at K_i = 1e5.)"""
    dev = dev.with_overrides(K_i=1e5)
    for K in (0.006, 0.05):
        plant = Indenter(dev, ElasticOocyte(K, 0.0), x0=5e-6)

        def move(k, t, plant):
            if k == 1500:
                plant.oocyte.x_c = 40e-6        # abrupt withdrawal
            if k >= 3000:                       # brought back at 40 um/s
                plant.oocyte.x_c = max(0.0, 40e-6 - 40e-6 * (k - 3000) * dev.Ts)

        out = run_closed_loop(ReferenceController(dev), plant, np.full(5000, 5e-6),
                              on_sample=move)
        err = out["x_true"] - 5e-6
        print(f"withdrawal K_Oo={K}: max error {np.abs(err).max() * 1e6:.3f} um")
        assert not out["in_contact"][2000] and out["in_contact"][-1]
        assert np.abs(err).max() <= 20e-6
        assert abs(err[-1]) < 0.05e-6


def _probed_closed_loop_matrix(d, K_Oo):
    """One-sample map of (x, v, z, q) through ReferenceController.step and Indenter.step.

    The implementations are used as black boxes; the map is affine while nothing saturates and
    the indenter stays on one side of the surface, so central differences recover it exactly
    up to rounding.
    """
    x_c = d.x_u - 1e-3 if K_Oo > 0 else None     # far behind: always in contact
    r = d.x_u + 5e-6
    base = np.array([r, 0.0, r - d.x_u, 0.0, 0.0, 0.0, 0.0])
    h = np.array([1e-9, 1e-7, 1e-9, 1e-7, 1e-5, 1e-3, 1e-12])   # ~ the natural scale of each

    def f(s):
        oo = ElasticOocyte(K_Oo, x_c) if K_Oo > 0 else None
        p = Indenter(d, oo, x0=s[0], v0=s[1])
        c = ReferenceController(d)
        c.z, c.q = s[2:6], s[6]
        i = c.step(p.x, r)
        assert c.status() == 0
        p.step(i)
        return np.concatenate(([p.x, p.v], c.z, [c.q]))

    cols = [(f(base + h[j] * e) - f(base - h[j] * e)) / (2 * h[j]) for j, e in
            enumerate(np.eye(7))]
    return np.column_stack(cols)


@pytest.mark.slow
def test_probed_closed_loop_spectrum_matches_the_certificate_figures(dev):
    """docs/design.md, "The integral gain", from the implementations: max |eig| over K_Oo in [0,
    0.05] (attained at 0.05)
    is 0.9980 for K_i = 1e5, 0.99997 for 2e5, 1.0011 for 3e5. Checked with x_u != 0 too."""
    for K_i, expected, tol in ((1e5, 0.9980, 5e-5), (2e5, 0.99997, 5e-6), (3e5, 1.0011, 5e-5)):
        # tol: half a unit in the last digit docs/design.md quotes.
        for x_u in (0.0, 2e-4):
            d = dev.with_overrides(K_i=K_i, x_u=x_u)
            rho = {K: np.abs(np.linalg.eigvals(_probed_closed_loop_matrix(d, K))).max()
                   for K in (0.0, 0.025, 0.05)}
            print(f"K_i={K_i:g} x_u={x_u:g}: spectral radius "
                  + ", ".join(f"{K}: {v:.6f}" for K, v in rho.items()))
            assert rho[0.05] == pytest.approx(expected, abs=tol)
            assert rho[0.0] < rho[0.05] and rho[0.025] < rho[0.05]
