"""``virco tune``: the sweep, its figures, the refused marks and the plot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from virco.commands.tune import iter_sweep, parse_values, sweep, tracking_rms
from virco.design.certificate import certify
from virco.design.convergence import convergence_time, slowest_mode_time, virtual_input_step
from virco.design.noise import noise_figures
from virco.design.synthesis import make_design


def test_parse_values():
    assert parse_values("80:300:20", "--w0") == [80.0 + 20 * k for k in range(12)]
    assert parse_values("0.1:0.3:0.1", "--x") == pytest.approx([0.1, 0.2, 0.3])
    assert parse_values("100, 140,2e2", "--w0") == [100.0, 140.0, 200.0]
    for bad in ("", "a,b", "1:2", "3:1:1", "1:2:0", "nan", "1,-2"):
        with pytest.raises(ValueError, match="--w0"):
            parse_values(bad, "--w0")


@pytest.mark.slow
def test_sweep_figures_are_the_design_modules(device_ki_1e5):
    default_device = device_ki_1e5  # K_i = 1e5: w0 = 100 is refused there
    rows = sweep(default_device, [100.0, 140.0], tracking=False)
    slow, ok = rows
    assert slow.refused and not ok.refused          # w0 = 100 settles too slowly (1.65 s)
    d = make_design(default_device)
    assert ok.worst_rho == certify(d).worst_rho
    np.testing.assert_array_equal(ok.observer_poles, d.observer_poles)
    assert ok.current_noise == max(noise_figures(d, k).current for k in (0.0, 0.05))
    assert ok.tracking_rms is None and ok.K_i == 1e5
    # docs/design.md, "Observer gains": the paper's gains leave the slowest pair at -62.6 ± 39.3i.
    assert min(abs(p.real) for p in ok.observer_poles) == pytest.approx(62.6, abs=0.1)
    rows = sweep(default_device, [140.0], K_is=[1e5, 3e5], tracking=False)
    assert [r.refused for r in rows] == [False, True]


def test_convergence_time_is_the_settling_of_the_measured_step(default_device):
    d = make_design(default_device)
    t = convergence_time(d)
    Ts = d.device.Ts
    k = int(round(t / Ts))
    step = virtual_input_step(d, k + 500)
    assert np.all(np.abs(step[k:] - 1.0) <= 1e-2) and abs(step[k - 1] - 1.0) > 1e-2
    assert slowest_mode_time(d) == pytest.approx(math.log(100) / 62.6, rel=2e-3)
    # The estimate converges with zero steady-state error (a constant virtual input).
    assert step[-1] == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("w0", [140.0, 340.0, 380.0, 500.0])
def test_convergence_time_at_large_w0_is_found(default_device, w0):
    """The step moves the indenter along the target model's slow poles; at large w0 the
    estimate takes ~270 ms to settle although the observer's modes decay in 20 ms. Oracle: the
    reference's observer fed eq. (6) sampled by scipy's expm, for 5 s."""
    import scipy.linalg

    from virco.harness.reference import reference_design

    dev = default_device.with_overrides(w0=w0)
    r = reference_design(dev)
    M = np.zeros((3, 3))
    M[0, 1], M[1, 0], M[1, 1], M[1, 2] = 1.0, -r.K_m_c / r.m, -r.K_v_c / r.m, r.K_e / r.m
    E = scipy.linalg.expm(M * r.Ts)
    x, z, err = np.zeros(2), np.zeros(4), []
    for _ in range(5000):
        err.append(abs((r.K_m_c * z[0] + r.m * z[2]) / r.K_e - 1.0))   # eq. (11), I = 1 A
        z = r.Ad @ z + r.Bd[:, 1] * x[0]
        x = E[:2, :2] @ x + E[:2, 2]
    settle = (np.flatnonzero(np.array(err) > 1e-2)[-1] + 1) * r.Ts
    assert convergence_time(make_design(dev)) == pytest.approx(settle, abs=1e-12)
    assert settle < 0.5


@pytest.mark.slow
def test_tracking_rms_of_the_default_design(default_device):
    """Below the tracking bound, and the RMS of run_closed_loop's run of the same loop (the
    reference controller, the simulated indenter, an ideal camera), exactly."""
    from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
    from virco.harness.world.oocyte import ElasticOocyte
    from virco.harness.world.plant import Indenter
    from virco.harness.reference import ReferenceController

    dev = default_device
    rms = tracking_rms(dev, (0.05,))
    assert rms < 0.5e-6
    _, x_ref = load_unload_reference(dev.x_u, dev.Ts)
    out = run_closed_loop(ReferenceController(dev),
                          Indenter(dev, ElasticOocyte(0.05, dev.x_u), x0=x_ref[0]), x_ref)
    assert rms == np.sqrt(np.mean((out["x_true"] - x_ref) ** 2))


@pytest.mark.slow
def test_rows_do_not_depend_on_the_number_of_processes(default_device):
    one = list(iter_sweep(default_device, [120.0, 160.0], stiffnesses=(0.05,), jobs=1))
    two = list(iter_sweep(default_device, [120.0, 160.0], stiffnesses=(0.05,), jobs=2))
    assert [r.tracking_rms for r in one] == [r.tracking_rms for r in two]
    assert [r.worst_rho for r in one] == [r.worst_rho for r in two]


@pytest.mark.slow
def test_cli_prints_the_table_marks_refusals_and_plots(tmp_path, capsys):
    """Run in-process (virco.cli.main) to keep the test fast; test_cli runs the subprocess."""
    from virco.cli import main

    pytest.importorskip("matplotlib")
    png = tmp_path / "tune.png"
    assert main(["tune", "--w0", "100,140", "--K_i", "1e5", "--stiffness", "0.05",
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line for line in out.splitlines()
            if line.split() and line.split()[0] in ("100", "140")}
    assert rows["100"].endswith("REFUSED") and rows["140"].endswith("ok"), out
    assert "0.998292" in rows["140"] and "-231.1±129.8j" in rows["140"]
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["tune", "--w0", "1:2"]) == 2
    assert "--w0 '1:2'" in capsys.readouterr().err
