"""Single precision: the float firmware against the float64 reference, and why the bound holds.

The bound, for the float firmware closing the loop on the simulated indenter, against
the reference closing the loop on its own copy of the plant with an identically seeded camera:

* coil current within ``CURRENT_BOUND = 1e-3 * i_max`` (2 mA),
* position estimate within ``POSITION_BOUND = 0.01 µm``.

Why these numbers: they are what the instrument cannot resolve anyway. The camera's 0.05 µm RMS
tracking noise already moves the coil current by about 12 mA RMS (docs/design.md, "Noise"), so 2 mA
is a sixth of the current noise, and 0.01 µm is a fifth of the position noise.

Why float meets them, a priori: with the state scaled to µm (docs/design.md, "Scaling") every
quantity
the step rounds is of the size of the current or of the position, so one step's rounding is a
perturbation of about ``eps_f * |i|`` (``eps_f = 2**-24``) on the current and ``eps_f * |x|`` on the
position. In a stable loop whose slowest mode has modulus ``rho`` a persistent perturbation
accumulates at most by ``1 / (1 - rho)``; ``rho`` is computed here from the closed-loop matrix
(0.9980 over K_Oo in [0, 0.05] N/m, docs/design.md, "The integral gain"). That predicts ~2e-5 A and
~4e-10 m, two
decades below the bound; the tests check that the measured error is near that prediction (so the
scaling works as intended) and below the bound.

Open loop (replaying recorded measurements) the comparison is different: with no plant the
controller has eigenvalues at 1 (docs/design.md, "The rejection integrates"), and rounding drifts
along that mode, where
the virtual-input estimate and the current move together. The replay test shows the drift is that
mode and nothing else.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.linalg

from virco.harness.world.camera import Camera
from virco.harness.reference import ReferenceController, reference_design
from virco.harness.experiments.scenarios import LOST_DISTANCE, load_unload

#: Unit roundoff of binary32.
EPS_F = 2.0 ** -24
#: The tracking requirement (RMS <= 0.5 µm, docs/experiments.md), which must hold in float too [m].
RMS_BOUND = 0.5e-6
#: The float bound, as a fraction of i_max, and absolute for the position estimate [m].
CURRENT_BOUND_FRACTION = 1e-3
POSITION_BOUND = 0.01e-6
STIFFNESSES = (0.006, 0.02, 0.05)  # N/m: the paper's range


def current_bound(device) -> float:
    """The float bound on the coil current [A]: 1e-3 of i_max."""
    return CURRENT_BOUND_FRACTION * device.i_max


#: The stiffnesses over which closed_loop_rho takes its largest modulus [N/m].
RHO_STIFFNESSES = np.linspace(0.0, 0.05, 26)


def closed_loop_rho(device, stiffnesses=RHO_STIFFNESSES) -> float:
    """Largest modulus of the discrete closed-loop eigenvalues over the stiffness range.

    Built here from the reference's matrices and an exact ZOH of the plant (eq. 3 with an elastic
    oocyte touching at x_u), unsaturated control law, state [x, v, z1..z4, q]: independent of the
    generated code.
    """
    r = reference_design(device)
    worst = 0.0
    for K_Oo in stiffnesses:
        A = np.array([[0.0, 1.0], [-(r.K_m + K_Oo) / r.m, -r.K_v / r.m]])
        B = np.array([[0.0], [r.K_e / r.m]])
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2:] = A * r.Ts, B * r.Ts
        E = scipy.linalg.expm(M)
        Ap, Bp = E[:2, :2], E[:2, 2:]
        # i = Kff (x_ref - x_u) + K_i q - Kff z1 - (m/K_e) z3; x_ref is an input, left out.
        k = np.zeros(7)
        k[2], k[4], k[6] = -r.Kff, -r.m / r.K_e, r.K_i
        Acl = np.zeros((7, 7))
        Acl[:2, :2] = Ap
        Acl[:2] += Bp @ k[None, :]
        Acl[2:6, 2:6] = r.Ad
        Acl[2:6] += np.outer(r.Bd[:, 0], k)
        Acl[2:6, 0] += r.Bd[:, 1]           # the camera reads x
        Acl[6, 6], Acl[6, 2] = 1.0, -r.Ts    # q += Ts (x_ref - x_hat)
        worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(Acl)))))
    return worst


@pytest.mark.slow
def test_closed_loop_rho_is_0_9980_at_K_i_1e5(device_ki_1e5):
    # docs/design.md quotes 0.9980 (four decimals) for K_i = 1e5 over [0, 0.05] N/m.
    assert closed_loop_rho(device_ki_1e5) == pytest.approx(0.9980, abs=5e-5)


def _cameras():
    # Ideal, and the paper's tracker: 0.05 µm RMS Gaussian noise, seeded, with and without one
    # frame of latency. (A pixel-quantised camera is left out on purpose: a rounding difference
    # of 1e-12 m can flip a reading by a whole 0.5 µm pixel, after which the two loops are
    # different experiments, not the same one in two precisions.)
    return {"ideal": lambda: None, "noise": lambda: Camera(seed=11),
            "noise+latency": lambda: Camera(seed=12, latency=1)}


#: (device label, device overrides, cameras): every stiffness runs with each camera.
_SCENARIOS = (("default", {}, ("ideal", "noise+latency")), ("x_u!=0", {"x_u": 3.3e-4}, ("noise",)))


@pytest.fixture(scope="module")
def closed_loop_runs(make_firmware):
    """(device, scenario name) -> (float run, double reference run) for every scenario."""
    runs = {}
    for label, overrides, cameras in _SCENARIOS:
        device, fw = make_firmware(real="float", **overrides)
        for K_Oo in STIFFNESSES:
            for cam in cameras:
                make = _cameras()[cam]
                got = load_unload(fw, device, K_Oo, camera=make())
                want = load_unload(ReferenceController(device), device, K_Oo, camera=make())
                runs[(label, K_Oo, cam)] = (device, got, want)
    return runs


@pytest.mark.slow
def test_float_tracks_in_closed_loop(closed_loop_runs):
    """The tracking requirement (RMS <= 0.5 µm, never lost) holds for the float firmware, with noise
    and latency too, and nothing is rejected or saturated on the way."""
    for key, (_device, got, _) in closed_loop_runs.items():
        f = got.figures
        assert f["rms_error"] <= RMS_BOUND and not f["lost"], (key, got.format())
        assert f["max_error"] < LOST_DISTANCE
        assert f["saturated_samples"] == 0 and f["rejected_samples"] == 0, key


@pytest.mark.slow
def test_float_error_against_double_reference_in_closed_loop(closed_loop_runs):
    """Current within 1e-3 i_max and position estimate within 0.01 µm of the double reference,
    and near the a-priori rounding estimate (module docstring)."""
    rows = []
    rhos = {}
    for key, (device, got, want) in closed_loop_runs.items():
        g, w = got.trace, want.trace
        di = float(np.max(np.abs(g["i"] - w["i"])))
        dx = float(np.max(np.abs(g["position_estimate"] - w["position_estimate"])))
        dF = float(np.max(np.abs(g["force_estimate"] - w["force_estimate"])))
        rho = rhos.setdefault(key[0], closed_loop_rho(device))
        est_i = EPS_F * np.max(np.abs(w["i"])) / (1.0 - rho)
        est_x = EPS_F * np.max(np.abs(w["position_estimate"])) / (1.0 - rho)
        rows.append((key, di, est_i, dx, est_x, dF))
        assert di <= current_bound(device), (key, di)
        assert dx <= POSITION_BOUND, (key, dx)
        # The force estimate is a combination of the same states: relative 1e-3 of the
        # largest force (0.2 µN), the same fraction as the current bound.
        assert dF <= 1e-3 * np.max(np.abs(w["force_true"])), (key, dF)
        # The rounding model explains the error: within a factor 10 of the prediction (measured
        # 0.2-1.5x). A float error far above it would mean the scaling no longer works.
        assert di <= 10 * est_i and dx <= 10 * est_x, (key, di, est_i, dx, est_x)
        np.testing.assert_array_equal(g["status"], w["status"])
    for key, di, est_i, dx, est_x, dF in rows:
        print(f"{key}: |di| {di:.2e} A (model {est_i:.1e}), |dx_hat| {dx:.2e} m "
              f"(model {est_x:.1e}), |dF_hat| {dF:.2e} N")
    worst_i = max(r[1] for r in rows)
    worst_x = max(r[3] for r in rows)
    print(f"worst: {worst_i:.2e} A = {worst_i / 2.0:.1e} i_max, {worst_x * 1e6:.1e} µm")


@pytest.mark.slow
def test_double_firmware_error_is_rounding_free_by_comparison(closed_loop_runs, make_firmware):
    """The same comparison for the double firmware gives ~1e-12 A: the float error above is
    single-precision rounding, not a difference in what the two implement."""
    device, fw = make_firmware(real="double")
    cam = _cameras()["noise+latency"]
    got = load_unload(fw, device, 0.02, camera=cam())
    _, got_f, want = closed_loop_runs[("default", 0.02, "noise+latency")]
    di = np.max(np.abs(got.trace["i"] - want.trace["i"]))
    # The tolerance of the double C: relative 1e-9.
    assert di <= 1e-9 * np.max(np.abs(want.trace["i"]))
    assert np.max(np.abs(got_f.trace["i"] - want.trace["i"])) > 100 * di


@pytest.mark.slow
def test_replay_drift_is_the_marginal_mode(closed_loop_runs, make_firmware):
    """Replaying recorded measurements open loop, float and double drift apart along the
    controller's eigenvalue at 1 (docs/design.md, "The rejection integrates"): the current and the
    virtual-input
    estimate move together (i + I_hat stays close), the position estimate does not move."""
    device, fw = make_firmware(real="float")
    _, got, _ = closed_loop_runs[("default", 0.02, "ideal")]
    xm, xr = got.trace["x_meas"], got.trace["x_ref"]
    ref = ReferenceController(device)
    ref.init(xm[0])
    want = ref.run(xm, xr)
    fw.init(xm[0])
    replay = fw.run(xm, xr)
    di = np.abs(replay["i"] - want["i"])
    dsum = np.abs((replay["i"] + replay["virtual_input"]) - (want["i"] + want["virtual_input"]))
    dx = np.abs(replay["position_estimate"] - want["position_estimate"])
    print(f"replay: max |di| {di.max():.2e} A, max |d(i + I_hat)| {dsum.max():.2e} A, "
          f"max |dx_hat| {dx.max():.2e} m")
    assert dx.max() <= POSITION_BOUND
    # Unsaturated, i + I_hat = Kff (x_ref - x_u) + K_i q: it depends on x_hat only through q,
    # so it obeys the closed-loop bound; the drift of i itself is at least 10x larger.
    assert dsum.max() <= current_bound(device)
    assert di.max() >= 10 * dsum.max()


@pytest.mark.slow
def test_float_source_has_no_double_arithmetic(make_firmware):
    """No double in the float source: the type never appears, no libm function is called, and
    every floating literal carries the f suffix. (CasADi's own printer, the fallback, writes
    unsuffixed 0., 1. and 0.5 inside the core; those must at least be exact in float, so the
    compiler converts them once, at compile time. The cross build confirms that no software
    double is linked: test_target_build.py.)"""
    _, fw = make_firmware(real="float")
    text = (fw.folder / "virco.c").read_text() + (fw.folder / "virco.h").read_text()
    code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)  # comments may say "double"
    assert not re.search(r"\bdouble\b", code)
    assert not re.search(r"\b(fmin|fmax|fabs|sqrt|floor|ceil|round)\s*\(", code)
    literals = re.findall(r"(?<![\w.])(\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(f?)(?![\w.])",
                          code)
    assert literals
    unsuffixed = [digits for digits, suffix in literals if not suffix]
    assert all(float(np.float32(d)) == float(d) for d in unsuffixed), unsuffixed
    if "codegen/sx_printer.py" in text:  # the typed printer (the default) types every literal
        assert not unsuffixed, unsuffixed



@pytest.mark.slow
def test_float_eslkf_within_a_tenth_of_a_nanonewton_of_double(closed_loop_runs):
    """The ES-LKF's force in the float firmware against the double reference along the same
    closed-loop runs (ideal camera, noise and latency, x_u != 0; 0.006-0.05 N/m). The
    requirement is 0.1 nN RMS; measured 0.1-1.0 pN RMS (3.5 pN max), so the bound is 5 pN:
    single precision costs nothing next to the filter's own 0.5-1.2 nN against the plant."""
    worst = 0.0
    for key, (_device, got, want) in closed_loop_runs.items():
        d = got.trace["force_eslkf"] - want.trace["force_eslkf"]
        rms = float(np.sqrt(np.mean(d**2)))
        worst = max(worst, rms)
        assert rms <= 5e-12, (key, rms)
        print(f"{key}: ES-LKF float - double {rms:.2e} N RMS, {np.max(np.abs(d)):.2e} N max")
    print(f"worst {worst:.2e} N RMS")
