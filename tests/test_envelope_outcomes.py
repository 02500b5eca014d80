"""The safety envelope's outcomes on the project's plant, as requirements with their margins.

The generated firmware runs in C (harness/runners/batch.py) against the simulated indenter:
eq. (3) with RK4 sub-steps, elastic, Hertzian and viscoelastic oocytes, 0.05 µm pixels, one
frame of latency and camera noise. docs/firmware.md, "Measured envelope", gives the figures
these bounds sit beside.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import settle
from test_envelope_engine import trial_row

from virco.codegen.golden import GOLDEN
from virco.design.control_law import STATUS_FAULT, STATUS_LIMITED
from virco.harness.experiments import envelope
from virco.harness.experiments.closed_loop import load_unload_reference
from virco.harness.runners import batch

pytestmark = pytest.mark.slow

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}


@pytest.mark.parametrize("real", ["double", "float"])
def test_every_cell_of_the_camera_fault_envelope_keeps_its_bounds(default_device, real):
    """3456 cells (freeze and dropout, 1 ms to 3 s, four phases, three models, three
    stiffnesses, four camera noises) and 72 runs of 60 s without a fault: at most 2 µm past
    the reference, the force within F_max, no latch below max_dropout, no motion towards the
    oocyte after a latch, no alarm bit outside the fault's window, every accessor finite.
    Measured (double and float alike): 1.79 µm past the reference at worst (a 100 ms freeze
    on the loading ramp, viscoelastic 0.006 N/m), 0.82 µm out of contact; 0.58 F_max."""
    passed, lines, data = envelope.envelope_check(FOLDERS[real], default_device)
    judged = {line.split(":", 1)[0][5:]: line.startswith("ok") for line in lines}
    for name in ("past the reference", "peak force", "after a latch",
                 "false alarms without a fault", "finite"):
        assert judged[name], "\n".join(lines)
    rows = data["cells"]
    assert max(rows["past_reference"]) <= 2e-6
    assert max(rows["past_reference"]) >= 1.5e-6  # the measured worst, so that a change shows
    short = [lat for lat, d in zip(rows["latched"], rows["duration"])
             if d < default_device.max_dropout]
    assert not any(short)
    assert max(rows["forward_after_latch"]) == 0.0
    assert max(rows["force_ratio"]) <= 0.6
    # Known and open (docs/firmware.md, "Measured envelope"): 2 of about 2500 cells flag
    # FROZEN again while re-acquiring, more than 0.5 s after a 150-195 ms freeze on the
    # unloading ramp (Hertz, quiet camera). No more than those.
    late = [k for k, (a, lat) in enumerate(zip(rows["false_alarms"], rows["latched"]))
            if a & envelope.ALARM_BITS and not lat]
    assert len(late) <= 2, [envelope.cell_name({key: rows[key][k] for key in
                                                 ("model", "K_Oo", "noise_rms", "offset")})
                            for k in late]


def _run(lib, device, kind, t0, length, model, K, noise, offset=0.0, reinit=False,
         extend=3.0, seed=3):
    _, x_ref = load_unload_reference(device.x_u, device.Ts)
    x_ref = np.r_[x_ref, np.full(int(round(extend / device.Ts)), x_ref[-1])]
    k0 = int(round(t0 / device.Ts))
    row = trial_row(device, kind, k0, length, model, K, noise, offset, reinit, x_ref[0],
                    seed=seed)
    return lib.scenario(row, x_ref, device.Ts, substeps=8), k0


@pytest.fixture(scope="module")
def lib():
    return batch.BatchLibrary(batch.library_path(FOLDERS["double"]))


#: The moments [s] of the load/unload test at which a fault starts: out of contact, on the
#: loading ramp, in the dwell at depth, on the unloading ramp.
MOMENTS = tuple(envelope.phase_starts().values())


def test_a_camera_bumped_short_by_5_um_during_a_50_ms_freeze_keeps_the_bounds(
        lib, default_device):
    """The camera returns from a 50 ms freeze reading 5 µm short (a bumped camera; the
    oocyte is really 5 µm deeper than it reads): by what it reads the indenter is never more
    than 2 µm past the reference, and the true force stays within F_max. (Bumped the other
    way, the reading itself jumps 5 µm past the reference at the return: see
    docs/firmware.md, "Measured envelope".) Measured: 0.71 µm past by the reading, 0.76
    F_max."""
    offset = -5e-6
    worst, force = -np.inf, 0.0
    for t0 in MOMENTS:
        for model, K in (("elastic", 0.05), ("hertz", 0.006), ("viscoelastic", 0.02)):
            tr, k0 = _run(lib, default_device, "freeze", t0, 50, model, K, 20e-9, offset)
            k = np.arange(tr["x_true"].size)
            seen = tr["x_true"] + np.where(k >= k0 + 50, offset, 0.0)
            worst = max(worst, float(np.max((seen - tr["x_ref"])[k0:])))
            force = max(force, float(np.max(-tr["force_true"][k0:])))
    assert 0.5e-6 <= worst <= 2e-6, worst
    assert force <= 0.8 * default_device.F_max, force


@pytest.mark.parametrize("real", ["double", "float"])
def test_ten_minutes_latched_with_the_camera_gone_stay_finite(make_firmware, real):
    """Latched by a dropout, the camera gone for 10 minutes: every accessor and every state
    stays finite (the states are held within their bounds). When the camera returns and the
    host re-initialises, the estimates start from the reading again."""
    device, fw = make_firmware(real=real)
    settle(fw, 200, 1e-6)
    n = int(round(600.0 / device.Ts))
    out = fw.run(np.full(n, math.nan), np.full(n, 1e-6))
    assert np.all(out["status"][-1000:] & STATUS_FAULT)
    for key in ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf"):
        assert np.all(np.isfinite(out[key])), key
    assert np.all(np.isfinite(fw.state()))
    assert np.all(np.abs(out["i"]) <= device.i_max)
    fw.init(3e-6)
    assert fw.position_estimate() == pytest.approx(3e-6, abs=1e-12)
    assert fw.force_eslkf() == 0.0 and fw.status() == 0


F_MAX = 3e-7


def catchable(device, d: float, v: float, share: float = 0.8) -> bool:
    """Whether eq. (3) with ``share`` of +i_max stops an indenter at ``d = x - x_u`` [m] moving
    at ``v`` [m/s] (both away from the oocyte, negative) before it leaves the field of view:
    the physics of the plant alone, integrated by scipy, with a fifth of the current to
    spare for the controller."""
    from scipy.integrate import solve_ivp

    def f(_, s):
        return [s[1], (device.K_e * share * device.i_max - device.K_v * s[1]
                       - device.K_m * s[0]) / device.m]

    def stopped(_, s):
        return s[1]

    stopped.terminal, stopped.direction = True, 1
    lo = device.x_min - device.x_u
    sol = solve_ivp(f, (0.0, 5.0), [d, v], events=stopped, rtol=1e-9, atol=1e-12,
                    max_step=1e-3)
    return bool(sol.t_events[0].size) and float(sol.y_events[0][0][0]) > lo


def test_a_host_that_re_initialises_after_a_latch_is_never_1_um_past_the_reference(
        lib, default_device):
    """A dropout that latches the fault (210 to 600 ms), in every phase, four oocytes, 20 and
    50 nm of camera noise; the host calls virco_init at the first returned frame, wherever the
    safe state has run the indenter to (3 to 800 µm away from the oocyte, up to 6 mm/s). From
    the init on the indenter is never more than 1 µm past the reference. Wherever eq. (3)
    with 0.8 i_max can stop it inside the field of view (:func:`catchable`), it is caught and
    back within 0.5 µm of the reference, for good, within d/reacquire_speed + 1.2 s of the
    init, d its farthest distance after it (docs/firmware.md, "Re-acquisition"); elsewhere the
    fault latches again and the indenter only moves away. Measured: at most 0.44 µm past in
    any cell; 192 of the 224 cells catchable, every one caught, the farthest 372 µm out."""
    dev = default_device
    worst_past, cases, caught, far_caught = -np.inf, 0, 0, 0.0
    for length in (210, 250, 300, 400, 500, 550, 600):
        for t0 in MOMENTS:
            for model, K in (("elastic", 0.05), ("hertz", 0.006), ("viscoelastic", 0.02),
                             ("viscoelastic", 0.006)):
                for noise in (20e-9, 50e-9):
                    tr, k0 = _run(lib, dev, "dropout", t0, length, model, K, noise,
                                  reinit=True, extend=8.0)
                    kr = int(tr["figures"]["reinit"])
                    assert kr >= k0 + length, (length, t0, model)
                    err = tr["x_true"][kr:] - tr["x_ref"][kr:]
                    worst_past = max(worst_past, float(err.max()))
                    cases += 1
                    d = float(tr["x_true"][kr] - dev.x_u)
                    v = float(tr["x_true"][kr] - tr["x_true"][kr - 1]) / dev.Ts
                    refault = bool(np.any(tr["status"][kr:] & STATUS_FAULT))
                    if not catchable(dev, d, v):
                        continue
                    assert not refault, (length, t0, model, d, v)
                    far = np.flatnonzero(np.abs(err) > 0.5e-6)
                    back = (far[-1] + 1) * dev.Ts if far.size else 0.0
                    assert back <= -float(err.min()) / dev.reacquire_speed + 1.2, \
                        (length, t0, model, back)
                    assert far.size == 0 or far[-1] < err.size - 1000
                    caught += 1
                    far_caught = max(far_caught, -d)
    assert worst_past <= 1e-6, worst_past
    assert worst_past >= 0.2e-6  # the measured worst, so that a change shows
    assert cases == 7 * 4 * 4 * 2
    # Most cells are catchable, the farthest more than 400 µm out.
    assert caught >= 190 and far_caught >= 350e-6, (caught, far_caught)


@pytest.fixture(scope="module")
def limited_lib(make_firmware):
    device, fw = make_firmware(F_max=F_MAX)
    return device, batch.BatchLibrary(batch.library_path(fw.folder))


@pytest.mark.parametrize("model", ["elastic", "hertz", "viscoelastic"])
def test_the_force_limit_switches_on_at_most_twice_per_approach(limited_lib, model):
    """F_max = 0.3 µN, the load/unload test 15 µm deep into 0.02 and 0.05 N/m oocytes, camera
    noise 0 to 50 nm: LIMITED switches on at most twice per approach to the limit (its
    hysteresis, docs/firmware.md) and the true force peaks within 1.05 F_max (its brake).
    Measured: one switch per run (the viscoelastic 0.02 N/m oocyte relaxes below the limit:
    none); peak 1.0396 F_max (Hertz, 0.05 N/m), 1.0316 elastic, 1.0098 viscoelastic; without
    the brake (limit_brake = 0) 1.062, 1.053 and 1.027."""
    device, lib = limited_lib
    _, x_ref = load_unload_reference(device.x_u, device.Ts, depth=15e-6, ramp_time=3.0,
                                     hold=1.0)
    peak, switches = 0.0, 0
    for K in (0.02, 0.05):
        for noise in (0.0, 5e-9, 20e-9, 50e-9):
            row = trial_row(device, "none", 0, 0, model, K, noise, 0.0, False, x_ref[0])
            tr = lib.scenario(row, x_ref, device.Ts, substeps=8)
            lim = (tr["status"] & STATUS_LIMITED) != 0
            switches = max(switches, int(np.count_nonzero(lim[1:] & ~lim[:-1]) + lim[0]))
            peak = max(peak, float(np.max(-tr["force_true"])) / F_MAX)
    assert switches <= 2, switches
    assert peak <= 1.05, peak
    # Near the measured peak, so that a change shows.
    assert abs(peak - {"elastic": 1.0316, "hertz": 1.0396, "viscoelastic": 1.0098}[model]) < 0.005


def test_no_false_alarms_on_an_identified_plant_the_detectors_were_not_tuned_on(tmp_path):
    """The false-alarm matrix (72 runs of 60 s: two references, three oocytes, three
    stiffnesses, four camera noises) on the plant identified from examples/' SN0042 records,
    with its own firmware: a mass, spring and coil the detectors' parameters were not chosen
    on, and another pixel phase (x_u = 12.5 µm). No alarm bit in any run. (Before the
    reference's-move rule counted the probe's steps too, 18 runs showed FROZEN: the approach
    ramp, as fast as the probe, held the law's reference still.)"""
    from virco.api import generate, identify

    examples = Path(__file__).resolve().parents[1] / "examples"
    _, device = identify(examples / "SN0042_free.csv", 8.1e-6, examples / "SN0042_steps.csv")
    generate(device, tmp_path / "fw")
    runs = envelope.false_alarm_matrix(tmp_path / "fw", device)
    assert len(runs) == 72
    flagged = [(r["reference"], r["model"], r["K_Oo"], r["noise_rms"]) for r in runs
               if r["false_alarms"] & envelope.ALARM_BITS]
    assert not flagged, flagged
