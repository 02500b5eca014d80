"""The paper's experiments as scenarios, from the command line and from Python.

Each scenario runs as a user runs it (``python -m virco simulate --scenario ...``, a subprocess)
and from :data:`virco.harness.experiments.scenarios.SCENARIOS`, with numbers checked against
something
independent: the plant's poles from numpy, the plant's true force and stiffness, the oocyte's
imposed motion. Runs are kept short (elastic plants, or short ramps on the others).
"""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from virco.harness.world.camera import Camera
from virco.harness.experiments.scenarios import SCENARIOS, load_unload, load_unload_test

RMS_BOUND = 0.5e-6  # m: the tracking bound for VIRCO


def simulate(*args):
    return subprocess.run([sys.executable, "-m", "virco", "simulate", *map(str, args)],
                          capture_output=True, text=True)


@pytest.fixture(scope="module")
def firmware(make_firmware):
    device, virco = make_firmware()
    _, pid = make_firmware(controller="pid")
    return device, virco, pid


def _figure(stdout: str, name: str) -> float:
    """A figure printed by ScenarioResult.format: '  name   value unit'."""
    for line in stdout.splitlines():
        words = line.split()
        if words and words[0] == name:
            return float(words[1])
    raise AssertionError(f"{name} not in\n{stdout}")


def test_registry_names_the_five_experiments():
    assert list(SCENARIOS) == ["free-response", "load-unload", "force-indentation",
                               "contact-loss", "stiffness-sweep", "camera-faults"]


@pytest.mark.slow
def test_load_unload_cli_and_python(firmware, tmp_path):
    """CLI: one row per stiffness, PID and VIRCO in the same harness, the CSV holding every
    sample. Python: the general load_unload_test reproduces the original load_unload figure for
    figure (same plant, camera and protocol)."""
    device, virco, pid = firmware
    out = tmp_path / "lu.csv"
    r = simulate("--firmware", virco.folder, "--stiffness", "0.02", "--noise", "0",
                 "--csv", out)
    assert r.returncode == 0, r.stderr
    row = r.stdout.splitlines()[2].split()
    assert float(row[0]) == 0.02 and float(row[1]) < RMS_BOUND * 1e6 and row[-1] == "no"
    assert float(row[6]) == 0.0 and float(row[7]) == 0.0  # preload, residual indentation
    with open(out, newline="") as fh:
        rows = list(csv.DictReader(fh))
    n = round(2 * 0.3 / device.Ts + 2 * 2.4 / device.Ts + 0.3 / device.Ts) + 1
    assert len(rows) == n and float(rows[-1]["x_ref"]) == pytest.approx(-2e-6)
    r = simulate("--firmware", pid.folder, "--stiffness", "0.05", "--noise", "0")
    assert r.returncode == 0 and "PID" not in r.stdout.splitlines()[0]  # same table format
    assert float(r.stdout.splitlines()[2].split()[1]) > RMS_BOUND * 1e6
    # load_unload runs the Python closed loop, load_unload_test the compiled one: both exact.
    old = load_unload(virco, device, 0.02, camera=Camera(seed=4)).figures
    new = load_unload_test(virco, device, "elastic", 0.02, Camera(seed=4)).figures
    assert all(new[k] == pytest.approx(v, rel=1e-9, abs=1e-18) for k, v in old.items())


@pytest.mark.slow
def test_free_response_interval_means_what_it_says(default_device):
    """Over 40 camera seeds (0.05 µm noise) the 95 % interval of the divergence rate covers the
    plant's pole in 36 to 40 runs, its half-width is the seed-to-seed spread's 1.96 sigma
    within 30 %, and the fit is unbiased; the linear recursion fit is biased high by
    0.2-0.35 % (camera noise in its regressors) and its white-residual standard error would
    overstate the spread several times over."""
    from virco.harness.reference import ReferenceController

    rates, half, recursion = [], [], []
    for seed in range(40):
        f = SCENARIOS["free-response"](ReferenceController(default_device), default_device,
                                       Camera(noise_rms=0.05e-6, seed=seed)).figures
        rates.append(f["divergence_rate"])
        half.append(f["divergence_rate_ci95"])
        recursion.append(f["divergence_rate_recursion"])
    pole = f["plant_pole"]
    rates, half = np.array(rates), np.array(half)
    assert 36 <= np.count_nonzero(np.abs(rates - pole) <= half) <= 40
    assert np.mean(half) == pytest.approx(1.96 * np.std(rates, ddof=1), rel=0.3)
    assert abs(np.mean(rates) / pole - 1.0) < 1e-4
    assert 0.002 < np.mean(recursion) / pole - 1.0 < 0.0035


@pytest.mark.slow
def test_free_response_cli_and_python(firmware, tmp_path):
    """Fig. 2. With the instrument's camera (0.05 µm noise) the fitted divergence rate is the
    plant pole of eq. (4), 7.396 1/s from numpy's roots of m s^2 + K_v s + K_m, within 1 %
    (its 95 % interval is about ±0.0008 1/s: test_free_response_interval_means_what_it_says).
    With an ideal camera the free response is exact and the fit returns both poles, and with the
    weighed mass K_m and K_v, to 1e-6."""
    device, virco, _ = firmware
    plot = tmp_path / "free.png"
    r = simulate("--firmware", virco.folder, "--scenario", "free-response", "--plot", plot)
    assert r.returncode == 0, r.stderr
    pole = float(np.max(np.roots([device.m, device.K_v, device.K_m]).real))
    assert pole == pytest.approx(7.396, abs=5e-4)
    assert _figure(r.stdout, "divergence_rate") == pytest.approx(pole, rel=0.01)
    assert plot.stat().st_size > 10_000
    f = SCENARIOS["free-response"](virco, device).figures
    assert f["divergence_rate"] == pytest.approx(pole, rel=1e-6)
    assert f["K_m_fit"] == pytest.approx(device.K_m, rel=1e-6)
    assert f["K_v_fit"] == pytest.approx(device.K_v, rel=1e-6)
    # Ideal camera, started at rest: the only error is the observer learning the spring's pull
    # at 5 µm from x_u (measured 0.045 µm RMS).
    assert f["rms_error"] < 0.1e-6 and not f["lost"]
    # It ran to the edge: 5 µm to 500 µm at ~7.4 1/s takes ln(100)/7.4 = 0.62 s (plus the
    # stable mode's start), well under the 2 s limit.
    assert 0.6 < f["time_to_edge"] < 0.8


@pytest.mark.slow
def test_force_indentation_cli_and_python(firmware):
    """Fig. 6. CLI (elastic, the instrument's camera): the linear fit of the loading branch is
    the plant's K_Oo within 5 %. Python (viscoelastic, ideal camera, a faster ramp): the loop
    the estimate draws dissipates energy like the plant's (within 10 %; the estimate's lag at
    the contact transitions is the difference), while the elastic oocyte's loop is empty (its
    area below 3 % of the work of loading, ½ K_Oo d² = 1 pJ)."""
    device, virco, _ = firmware
    r = simulate("--firmware", virco.folder, "--scenario", "force-indentation",
                 "--model", "elastic", "--stiffness", "0.02")
    assert r.returncode == 0, r.stderr
    assert _figure(r.stdout, "stiffness_linear") == pytest.approx(0.02, rel=0.05)
    assert _figure(r.stdout, "force_error_rms") < 4.5  # nN, see tests/test_stiffness.py
    f = SCENARIOS["force-indentation"](virco, device, model="viscoelastic",
                                       ramp_time=0.5).figures
    assert f["hysteresis_true"] > 0.1e-12
    assert f["hysteresis"] == pytest.approx(f["hysteresis_true"], rel=0.1)
    e = SCENARIOS["force-indentation"](virco, device, model="elastic").figures
    assert abs(e["hysteresis_true"]) < 0.03 * 0.5 * 0.02 * (10e-6) ** 2


@pytest.mark.slow
def test_contact_loss_cli_and_python(firmware):
    """The oocyte withdrawn by 15 µm for 1 s at a held depth of 5 µm, then brought back.
    VIRCO: contact really lost (over 1000 samples out of contact) and regained, the unsupported
    indenter held within 5 µm (measured 2.6 µm, the jump when 100 nN vanish in 20 ms) and
    back on the reference within 1.5 µm after the return. The PID: the free indenter
    oscillates, striking the withdrawn oocyte (measured 20 µm peak, 12 µm RMS while away)."""
    device, virco, pid = firmware
    r = simulate("--firmware", virco.folder, "--scenario", "contact-loss")
    assert r.returncode == 0, r.stderr
    assert "regained                     yes" in r.stdout
    res = SCENARIOS["contact-loss"](virco, device, camera=Camera(seed=0))
    f, tr = res.figures, res.trace
    assert np.max(tr["x_c"]) == pytest.approx(device.x_u + 15e-6, abs=1e-12)
    assert f["samples_out_of_contact"] > 1000 and f["regained"] and not f["lost"]
    assert f["away_max_error"] < 5e-6 and f["regain_max_error"] < 1.5e-6
    p = SCENARIOS["contact-loss"](pid, device, camera=Camera(seed=0)).figures
    assert p["away_rms_error"] > 5e-6 > f["away_rms_error"]


@pytest.mark.slow
def test_stiffness_sweep_cli_and_python(firmware):
    """CLI: the table for both controllers, one row per (model, K_Oo). Python: the three
    oocyte models at the two ends of the range (ideal camera; a 3 µm test at the paper's
    5 µm/s, to keep it short): VIRCO within 0.5 µm RMS everywhere (measured <= 0.1 µm),
    never a preload or a residual indentation."""
    device, virco, _ = firmware
    r = simulate("--scenario", "stiffness-sweep", "--controller", "both", "--model", "elastic",
                 "--stiffness", "0.01", "--stiffness", "0.04", "--noise", "0")
    assert r.returncode == 0, r.stderr
    blocks = r.stdout.strip().split("\n\n")
    assert len(blocks) == 2 and "VIRCO" in blocks[0] and "PID" in blocks[1]
    for block in blocks:
        rows = [line.split() for line in block.splitlines()[2:]]
        assert [(row[0], float(row[1])) for row in rows] == [("elastic", 0.01),
                                                               ("elastic", 0.04)]
    virco_rms = [float(line.split()[2]) for line in blocks[0].splitlines()[2:]]
    pid_rms = [float(line.split()[2]) for line in blocks[1].splitlines()[2:]]
    assert max(virco_rms) < 0.5 and min(pid_rms) > max(virco_rms)
    res = SCENARIOS["stiffness-sweep"](virco, device, stiffnesses=(0.006, 0.05), depth=3e-6,
                                       ramp_time=0.6, approach=1e-6, hold=0.15)
    assert len(res.rows) == 6
    assert {(row["model"], row["K_Oo"]) for row in res.rows} == {
        (m, k) for m in ("elastic", "hertz", "viscoelastic") for k in (0.006, 0.05)}
    assert res.figures["rms_error"] <= RMS_BOUND and not res.figures["lost"]
    assert res.figures["preload"] == 0.0 and res.figures["residual_indentation"] == 0.0


@pytest.mark.slow
def test_force_indentation_reports_both_force_estimates(firmware, tmp_path):
    """force-indentation (elastic, 0.02 N/m, the instrument's 0.05 µm camera noise) reports the
    ES-LKF beside the GeLESO estimate: within 1 nN RMS and half the GeLESO's error (measured
    0.6 against 3.6 nN), and its raw force fits the plant's stiffness within 1 %. The
    firmware's own ES-LKF along the run is the reference's on the same plant and camera, to
    1e-18 N (the controllers agree to rounding), and so is the reference ES-LKF the scenarios
    replay over a run whose controller has none (eslkf_force)."""
    from virco.harness.experiments.scenarios import eslkf_force
    from virco.harness.reference import ReferenceController

    device, virco, _ = firmware
    plot = tmp_path / "fig6.png"
    r = simulate("--firmware", virco.folder, "--scenario", "force-indentation",
                 "--model", "elastic", "--stiffness", "0.02", "--plot", plot)
    assert r.returncode == 0, r.stderr
    assert plot.stat().st_size > 10_000
    es, gel = _figure(r.stdout, "eslkf_error_rms"), _figure(r.stdout, "force_error_rms")
    assert es < 1.0 and es < 0.5 * gel, (es, gel)
    assert _figure(r.stdout, "stiffness_linear_eslkf") == pytest.approx(0.02, rel=0.01)
    runs = [SCENARIOS["force-indentation"](c, device, model="elastic", camera=Camera(seed=2))
            for c in (virco, ReferenceController(device, limit=False))]
    diff = np.max(np.abs(runs[0].trace["force_eslkf"] - runs[1].trace["force_eslkf"]))
    assert diff < 1e-18  # measured 4e-21 N
    replay = eslkf_force({k: v for k, v in runs[0].trace.items() if k != "force_eslkf"}, device)
    assert np.max(np.abs(replay - runs[0].trace["force_eslkf"])) < 1e-18
    assert runs[0].figures["eslkf_error_rms"] < 0.5 * runs[0].figures["force_error_rms"]


@pytest.mark.slow
def test_stiffness_sweep_reports_both_force_estimates(firmware, tmp_path):
    """The sweep's table has a column per force estimate; with camera noise the ES-LKF's RMS
    error is below half the GeLESO's on every row; the figure draws both."""
    device, virco, _ = firmware
    plot = tmp_path / "sweep.png"
    r = simulate("--firmware", virco.folder, "--scenario", "stiffness-sweep", "--model",
                 "elastic", "--stiffness", "0.006", "--stiffness", "0.05", "--hold", "0.1",
                 "--plot", plot)
    assert r.returncode == 0, r.stderr
    assert plot.stat().st_size > 10_000
    head, *rows = r.stdout.splitlines()[1:]
    assert "F RMS [nN]" in head and "ES-LKF [nN]" in head
    for row in rows:
        gel, es = (float(v) for v in row.split()[-3:-1])
        assert 0 < es < 0.5 * gel, row
