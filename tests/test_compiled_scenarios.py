"""The compiled scenario path against the Python closed loop it replaces.

:func:`virco.harness.experiments.closed_loop.run_compiled` runs a scenario's closed loop in one C
call
(``Firmware.run_compiled``, ``harness/runners/c/virco_batch.c``: the generated firmware, the C
plant, the
camera's own draws).
Every check here runs the same scenario twice, compiled and with the Python closed loop
(``harness/experiments/closed_loop.py`` on ``harness/world/plant.py``), independently, and compares:

* trajectories: positions within 1e-12 m, currents within 1e-8 A (elastic: both exact, measured
  1e-19 m; Hertz and viscoelastic: RK4 with contact location against DOP853 at rtol 1e-10,
  measured 2e-15 m and 4e-10 A), the status words and contact flags equal;
* figures: ``|compiled - python| <= FIGURE_TOL * max(|python|, unit)``, ``unit`` the unit the
  figure is printed in (1 µm, 1 nN, ...), so a figure near 0 is compared on its own scale
  (measured worst 2e-8 over every scenario of ``virco simulate`` with both controllers);
  counts and flags equal.

The camera's random stream is the same in both (the C reads the camera's draws). The
Monte Carlo's own stream (xoshiro256**, ziggurat) is checked against the normal
distribution and against the camera's stream through the figure it drives, the current noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from virco.harness.experiments import scenarios
from virco.harness.experiments import monte_carlo
from virco.harness.runners import batch
from virco.harness.world.camera import Camera, CoilDriver
from virco.harness.experiments.closed_loop import (load_unload_reference, run_closed_loop,
                                                   run_compiled)
from virco.harness.runners.firmware import Firmware
from virco.harness.world.oocyte import ViscoelasticOocyte
from virco.harness.world.plant import Indenter
from virco.harness.reference import ReferenceController
from virco.harness.experiments.scenarios import SCENARIOS, _UNITS

X_TOL = 1e-12     # m
I_TOL = 1e-8      # A
FIGURE_TOL = 1e-6

SHORT = {"ramp_time": 0.5, "hold": 0.1}  # the scenarios' protocol, shorter


@pytest.fixture(scope="module")
def firmware(make_firmware):
    device, virco = make_firmware()
    _, pid = make_firmware(controller="pid")
    return device, {"virco": virco, "pid": pid}


def _both(monkeypatch, run):
    """``run()`` compiled (the Python loop forbidden), then with the Python loop alone."""
    def forbidden(*args, **kwargs):
        raise AssertionError("the compiled path fell back to the Python loop")
    with monkeypatch.context() as m:
        m.setattr(scenarios, "_run_chunked", forbidden)
        compiled = run()
    with monkeypatch.context() as m:
        m.setattr(scenarios, "COMPILED", False)
        python = run()
    return compiled, python


def assert_same_figures(compiled: dict, python: dict) -> None:
    assert list(compiled) == list(python)
    for key, value in python.items():
        other = compiled[key]
        if isinstance(value, (bool, np.bool_, str, int, np.integer)):
            assert other == value, key
            continue
        unit = 1.0 / _UNITS.get(key, ("", 1.0))[1]
        assert abs(other - value) <= FIGURE_TOL * max(abs(value), unit), (key, other, value)


def assert_same_trace(compiled: dict, python: dict) -> None:
    assert list(compiled) == list(python)
    assert compiled["t"].size == python["t"].size
    np.testing.assert_array_equal(compiled["t"], python["t"])
    np.testing.assert_array_equal(compiled["x_ref"], python["x_ref"])
    for key in ("x_true", "x_meas", "position_estimate", "x_c", "indentation"):
        np.testing.assert_allclose(compiled[key], python[key], rtol=0, atol=X_TOL, err_msg=key)
    for key in ("i", "i_coil", "virtual_input"):
        np.testing.assert_allclose(compiled[key], python[key], rtol=0, atol=I_TOL, err_msg=key)
    for key in ("force_true", "force_estimate", "force_eslkf"):  # N: X_TOL x the stiffest contact
        np.testing.assert_allclose(compiled[key], python[key], rtol=0, atol=0.05 * X_TOL,
                                   err_msg=key)
    np.testing.assert_array_equal(compiled["status"], python["status"])
    np.testing.assert_array_equal(compiled["in_contact"], python["in_contact"])


CASES = [  # (scenario, controller, options); noisy camera unless said otherwise
    ("load-unload", "virco", {"model": "elastic", "K_Oo": 0.05}),
    ("load-unload", "pid", {"model": "elastic", "K_Oo": 0.006, "start_depth": 2e-6}),
    ("contact-loss", "virco", {"model": "elastic"}),
    ("contact-loss", "pid", {"model": "elastic"}),
    pytest.param("force-indentation", "virco", {"model": "hertz", "K_Oo": 0.05, **SHORT},
                 marks=pytest.mark.slow),
    pytest.param("force-indentation", "virco", {"model": "viscoelastic", **SHORT},
                 marks=pytest.mark.slow),
    pytest.param("load-unload", "pid", {"model": "viscoelastic", "K_Oo": 0.05,
                                        "start_depth": 2e-6, **SHORT}, marks=pytest.mark.slow),
    pytest.param("contact-loss", "virco", {"model": "viscoelastic", "away": 0.3, "settle": 0.2,
                                           "ramp_time": 0.5, "hold": 0.1},
                 marks=pytest.mark.slow),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, law, options", CASES)
def test_scenario_runs_as_the_python_loop(firmware, monkeypatch, name, law, options):
    device, fws = firmware
    camera = Camera(Ts=device.Ts, noise_rms=0.05e-6, latency=1, seed=2)
    compiled, python = _both(monkeypatch, lambda: SCENARIOS[name](fws[law], device,
                                                                  camera=camera, **options))
    assert_same_trace(compiled.trace, python.trace)
    assert_same_figures(compiled.figures, python.figures)
    assert python.trace["in_contact"].any()


def test_quantised_camera_and_a_lost_run_end_alike(firmware, monkeypatch):
    """Readings rounded to the pixel and so noisy that the firmware rejects them and latches its
    fault: the indenter runs away out of the field of view, and both paths end the run after
    the same chunk of samples."""
    device, fws = firmware
    camera = Camera(Ts=device.Ts, noise_rms=30e-6, quantum="pixel", latency=1, seed=1)
    compiled, python = _both(monkeypatch, lambda: SCENARIOS["load-unload"](
        fws["virco"], device, camera=camera, **SHORT))
    full = load_unload_reference(device.x_u, device.Ts, **SHORT)[1].size
    assert python.figures["lost"] and python.trace["t"].size < full
    assert python.trace["t"].size % scenarios._CHUNK == 0
    assert python.figures["rejected_samples"] > 0 and python.trace["status"][-1] & 8
    assert_same_trace(compiled.trace, python.trace)
    assert_same_figures(compiled.figures, python.figures)


def test_plant_and_camera_are_left_as_the_python_loop_leaves_them(firmware):
    device, fws = firmware
    _, x_ref = load_unload_reference(device.x_u, device.Ts, ramp_time=0.3, hold=0.05)

    def setup():
        oo = ViscoelasticOocyte(0.01, 0.01, 0.3, x_c=device.x_u)
        return (Indenter(device, oo, x0=x_ref[0]),
                Camera(Ts=device.Ts, noise_rms=0.1e-6, latency=2, seed=7))
    plant_c, cam_c = setup()
    rec = run_compiled(fws["virco"], plant_c, x_ref, cam_c, device.Ts)
    plant_p, cam_p = setup()
    py = run_closed_loop(Firmware(fws["virco"].folder), plant_p, x_ref, cam_p, Ts=device.Ts)
    assert rec is not None
    np.testing.assert_allclose(rec["x_meas"], py["x_meas"], rtol=0, atol=X_TOL)
    assert plant_c.t == plant_p.t
    assert plant_c.x == pytest.approx(plant_p.x, abs=X_TOL)
    assert plant_c.v == pytest.approx(plant_p.v, abs=1e-9)
    assert plant_c.oocyte.state[0] == pytest.approx(plant_p.oocyte.state[0], abs=X_TOL)
    # The camera goes on with the same draws and the same frames in its latency buffer.
    for x in (1e-6, 2e-6, 3e-6, 4e-6):
        assert cam_c.measure(x) == pytest.approx(cam_p.measure(x), abs=X_TOL)


def test_what_the_c_does_not_model_runs_in_python(firmware, default_device, monkeypatch):
    """The reference controller, a camera feature the C does not know, another build of the
    folder, a coil driver, no oocyte: the Python loop, never a silently different model."""
    device, fws = firmware
    _, x_ref = load_unload_reference(device.x_u, device.Ts)
    plant = scenarios.make_oocyte("elastic", 0.02, device.x_u)

    def fresh():
        return Indenter(device, scenarios.make_oocyte("elastic", 0.02, device.x_u),
                        x0=x_ref[0])
    assert run_compiled(fws["virco"], fresh(), x_ref[:10], None) is not None
    assert run_compiled(ReferenceController(device), fresh(), x_ref, None) is None
    odd = Camera(Ts=device.Ts)
    odd.freeze_after = 100  # a feature the compiled camera does not have
    assert run_compiled(fws["virco"], fresh(), x_ref, odd) is None
    odd.freeze_after = None  # switched off: the compiled camera is that camera
    assert run_compiled(fws["virco"], fresh(), x_ref[:10], odd) is not None
    other = Firmware(fws["virco"].folder, library=batch.library_path(fws["virco"].folder))
    assert run_compiled(other, fresh(), x_ref, None) is None
    assert run_compiled(fws["virco"], Indenter(device, None), x_ref, None) is None
    # What the C plant and camera refuse, given as numbers.
    plant_numbers = {"m": device.m, "K_v": device.K_v, "K_m": device.K_m, "K_e": device.K_e,
                     "x_c": device.x_u, "x0": x_ref[0], "model": "elastic", "k": 0.02}
    assert batch.trial(plant_numbers) is not None
    assert batch.trial({**plant_numbers, "k": -device.K_m}) is None  # no equilibrium
    assert batch.trial({**plant_numbers, "latency": batch.MAX_LATENCY}) is None
    assert batch.trial({**plant_numbers, "model": "viscoelastic", "tau": 0.0}) is None
    assert batch.trial({**plant_numbers, "model": "plastic"}) is None
    assert plant.x_c == device.x_u
    # A coil driver with a lag: the scenario runs in Python (the coil current lags the command).
    lagging = scenarios.load_unload_test(fws["virco"], device, "elastic", 0.02, None,
                                         driver_factory=lambda: CoilDriver(tau=2e-4), **SHORT)
    assert np.max(np.abs(lagging.trace["i_coil"] - lagging.trace["i"])) > 1e-4


def test_the_monte_carlo_camera_stream_is_normal_and_drives_the_same_noise(firmware):
    """The sweep's camera (xoshiro256**, ziggurat) against numpy's own normal stream: its
    readings minus the truth are N(0, noise_rms^2) (Kolmogorov-Smirnov, 5700 samples), and the
    coil-current noise it causes in the paper's test, averaged over 24 seeds of each stream,
    matches the numpy stream's within 2 % (one seed's RMS scatters by 1.2 %, the mean of 24 by
    0.25 %; measured 0.5 %)."""
    from scipy import stats

    device, fws = firmware
    x_ref = monte_carlo.reference(device)
    lib = batch.BatchLibrary(batch.library_path(fws["virco"].folder))
    row = np.zeros(1, batch.TRIAL_DTYPE)
    for key in ("m", "K_v", "K_m", "K_e", "x_u"):
        row[key] = getattr(device, key)
    row["x_c"], row["x0"], row["k"] = device.x_u, x_ref[0], 0.02
    ideal = lib.scenario(row, x_ref, device.Ts)["i"]
    row["noise_rms"] = 0.05e-6
    own, numpy_stream = [], []
    for seed in range(24):
        row["seed"] = seed
        run = lib.scenario(row, x_ref, device.Ts)
        if seed == 0:
            z = (run["x_meas"] - run["x_true"]) / 0.05e-6
            assert stats.kstest(z, "norm").pvalue > 1e-3
        own.append(np.sqrt(np.mean((run["i"] - ideal) ** 2)))
        draws = np.random.default_rng(seed).standard_normal(x_ref.size)
        run = lib.scenario(row, x_ref, device.Ts, noise=draws)
        numpy_stream.append(np.sqrt(np.mean((run["i"] - ideal) ** 2)))
    assert np.mean(own) == pytest.approx(np.mean(numpy_stream), rel=0.02)
