"""The firmware's constants are the correctly rounded exact values: the same bytes everywhere.

Each golden folder's constants are recomputed here from the paper's equations, written out by
hand in mpmath at 50 digits (independent of the CasADi model, of ``design/exact.py``'s
exponential and Riccati solver, and of any BLAS), and rounded once to the nearest double. The
golden ``design.json`` must hold exactly those doubles: a value that depended on the BLAS
kernel, the thread count or the processor would be off in its last bits on some machine and,
being correctly rounded here, it is not.
"""

from __future__ import annotations

import json
from pathlib import Path

import mpmath
import numpy as np
import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "firmware_c"
mp = mpmath.mp


def nearest(x) -> float:
    return mpmath.libmp.to_float(mpmath.mpf(x)._mpf_, rnd=mpmath.libmp.round_nearest)


def golden(name: str) -> dict:
    return json.loads((GOLDEN / name / "design.json").read_text())


def table(doc: dict) -> dict[str, float]:
    return {c["name"]: c["value"] for c in doc["parameter_table"]}


def device_values(doc: dict) -> dict[str, mpmath.mpf]:
    flat = {}
    for keys in doc["device"].values():
        if isinstance(keys, dict):
            flat.update({k: v for k, v in keys.items()})
    return flat


def observer_exact(v: dict):
    """Eq. (7)-(10) with the paper's gains, scaled by S = 1 µm diag(1, w0, w0^2, w0^3), held by
    a zero-order hold: (Ad_s, Bd_s, S) in mpmath."""
    m, K_e, K_m_c, K_v_c, w0, Ts = (mpmath.mpf(v[k]) for k in
                                    ("m", "K_e", "K_m_c", "K_v_c", "w0", "Ts"))
    L = [4 * w0, 6 * w0**2, 4 * w0**3, w0**4]
    A = mpmath.matrix([[-L[0], 1, 0, 0],
                       [-L[1], -K_v_c / m, 1, 0],
                       [-L[2], -K_m_c / m, 0, 1],
                       [-L[3], 0, 0, 0]])
    B = mpmath.matrix([[0, L[0]], [K_e / m, L[1]], [0, L[2]], [0, L[3]]])
    # The firmware's scaling: S rounded to doubles, as the design uses it.
    S = [nearest(mpmath.mpf(1e-6) * w0**k) for k in range(4)]
    inp = [mpmath.mpf(1), mpmath.mpf(1e-6)]
    M = mpmath.zeros(6, 6)
    for r in range(4):
        for c in range(4):
            M[r, c] = A[r, c] * mpmath.mpf(S[c]) / mpmath.mpf(S[r]) * Ts
        for c in range(2):
            M[r, 4 + c] = B[r, c] * inp[c] / mpmath.mpf(S[r]) * Ts
    E = mpmath.expm(M, method="pade")
    return E[:4, :4], E[:4, 4:], S


@pytest.mark.parametrize("folder", ["eggsense_table1", "eggsense_table1_float"])
def test_observer_constants_are_the_correctly_rounded_exact_values(folder):
    doc = golden(folder)
    assert doc["device"]["observer"]["gains"] == "paper"
    assert doc["device"]["sampling"]["method"] == "zoh"
    p = table(doc)
    with mpmath.workdps(50):
        Ad, Bd, S = observer_exact(device_values(doc))
        checked = 0
        for r in range(4):
            for c in range(4):
                if f"Ad_{r}{c}" in p:
                    assert p[f"Ad_{r}{c}"] == nearest(Ad[r, c]), (r, c)
                    checked += 1
            for c in range(2):
                if f"Bd_{r}{c}" in p:
                    assert p[f"Bd_{r}{c}"] == nearest(Bd[r, c]), (r, c)
                    checked += 1
    assert checked == 24
    assert doc["derived"]["scaling"]["S"] == S


@pytest.mark.parametrize("folder", ["eggsense_table1", "eggsense_table1_float"])
def test_compound_scalar_constants_are_correctly_rounded(folder):
    doc = golden(folder)
    p = table(doc)
    v = {k: mpmath.mpf(x) for k, x in device_values(doc).items() if isinstance(x, float)}
    x_scale = mpmath.mpf(1e-6)
    with mpmath.workdps(50):
        S2 = mpmath.mpf(doc["derived"]["scaling"]["S"][2])
        expected = {
            "Kff_s": v["K_m_c"] / v["K_e"] * x_scale,
            "qs_max": v["i_max"] / (v["K_i"] * x_scale),
            "reseed_z3": -(v["K_m_c"] / v["K_e"] * x_scale) / (v["m"] * S2 / v["K_e"]),
            "cI_02": v["m"] * S2 / v["K_e"],
            "K_i_s": v["K_i"] * x_scale,
            "freeze_push_i": v["freeze_force"] / v["K_e"],
            "cap_a": v["F_max"] / (v["K_limit"] * x_scale),
        }
        for name, value in expected.items():
            assert p[name] == nearest(value), name


def eslkf_exact(v: dict, S: list[float]):
    """The ES-LKF of docs/design.md ("The ES-LKF") on its scaled state, latency 1: the model of
    eq. (3) with the force as an integrated random walk, Van Loan's sampled noise, and the
    Riccati equation by Newton's method on its Kronecker form from the plain iteration."""
    m, K_v, K_m, K_e, Ts = (mpmath.mpf(v[k]) for k in ("m", "K_v", "K_m", "K_e", "Ts"))
    q, sigma = mpmath.mpf(v["q_force_rate"]), mpmath.mpf(v["sigma_camera"])
    Ac = mpmath.matrix([[0, 1, 0, 0], [-K_m / m, -K_v / m, 1 / m, 0], [0, 0, 0, 1],
                        [0, 0, 0, 0]])
    Bc = [0, K_e / m, 0, 0]
    Sm = [mpmath.mpf(s) for s in S[:4]]
    As = mpmath.matrix(4, 4)
    for r in range(4):
        for c in range(4):
            As[r, c] = Ac[r, c] * Sm[c] / Sm[r]
    M = mpmath.zeros(5, 5)
    M[:4, :4] = As * Ts
    for r in range(4):
        M[r, 4] = Bc[r] / Sm[r] * Ts
    E = mpmath.expm(M, method="pade")
    V = mpmath.zeros(8, 8)
    V[:4, :4] = -As * Ts
    V[4:, 4:] = As.T * Ts
    V[3, 7] = q * Ts / Sm[3] ** 2
    W = mpmath.expm(V, method="pade")
    Qd = W[4:, 4:].T * W[:4, 4:]
    A = mpmath.zeros(5, 5)
    A[:4, :4] = E[:4, :4]
    A[4, 0] = 1
    Bv = [E[r, 4] for r in range(4)] + [0]
    Q = mpmath.zeros(5, 5)
    for r in range(4):
        for c in range(4):
            Q[r, c] = (Qd[r, c] + Qd[c, r]) / 2
    C = mpmath.matrix([[0], [0], [0], [0], [1]])
    R = (sigma / mpmath.mpf(1e-6)) ** 2
    P = Q
    for _ in range(3000):          # the plain Riccati recursion, to ~1e-12
        K = P * C / ((C.T * P * C)[0, 0] + R)
        P = A * (P - K * C.T * P) * A.T + Q
    n = 5
    for _ in range(3):             # Newton: each step doubles the digits
        K = P * C / ((C.T * P * C)[0, 0] + R)
        F = A * (mpmath.eye(n) - K * C.T)
        rhs = Q + A * K * K.T * A.T * R
        big = mpmath.matrix(n * n, n * n)
        for a in range(n):
            for b in range(n):
                for c in range(n):
                    for d in range(n):
                        big[a * n + b, c * n + d] = (a == c and b == d) - F[a, c] * F[b, d]
        x = mpmath.lu_solve(big, mpmath.matrix([rhs[a, b] for a in range(n) for b in range(n)]))
        P = mpmath.matrix([[x[a * n + b] for b in range(n)] for a in range(n)])
    K = P * C / ((C.T * P * C)[0, 0] + R)
    AK = A * K
    Ad = A - AK * C.T
    return Ad, Bv, AK


@pytest.mark.slow
def test_eslkf_constants_are_the_correctly_rounded_exact_values():
    doc = golden("eggsense_table1")
    assert doc["device"]["force"]["latency"] == 1
    p = table(doc)
    v = device_values(doc)
    with mpmath.workdps(50):
        # The filter's bandwidth and scaling (docs/design.md, "Scaling"), each rounded once.
        m = mpmath.mpf(v["m"])
        w_f = nearest((mpmath.mpf(v["q_force_rate"])
                       / (m**2 * mpmath.mpf(v["sigma_camera"])**2 * mpmath.mpf(v["Ts"])))
                      ** (1 / mpmath.mpf(8)))
        S = [1e-6] + [nearest(mpmath.mpf(1e-6) * f) for f in (w_f, m * mpmath.mpf(w_f) ** 2,
                                                             m * mpmath.mpf(w_f) ** 3)] + [1e-6]
        Ad, Bv, AK = eslkf_exact(device_values(doc), S)
        checked = 0
        for r in range(5):
            for c in range(5):
                if f"Ae_{r}{c}" in p:
                    assert p[f"Ae_{r}{c}"] == nearest(Ad[r, c]), (r, c)
                    checked += 1
            if f"Be_{r}0" in p:
                assert p[f"Be_{r}0"] == nearest(Bv[r]), r
                checked += 1
            if f"Be_{r}1" in p:
                assert p[f"Be_{r}1"] == nearest(AK[r, 0]), r
                checked += 1
    assert checked >= 20


def test_reported_poles_are_rounded_exact_eigenvalues():
    """design.json's observer poles: the eigenvalues of the exact matrices, rounded, so the
    same on every machine (a LAPACK eigenvalue differs in its last bits between kernels)."""
    doc = golden("eggsense_table1")
    with mpmath.workdps(50):
        Ad, _, _ = observer_exact(device_values(doc))
        exact = sorted((complex(nearest(mpmath.re(e)), nearest(mpmath.im(e)))
                        for e in mpmath.eig(Ad, left=False, right=False)),
                       key=lambda c: (c.real, c.imag))
    poles = [complex(re, im) for re, im in doc["derived"]["poles"]["observer_discrete"]]
    # Exact to the rounding of the scaled matrix's entries (Ad_s holds them rounded).
    assert np.allclose(poles, exact, rtol=1e-15, atol=0)
    # And the figure is a deterministic function of those doubles: the same eigenvalues once
    # more from the golden Ad_s itself, in high precision.
    Ad_s = doc["derived"]["scaling"]["Ad_s"]
    with mpmath.workdps(60):
        again = sorted((complex(nearest(mpmath.re(e)), nearest(mpmath.im(e)))
                        for e in mpmath.eig(mpmath.matrix(Ad_s), left=False, right=False)),
                       key=lambda c: (c.real, c.imag))
    assert poles == again


# -- the analysis of the loop: reported figures that no LAPACK kernel can move ----------------

def _default_design():
    from virco.design.device import default_device_path, load_device
    from virco.design.synthesis import make_design

    return make_design(load_device(default_device_path()))


def _raw_figures(assurance) -> dict:
    """Every reported number of an assessment at full double precision (design.json rounds
    them to 7 digits, which would hide a change in the last bits)."""
    cert, limit = assurance.certificate, assurance.force_limit
    out = {"worst": cert.worst_case(), "by_latency": cert.worst_rho_by_latency(),
           "nominal": cert.nominal_rho(0), "limit": limit.worst_case(),
           "stiffest": limit.at_stiffest(), "passed": (cert.passed, limit.passed)}
    for name, m in assurance.margins.items():
        out[f"margins {name}"] = m.to_json()
    for name, n in assurance.noise.items():
        out[f"noise {name}"] = n.to_json()
    out["hold"] = assurance.hold.to_json()
    return out


def _perturbing(fn, rel):
    """``fn`` with its result moved by up to ``rel`` (relative), entry by entry, as another
    BLAS kernel's rounding would (a fixed pattern, not random: the test is repeatable)."""
    def wrapped(*args, **kwargs):
        out = np.asarray(fn(*args, **kwargs))
        pattern = np.cos(np.arange(out.size) * 2.3).reshape(out.shape)
        return out * (1.0 + rel * pattern)
    return wrapped


@pytest.mark.slow
def test_reported_figures_do_not_move_when_lapack_does(monkeypatch):
    """The certificate's, the force-limited loop's, the margins', the noise figures' and the hold
    check's numbers, at full precision, are the same bits when every eigenvalue and every
    linear solve LAPACK returns is moved by up to 1e-13: a hundred times what separates two
    kernels. (Before the exact recomputation, the worst radius alone moved by ~1e-13.)"""
    from virco.design.assurance import assess

    from virco.design.certificate import certify

    design = _default_design()
    reference = _raw_figures(assess(design))
    lapack = certify(design).rho.max()
    monkeypatch.setattr(np.linalg, "eigvals", _perturbing(np.linalg.eigvals, 1e-13))
    monkeypatch.setattr(np.linalg, "solve", _perturbing(np.linalg.solve, 1e-13))
    perturbed = _raw_figures(assess(design))
    assert perturbed == reference
    # The perturbation reaches what LAPACK returns: its own largest radius moves.
    assert certify(design).rho.max() != lapack


def test_reported_radii_are_mpmaths_eigenvalues_correctly_rounded():
    """The worst radius of the certificate and of the force-limited loop are the largest moduli
    of mpmath's eigenvalues (80 digits, this test's own call) of the very matrices of their
    cases, rounded to the nearest double; design.json holds them to 7 digits."""
    from virco.design.certificate import certify
    from virco.design.eslkf import make_eslkf
    from virco.design.force_limit import check_limited_loop, limited_loop
    from virco.design.loop import closed_loop

    design = _default_design()
    dev = design.device
    cert = certify(design)
    c, k, j = cert.worst_index
    F = closed_loop(design, cert.K_Oo[k], cert.factors[c], cert.latencies[j], dev.latency_max).F
    limit = check_limited_loop(design, make_eslkf(dev))
    w = limit.worst_case()
    c2 = [tuple(f) for f in limit.factors].index(tuple(w["factors"].values()))
    M = limited_loop(design, make_eslkf(dev), w["K_Oo"], limit.factors[c2], w["latency"],
                     dev.latency_max)
    doc = golden("eggsense_table1")
    for matrix, value, reported in (
            (F, cert.worst_rho, doc["certificate"]["worst_case"]["spectral_radius"]),
            (M, w["spectral_radius"], doc["force_limit"]["worst_case"]["spectral_radius"])):
        with mpmath.workdps(80):
            r = max(abs(e) for e in mpmath.eig(mpmath.matrix(matrix.tolist()), left=False,
                                               right=False))
        assert value == nearest(r)
        assert reported == float(f"{nearest(r):.7g}")
        # LAPACK's radius of the same matrix is close, not the same bits in general.
        assert np.abs(np.linalg.eigvals(matrix)).max() == pytest.approx(value, rel=1e-13)


def test_fixed_order_products_are_plain_ieee_sums():
    """design/discretize.py's matrix products and exponential are the same bits as the same
    sums and products in plain Python floats (no BLAS, no fused multiply-add): what the loops'
    matrices are built from."""
    from virco.design.discretize import expm, product

    rng = np.random.default_rng(5)
    A, B = rng.standard_normal((2, 3, 5, 5))
    P = product(A, B)
    for s in range(3):
        for i in range(5):
            for j in range(5):
                acc = float(A[s, i, 0]) * float(B[s, 0, j])
                for k in range(1, 5):
                    acc = acc + float(A[s, i, k]) * float(B[s, k, j])
                assert P[s, i, j] == acc
    # The exponential: Taylor terms and squarings through product(), on the plant's matrix of
    # one 1 ms sample at the certificate's stiffest oocyte (as design/loop.py discretises it),
    # against mpmath's at 50 digits: within ~10 ulps.
    m, K_v, K_m, K_e, K_Oo, Ts = 8e-6, 7.32e-5, -9.79e-4, 3.73e-7, 0.05, 1e-3
    M = np.array([[0.0, Ts, 0.0], [-(K_m + K_Oo) / m * Ts, -K_v / m * Ts, K_e / m * Ts],
                  [0.0, 0.0, 0.0]])
    E = expm(M)
    with mpmath.workdps(50):
        exact_E = mpmath.expm(mpmath.matrix(M.tolist()))
    assert np.allclose(E, [[nearest(exact_E[r, c]) for c in range(3)] for r in range(3)],
                       rtol=4e-15, atol=0.0)


def test_the_hold_checks_camera_noise_is_built_from_exact_draws():
    """The hold check's noise: each sample the sum, in order, of 12 of the generator's exact
    dyadic uniform draws less 6 (no C library function), white with the stated RMS."""
    from virco.design import hold

    n = 5700
    noise = hold.camera_noise(n)
    u = np.random.default_rng(hold.CAMERA_SEED).random((hold.UNIFORMS, n))
    for k in (0, 1, 2837, n - 1):
        acc = 0.0
        for r in range(hold.UNIFORMS):
            acc = float(u[r, k]) if r == 0 else acc + float(u[r, k])
        assert noise[k] == hold.CAMERA_NOISE * (acc - 6.0)
    # Irwin-Hall: variance 1, bounded by 6 RMS; the lag-1 correlation of white noise.
    assert noise.std() / hold.CAMERA_NOISE == pytest.approx(1.0, abs=0.04)  # 0.973 measured
    assert abs(noise.mean()) < 0.05 * hold.CAMERA_NOISE
    assert abs(noise).max() <= 6.0 * hold.CAMERA_NOISE
    assert abs(np.corrcoef(noise[:-1], noise[1:])[0, 1]) < 0.04
