"""The camera-fault envelope's engine against the Python closed loop, and its figures.

``harness/runners/c/virco_batch.c`` injects a trial's camera fault itself (a freeze, a dropout,
an offset after it, a host that re-initialises a latched controller) and computes the envelope's
figures sample by sample. Checked here against what is independent of it:

* trajectories and status words: the Python closed loop
  (``harness/experiments/closed_loop.py`` on ``harness/world/plant.py``) with the faults of
  ``harness/world/camera.py``'s Camera, the offset and the host's ``virco_init`` added around
  them here, on the same camera draws: positions within 1e-12 m, statuses and readings equal;
* figures: recomputed here in numpy from the Python loop's trace, from their definitions
  (``harness/runners/batch.py``, RESULT_DTYPE);
* the batch (pairs of trials in code specialised per model) against one trial run alone;
* ``virco simulate --scenario camera-envelope`` on the checked-in firmware.

The safety bounds themselves are not asserted here: the matrix measures them.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from virco.codegen.golden import GOLDEN
from virco.harness.experiments import envelope
from virco.harness.experiments.closed_loop import load_unload_reference, run_closed_loop
from virco.harness.experiments.scenarios import make_oocyte
from virco.harness.runners import batch
from virco.harness.runners.firmware import Firmware
from virco.harness.world.elementary import Gaussian
from virco.harness.world.camera import Camera
from virco.harness.world.plant import Indenter

FAULT, LIMITED, FROZEN = 0x08, 0x40, 0x10
X_TOL = 1e-12  # m
DOUBLE = next(g.path for g in GOLDEN if g.config.controller == "virco"
              and g.config.real == "double")


@pytest.fixture(scope="module")
def lib():
    return batch.BatchLibrary(batch.library_path(DOUBLE))


class BumpedCamera(Camera):
    """A Camera whose readings from frame ``end`` on are offset by ``offset`` [m]."""

    def __init__(self, *args, offset: float = 0.0, end: int = 0, **kwargs):
        self.offset, self.end = offset, end
        super().__init__(*args, **kwargs)

    def measure(self, x_true: float) -> float:
        k = self._k
        reading = super().measure(x_true)
        return reading + self.offset if self.offset and k >= self.end else reading


class Host:
    """The firmware behind a host that calls ``init`` with the reading at the first sample from
    ``end`` on whose previous status had FAULT (once); ``reinit`` is that sample (-1: none)."""

    def __init__(self, fw: Firmware, end: int, enabled: bool):
        self.fw, self.end, self.enabled = fw, end, enabled
        self.k, self.previous, self.reinit = 0, 0, -1

    def init(self, x_meas):
        self.fw.init(x_meas)

    def step(self, x_meas, x_ref):
        if (self.enabled and self.reinit < 0 and self.k >= self.end
                and self.previous & FAULT):
            self.fw.init(x_meas)
            self.reinit = self.k
        i = self.fw.step(x_meas, x_ref)
        self.previous = self.fw.status()
        self.k += 1
        return i

    def __getattr__(self, name):  # the accessors
        return getattr(self.fw, name)


#: Cells: (kind, start [samples], length [samples], model, K_Oo, noise [m], offset [m],
#: reinit, samples run). The latched freeze runs until the retracting indenter is 30 µm out:
#: from there the unstable spring doubles the plants' integration differences every 94 ms.
CELLS = [
    ("freeze", 1300, 100, "elastic", 0.02, 20e-9, 0.0, False, 2000),
    ("dropout", 100, 250, "viscoelastic", 0.006, 50e-9, -5e-6, True, 1000),
    ("freeze", 2900, 300, "hertz", 0.02, 0.0, 0.0, False, 3400),
    ("freeze", 4000, 50, "hertz", 0.05, 5e-9, 5e-6, True, 4800),
]


def trial_row(device, kind, k0, length, model, K, noise, offset, reinit, x0, seed=3):
    oo = make_oocyte(model, K, device.x_u)
    plant = {k: getattr(device, k) for k in ("m", "K_v", "K_m", "K_e", "x_u")}
    plant.update(model=model, x_c=device.x_u, x0=x0, latency=envelope.LATENCY,
                 quantum=envelope.PIXEL, noise_rms=noise, seed=seed, fault_kind=kind,
                 fault_start=k0, fault_length=length, fault_offset=offset,
                 reinit_after_latch=int(reinit))
    if model == "elastic":
        plant["k"] = oo.K_Oo
    elif model == "hertz":
        plant["k"] = oo.k_H
    else:
        plant.update(k=oo.k_inf, k1=oo.k_1, tau=oo.tau)
    return batch.trial(plant)


def python_loop(device, kind, k0, length, model, K, noise, offset, reinit, x_ref, seed=3):
    """The Python closed loop of a cell; its trace and the host's re-initialisation."""
    Ts = device.Ts
    cam = BumpedCamera(Ts=Ts, pixel=envelope.PIXEL, noise_rms=noise, quantum="pixel",
                       latency=envelope.LATENCY, seed=seed,
                       faults=[(kind, (k0 - 0.5) * Ts, length * Ts)],
                       offset=offset, end=k0 + length)
    host = Host(Firmware(DOUBLE), k0 + length, reinit)
    plant = Indenter(device, make_oocyte(model, K, device.x_u), x0=x_ref[0])
    return run_closed_loop(host, plant, x_ref, camera=cam, Ts=Ts), host.reinit


def reference(device, n: int) -> np.ndarray:
    _, x_ref = load_unload_reference(device.x_u, device.Ts)
    return np.r_[x_ref, np.full(max(0, n - x_ref.size), x_ref[-1])][:n]


def figures(tr: dict, k0: int, length: int, kind_none: bool, reinit: int, Ts: float) -> dict:
    """The envelope's figures of a trace, from their definitions."""
    x, st = tr["x_true"], tr["status"].astype(np.int64)
    n = x.size
    k = np.arange(n)
    after = k >= k0
    flagged = np.flatnonzero(after & (st & (FROZEN | FAULT) != 0))
    latches = np.flatnonzero(st & FAULT)
    latch = int(latches[0]) if latches.size else -1
    forward = 0.0
    if latch >= 0:
        stop = reinit if reinit >= 0 else n - 1
        seg = x[latch + 1:stop + 1] - x[latch]
        forward = max(0.0, float(seg.max())) if seg.size else 0.0
    grace = round(batch.GRACE_TIME / Ts)
    inside = np.zeros(n, bool) if kind_none else (k >= k0) & (k <= k0 + length + grace)
    limited = (st & LIMITED) != 0
    finite = all(np.all(np.isfinite(tr[key])) for key in
                 ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf"))
    return {
        "past_reference": float(np.max((x - tr["x_ref"])[after])),
        "peak_force": float(np.max(-tr["force_true"][after])),
        "forward_after_latch": forward,
        "detection": int(flagged[0] - k0) if flagged.size else -1,
        "latched": latch,
        "reinit": reinit,
        "false_alarms": int(np.bitwise_or.reduce(st[~inside])) if (~inside).any() else 0,
        "limited_switches": int(np.count_nonzero(limited & ~np.r_[False, limited[:-1]])),
        "accessors_finite": int(finite),
        "status_or": int(np.bitwise_or.reduce(st)),
        "bit_samples": [int(np.count_nonzero(st >> b & 1)) for b in range(8)],
    }


def assert_figures(c, py: dict, tol: float) -> None:
    for key, value in py.items():
        if key == "bit_samples":
            assert list(c[key]) == value, key
        elif isinstance(value, float):
            assert abs(float(c[key]) - value) <= tol, (key, float(c[key]), value)
        else:
            assert int(c[key]) == value, (key, int(c[key]), value)


@pytest.mark.slow
@pytest.mark.parametrize("cell", CELLS, ids=lambda c: f"{c[0]}-{c[1]}-{c[3]}")
def test_fault_injection_runs_as_the_python_closed_loop(lib, default_device, cell):
    """The C run of a cell and the Python closed loop with the Camera's fault: the same
    readings (NaN where dropped), status words and, within 1e-12 m, positions; the C's figures
    are those of the Python trace."""
    kind, k0, length, model, K, noise, offset, reinit, n = cell
    dev = default_device
    x_ref = reference(dev, n)
    py, reinit_k = python_loop(dev, kind, k0, length, model, K, noise, offset, reinit, x_ref)
    row = trial_row(dev, kind, k0, length, model, K, noise, offset, reinit, x_ref[0])
    draws = Gaussian(3).draws(n) if noise > 0 else None  # the Python camera's stream
    # RK4 substeps of 1/32 sample: the bumped camera throws the indenter out of a Hertz contact
    # and back at 0.15 m/s, where the scenarios' 2 substeps leave 1e-12 m to DOP853, which the
    # unstable spring then grows to 1e-10 m (8: 6e-12 m; 32: 1e-13 m)
    c = lib.scenario(row, x_ref, dev.Ts, noise=draws, substeps=32)
    assert c["figures"]["envelope"] == 1
    np.testing.assert_array_equal(c["status"], py["status"])
    # Relative beyond X_TOL: a latched indenter runs out on the unstable spring, which grows
    # the integrators' difference with the distance (1.4e-12 m at 5.5 mm out, 2.5e-10 of it).
    np.testing.assert_allclose(c["x_true"], py["x_true"], rtol=1e-9, atol=X_TOL)
    np.testing.assert_allclose(c["x_meas"], py["x_meas"], rtol=1e-9, atol=X_TOL)  # NaN alike
    assert np.isnan(c["x_meas"]).any() == (kind == "dropout")
    np.testing.assert_allclose(c["i"], py["i"], rtol=0, atol=1e-8)
    # The fault as the Camera delivers it: the reading before it repeated, or none.
    held = c["x_meas"][k0:k0 + length]
    if kind == "freeze":
        assert np.all(held == c["x_meas"][k0 - 1])
    else:
        assert np.all(np.isnan(held))
    assert (reinit_k >= 0) == (reinit and bool(np.any(py["status"] & FAULT)))
    assert_figures(c["figures"], figures(py, k0, length, False, reinit_k, dev.Ts),
                   tol=X_TOL)


def test_figures_are_those_of_the_recorded_trace(lib, default_device):
    """Every figure of an envelope run equals the one recomputed from its own recording: a
    latched freeze with the host's init and a bump, and a run without a fault (every status
    bit a false alarm)."""
    dev = default_device
    n = 1200
    x_ref = reference(dev, n)
    for kind, k0, length, offset, reinit in (("freeze", 200, 400, 5e-6, True),
                                              ("none", 0, 0, 0.0, False)):
        row = trial_row(dev, kind, k0, length, "hertz", 0.05, 20e-9, offset, reinit, x_ref[0])
        rec = lib.scenario(row, x_ref, dev.Ts, envelope=True)
        f = rec["figures"]
        assert f["envelope"] == 1
        py = figures(rec, k0, length, kind == "none", int(f["reinit"]), dev.Ts)
        assert_figures(f, py, tol=0.0)
        if kind == "freeze":
            assert f["latched"] > 0 and f["reinit"] > k0 + length - 1
            # the host's init came at the first sample after the fault with FAULT just before
            assert rec["status"][f["reinit"] - 1] & FAULT


def test_the_batch_is_each_trial_alone_and_zero_fields_mean_no_fault(lib, default_device):
    """The batch (pairs, specialised loops) gives each trial the figures of the trial run alone,
    byte for byte; a trial without a fault field runs as before, the envelope's figures only on
    request; one with a fault has them either way."""
    dev = default_device
    n = 900
    x_ref = reference(dev, n)
    rows = [trial_row(dev, kind, 300, 250, model, 0.02, 20e-9, off, re, x_ref[0], seed=s)
            for s, (kind, model, off, re) in enumerate([
                ("freeze", "elastic", 0.0, False), ("dropout", "elastic", 5e-6, True),
                ("freeze", "hertz", -5e-6, True), ("dropout", "hertz", 0.0, False),
                ("freeze", "viscoelastic", 0.0, True), ("none", "viscoelastic", 0.0, False),
                ("none", "elastic", 0.0, False)])]
    table = np.concatenate(rows)
    together = lib.run(table, x_ref, dev.Ts, batch.SWEEP_SUBSTEPS, envelope=True)
    alone = np.concatenate([lib.scenario(r, x_ref, dev.Ts, substeps=batch.SWEEP_SUBSTEPS,
                                         envelope=True)["figures"][None] for r in rows])
    assert together.tobytes() == alone.tobytes()
    plain = lib.run(table, x_ref, dev.Ts, batch.SWEEP_SUBSTEPS)
    faulty = table["fault_kind"] != 0
    assert np.array_equal(plain["envelope"], faulty.astype(np.int64))
    assert plain[faulty].tobytes() == together[faulty].tobytes()
    old = [name for name in batch.RESULT_DTYPE.names[:7]]
    for name in old:  # the figures of before, with or without the envelope's
        assert np.array_equal(plain[name], together[name], equal_nan=True), name
    assert not np.any(plain["past_reference"][~faulty])
    # by parallel processes, in any chunks: the same
    par = batch.run_parallel(DOUBLE, table, x_ref, dev.Ts, jobs=2, chunk=3, envelope=True)
    assert par.tobytes() == together.tobytes()


def test_the_matrix_names_its_worst_cells(default_device):
    """A small matrix: its cells as the grid lists them, runs long enough after each fault, and
    per kind x duration x phase the worst cell of each figure, named, over its cells."""
    dev = default_device
    grid = envelope.Grid(kinds=("freeze", "dropout"), durations=(0.05, 3.0),
                         phases=("loading", "unloading"), models=("elastic", "hertz"),
                         stiffnesses=(0.02,), noises=(0.0, 20e-9))
    rows, trials, samples = envelope.envelope_trials(dev, grid)
    assert len(rows) == grid.size == 32
    _, x_ref = load_unload_reference(dev.x_u, dev.Ts)
    end = trials["fault_start"] + trials["fault_length"]
    assert np.all(samples == np.maximum(x_ref.size, end + 500))
    assert samples.max() > x_ref.size  # a 3 s fault from the unloading runs past the test
    res = envelope.envelope_matrix(DOUBLE, dev, grid, false_alarms=False, jobs=1)
    assert len(res.worst) == 8 and not res.false_alarms
    for w in res.worst:
        cells = [r for r in res.rows if (r["kind"], r["duration"], r["phase"])
                 == (w["kind"], w["duration"], w["phase"])]
        assert len(cells) == w["cells"] == 4
        for key in ("past_reference", "peak_force", "forward_after_latch"):
            best = max(cells, key=lambda r: r[key])
            assert w[key] == best[key]
            assert w[f"{key}_cell"]["name"] == envelope.cell_name(best)
        assert w["latched"] == sum(r["latched"] for r in cells)
        assert w["force_ratio"] == pytest.approx(w["peak_force"] / dev.F_max)
    # the 3 s dropout latches everywhere (beyond max_dropout), flagged at max_dropout
    long = res.worst_of("dropout", 3.0, "loading")
    assert long["latched"] == 4 and long["detected"] == 4
    assert long["detection"] == pytest.approx(dev.max_dropout, abs=2 * dev.Ts)


def test_false_alarm_references(default_device):
    """The long references: 60 s at 10 µm depth; a 0.1 Hz sine between the surface and 10 µm."""
    dev = default_device
    refs = envelope.false_alarm_references(dev, duration=60.0)
    hold, sine = refs["hold-60s"], refs["sine-0.1Hz"]
    depth = hold - dev.x_u
    assert np.count_nonzero(np.isclose(depth, 10e-6, rtol=0, atol=1e-15)) >= 60_000
    assert hold[0] == hold[-1] == dev.x_u - 2e-6
    d = sine - dev.x_u
    assert d.max() == pytest.approx(10e-6, abs=1e-12) and sine[0] == sine[-1] == hold[0]
    inside = d >= 0
    assert inside.sum() * dev.Ts == pytest.approx(60.0, abs=0.01)
    # six full periods: six maxima at 10 µm
    peaks = np.flatnonzero(np.isclose(d, 10e-6, rtol=0, atol=1e-13))
    assert len({int(p * dev.Ts // 10) for p in peaks}) == 6


@pytest.mark.slow
def test_the_camera_envelope_command(tmp_path, capsys):
    """``virco simulate --scenario camera-envelope --firmware DIR``: the whole matrix, one line
    per kind x duration x phase, the JSON of docs/results.md and the heat maps."""
    from virco.cli import main

    out, fig = tmp_path / "envelope.json", tmp_path / "envelope.png"
    code = main(["simulate", "--scenario", "camera-envelope", "--firmware", str(DOUBLE),
                 "--json", str(out), "--plot", str(fig)])
    assert code == 0
    text = capsys.readouterr().out
    lines = [line for line in text.splitlines() if line.startswith(("freeze", "dropout"))]
    assert len(lines) == len(envelope.KINDS) * len(envelope.DURATIONS) * len(envelope.PHASES)
    doc = json.loads(out.read_text())
    assert doc["scenario"] == "camera-envelope"
    assert doc["envelope"]["grid"]["cells"] == envelope.Grid().size == len(
        doc["envelope"]["cells"]["past_reference"])
    assert len(doc["envelope"]["worst"]) == len(lines)
    assert len(doc["envelope"]["false_alarms"]) == 2 * 3 * 3 * 4
    first = doc["envelope"]["worst"][0]
    assert first["kind"] == "freeze" and math.isclose(first["duration"], 1e-3)
    # the table prints the JSON's worst past-reference, in µm
    assert f"{first['past_reference'] * 1e6:.3f}" in lines[0]
    assert fig.stat().st_size > 20_000
    # every key is in docs/results.md: its own section, or simulate's (setup, ...)
    text = (Path(__file__).resolve().parents[1] / "docs" / "results.md").read_text()
    names = set()
    for head in ("## `virco simulate --scenario camera-envelope`", "## `virco simulate`"):
        section = text.split(head, 1)[1].split("\n## ", 1)[0]
        names |= set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)`", section))
    found: set = set()

    def walk(obj):
        if isinstance(obj, dict):
            for key, value in obj.items():
                found.add(key)
                if key != "device":  # the device file's keys: docs/device-file.md
                    walk(value)
        elif isinstance(obj, list):
            for value in obj:
                walk(value)
    walk(doc)
    assert found - {"virco", "command", "units"} <= names, found - names


def test_envelope_check_judges_every_cell_against_its_bounds(default_device):
    """envelope_check: one line per bound with its worst cell; passed exactly when every line
    is; a bound below the worst cell's figure fails naming that cell."""
    dev = default_device
    grid = envelope.Grid(durations=(0.05, 0.3), phases=("dwell",), models=("elastic",),
                         stiffnesses=(0.02,), noises=(20e-9,))
    loose = envelope.Bounds(past_reference=1.0, force_ratio=1e3, forward_after_latch=1.0)
    passed, lines, data = envelope.envelope_check(DOUBLE, dev, loose, grid, jobs=1)
    assert passed == all(line.startswith("ok") for line in lines)
    assert len(data["false_alarms"]) == 2 and data["passed"] == passed
    worst = max(data["cells"]["past_reference"])
    tight = envelope.Bounds(past_reference=worst * (1 - 1e-9))
    passed, lines, _ = envelope.envelope_check(DOUBLE, dev, tight, grid, jobs=1)
    line = next(x for x in lines if "past the reference" in x)
    assert not passed and line.startswith("FAIL") and f"{worst * 1e6:.3f} µm" in line
    assert "elastic, 0.02 N/m, 20 nm RMS" in line
