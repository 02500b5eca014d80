"""The batch Monte Carlo path (harness/runners/batch.py, harness/runners/c/virco_batch.c) and `virco
sweep`.

* The C plant is the Python plant: on the same controller, reference and ideal camera (with
  latency), the trajectories of all three oocyte models agree to 1e-12 m and the figures to 1e-9
  relative with the scenarios' two RK4 substeps per sample, 1e-8 with the sweep's one
  (elastic: both exact; Hertz and viscoelastic: RK4 with contact location against DOP853 at
  rtol 1e-10; measured 5e-15 m and 2e-10, 4e-14 m and 3e-9).
* A sweep is deterministic for a seed whatever the number of processes, and any trial replays
  alone: a batch's figures are those of each trial run alone, in any order; its controller steps
  as the folder's own build does, bit for bit; its figures are those of the recorded trajectory,
  diverging trials included.
"""

from __future__ import annotations

import io
import re
import sys

import numpy as np
import pytest

from virco.cli import main
from virco.codegen.golden import GOLDEN
from virco.harness.experiments import monte_carlo
from virco.harness.runners import batch
from virco.harness.world.camera import Camera
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.runners.firmware import Firmware
from virco.harness.world.oocyte import ElasticOocyte, HertzOocyte, ViscoelasticOocyte
from virco.harness.world.plant import Indenter

FOLDER = next(g.path for g in GOLDEN if g.config.real == "double")


def trial_row(device, model: str, latency: int, **oocyte) -> np.ndarray:
    row = np.zeros(1, batch.TRIAL_DTYPE)
    for key in ("m", "K_v", "K_m", "K_e", "x_u"):
        row[key] = getattr(device, key)
    row["x_c"] = device.x_u
    row["model"], row["latency"] = batch.MODELS.index(model), latency
    for key, value in oocyte.items():
        row[key] = value
    return row


@pytest.mark.parametrize("substeps, rel", [(batch.SUBSTEPS, 1e-9), (batch.SWEEP_SUBSTEPS, 1e-8)])
@pytest.mark.parametrize("model, oocyte, params", [
    ("elastic", lambda x_c: ElasticOocyte(0.03, x_c=x_c), {"k": 0.03}),
    ("hertz", lambda x_c: HertzOocyte(6.32, x_c=x_c), {"k": 6.32}),
    ("viscoelastic", lambda x_c: ViscoelasticOocyte(0.02, 0.02, 0.3, x_c=x_c),
     {"k": 0.02, "k1": 0.02, "tau": 0.3}),
])
def test_c_plant_follows_the_python_plant(default_device, model, oocyte, params, substeps, rel):
    dev = default_device
    # A short load/unload: in contact, out of it again (the viscoelastic surface lags behind).
    x_ref = load_unload_reference(dev.x_u, dev.Ts, ramp_time=0.5, hold=0.05)[1]
    fw = Firmware(FOLDER)
    py = run_closed_loop(fw, Indenter(dev, oocyte(dev.x_u), x0=x_ref[0]), x_ref,
                         camera=Camera(Ts=dev.Ts, noise_rms=0.0, latency=1))
    row = trial_row(dev, model, 1, x0=x_ref[0], **params)
    c = batch.BatchLibrary(batch.library_path(FOLDER)).trace(row, x_ref, dev.Ts, substeps)
    assert np.max(np.abs(c["x_true"] - py["x_true"])) < 1e-12
    assert np.any(py["in_contact"]) and not py["in_contact"][-1]
    err = py["x_true"] - x_ref
    assert c["figures"]["rms_error"] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=rel)
    assert c["figures"]["max_error"] == pytest.approx(np.max(np.abs(err)), rel=rel)


def test_trials_are_drawn_per_index_within_their_ranges(default_device):
    dev = default_device
    ten = monte_carlo.draw_trials(dev, 10, seed=3)
    assert np.array_equal(monte_carlo.draw_trials(dev, 4, seed=3, first=6), ten[6:])
    u = dev.uncertainty
    for key in ("m", "K_v", "K_m", "K_e"):
        ratio = ten[key] / getattr(dev, key)
        assert np.all((ratio >= 1 - u) & (ratio <= 1 + u)), key
    assert np.all((ten["noise_rms"] >= 0) & (ten["noise_rms"] <= 0.1e-6))
    assert set(ten["latency"]) <= set(range(int(dev.latency_max) + 1))
    assert not np.array_equal(ten, monte_carlo.draw_trials(dev, 10, seed=4))


def test_results_do_not_depend_on_the_number_of_processes(default_device):
    dev = default_device
    x_ref = monte_carlo.reference(dev)[:1500]
    trials = monte_carlo.draw_trials(dev, 24, seed=11)
    one = batch.run_parallel(FOLDER, trials, x_ref, dev.Ts, jobs=1, chunk=24)
    two = batch.run_parallel(FOLDER, trials, x_ref, dev.Ts, jobs=2, chunk=5)
    assert one.tobytes() == two.tobytes()


def test_a_batch_is_its_trials_one_at_a_time(default_device):
    """The batch runs each model's trials in pairs, in code specialised for the model; every
    trial's figures are still those of the trial run alone (the trace path), byte for byte, in
    whatever order the table comes."""
    dev = default_device
    x_ref = monte_carlo.reference(dev)[:1500]
    trials = monte_carlo.draw_trials(dev, 11, seed=2)
    assert set(trials["model"]) == {0, 1, 2}
    lib = batch.BatchLibrary(batch.library_path(FOLDER))
    together = lib.run(trials, x_ref, dev.Ts, batch.SWEEP_SUBSTEPS)
    alone = np.array([lib.trace(row, x_ref, dev.Ts, batch.SWEEP_SUBSTEPS)["figures"]
                      for row in trials], dtype=batch.RESULT_DTYPE)
    assert together.tobytes() == alone.tobytes()
    order = np.random.default_rng(0).permutation(trials.size)
    assert lib.run(trials[order], x_ref, dev.Ts, batch.SWEEP_SUBSTEPS).tobytes() == \
        together[order].tobytes()


def test_the_batch_steps_the_shipped_controller_bit_for_bit(default_device):
    """On the camera readings of a closed loop in the batch library, the folder's own build of
    the controller (Firmware: the documented cc -O2 build, nothing else linked) commands the
    same currents with the same status, bit for bit."""
    dev = default_device
    x_ref = monte_carlo.reference(dev)[:2500]
    lib = batch.BatchLibrary(batch.library_path(FOLDER))
    fw = Firmware(FOLDER)
    for model, k in (("elastic", 0.03), ("hertz", 6.32), ("viscoelastic", 0.02)):
        row = trial_row(dev, model, 1, x0=x_ref[0], k=k, k1=0.02, tau=0.3, noise_rms=0.05e-6,
                        seed=7)
        rec = lib.scenario(row, x_ref, dev.Ts)
        fw.init(rec["x_meas"][0])
        own = fw.run(rec["x_meas"], x_ref)
        assert np.array_equal(own["i"], rec["i"]), model
        assert np.array_equal(own["status"], rec["status"]), model


@pytest.mark.parametrize("model", batch.MODELS)
def test_figures_are_those_of_the_trajectory(default_device, model):
    """A trial's figures from its recorded trajectory (numpy), for a trial that tracks and for one
    that diverges (a magnetic spring of -1000 N/m, beyond what 2 A can hold): its maximum error
    is infinite and it is not finite, however the divergence shows (inf or NaN)."""
    dev = default_device
    x_ref = monte_carlo.reference(dev)[:1500]
    lib = batch.BatchLibrary(batch.library_path(FOLDER))
    row = trial_row(dev, model, 1, x0=x_ref[0], k=0.02, k1=0.02, tau=0.3, noise_rms=0.05e-6,
                    seed=3)
    for diverging, K_m in ((False, dev.K_m), (True, -1e3)):
        row["K_m"] = K_m
        rec = lib.scenario(row, x_ref, dev.Ts)
        f, e = rec["figures"], rec["x_true"] - x_ref
        assert lib.run(row, x_ref, dev.Ts, batch.SUBSTEPS).tobytes() == f.tobytes()
        if diverging:
            assert not np.all(np.isfinite(e))
            assert f["finite"] == 0 and f["max_error"] == np.inf
            assert not f["rms_error"] < np.inf  # inf or NaN
        else:
            assert f["finite"] == 1
            assert f["max_error"] == np.max(np.abs(e))
            assert f["rms_error"] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
        assert f["peak_current"] == np.max(np.abs(rec["i"]))
        assert f["saturated"] == np.count_nonzero(rec["status"] & 0x01)
        assert f["rejected"] == np.count_nonzero(rec["status"] & 0x02)
        assert f["faulted"] == np.count_nonzero(rec["status"] & 0x08)


class _Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.slow
def test_sweep_reports_and_replays_its_worst_trial(capsys, monkeypatch):
    with monkeypatch.context() as m:  # a terminal: the progress bar is drawn on stderr
        m.setattr(sys, "stderr", _Terminal())
        assert main(["sweep", "--runs", "16", "--jobs", "2", "--seed", "5"]) == 0
        assert "16/16" in sys.stderr.getvalue()
    out = capsys.readouterr()
    for label in ("rms error, all (16)", "max error, all (16)", "lost: 0 of 16", "M steps/s"):
        assert label in out.out, label
    worst = re.search(r"worst trial (\d+): max error ([\d.]+) µm", out.out)
    assert "replay it: virco sweep --seed 5 --trial " + worst.group(1) in out.out
    assert main(["sweep", "--seed", "5", "--trial", worst.group(1)]) == 0
    replay = capsys.readouterr().out
    assert f"max error {worst.group(2)} µm" in replay
    # The same seed on one process prints the same distribution.
    assert main(["sweep", "--runs", "16", "--jobs", "1", "--seed", "5"]) == 0
    again, err = capsys.readouterr()
    assert err == ""  # not a terminal: no bar
    table = [line for line in out.out.splitlines() if "error," in line]
    assert table == [line for line in again.splitlines() if "error," in line]


def test_sweep_rejects_bad_options(capsys):
    assert main(["sweep", "--runs", "0"]) == 2
    assert "--runs 0" in capsys.readouterr().err
