"""Identification (``virco identify``): the plant recovered from simulated records.

Records are simulated by the harness (:mod:`virco.harness.experiments.simulated_records`): the
harness plant
with the device's values as the truth, seen by the paper's camera (0.05 µm RMS sub-pixel noise,
readings rounded to 0.5 µm pixels), the reference controller holding the indenter where the
procedure holds it. The truth is therefore known exactly, and independent of the fit: the plant
integrates eq. (3) in closed form per sample, the fit evaluates its own exact solution.

Tolerances:

* m-relative ``K_v, K_m, K_e`` within 3 % (the identification's requirement). The fits' own 95 %
  intervals are about ±1.2 % for K_v (±0.7 % K_m, ±0.5 % K_e) on these records, so 3 % is about
  5 standard errors of the least precise; the worst of 200 simulated records was 2.0 % (K_v).
* ``x_u`` within 1 µm (2 pixels): a relative error means nothing for a position whose origin is
  the camera's; the worst of 200 simulated records was 0.62 µm (interval ±0.4 µm).
* Intervals: each covers the truth on the fixed seeds used here, and over 20 seeds each covers
  it at least 17 times. The measured coverage over 200 seeds is 94-95 % per parameter; for a
  true 95 % the chance of 16 or fewer in 20 is 1.6 %.
"""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from virco.design.device import load_device
from virco.design.current_steps import MIN_SEGMENT
from virco.design.free_response import MIN_DIVERGENCE, MIN_FREE_SAMPLES, _free_response, fit_free
from virco.design.identification import identify, identify_files
from virco.design.records import RecordError, read_record, record_from_arrays, write_record
from virco.harness.world.camera import Camera
from virco.harness.experiments.simulated_records import (free_response_record, pixel_camera,
                                             steps_record)

REL_TOL = 0.03
X_U_TOL = 1e-6
#: A device whose x_u is not 0, so that the fits must find it (Table I has x_u = 0).
X_U = 120e-6


@pytest.fixture(scope="module")
def truth(default_device):
    return default_device.with_overrides(x_u=X_U)


def records(device, seed: int, camera=pixel_camera, **free_options):
    t, x, i = free_response_record(device, camera(seed), **free_options)
    free = record_from_arrays(t, x, i if np.any(i) else None, source=f"free{seed}.csv")
    ts, xs, is_ = steps_record(device, camera(1000 + seed))
    return free, record_from_arrays(ts, xs, is_, source=f"steps{seed}.csv")


def errors(ident, device) -> dict:
    out = {k: (getattr(ident, k).value - getattr(device, k)) / abs(getattr(device, k))
           for k in ("K_v", "K_m", "K_e")}
    out["x_u"] = ident.x_u.value - device.x_u
    return out


@pytest.fixture(scope="module")
def identified(truth):
    """(seed, Identification) for three fixed seeds."""
    out = []
    for seed in (0, 1, 2):
        free, steps = records(truth, seed)
        out.append((seed, identify(free, truth.m, steps)))
    return out


@pytest.mark.slow
def test_recovers_the_plant_within_3_percent(identified, truth):
    for seed, ident in identified:
        err = errors(ident, truth)
        print(seed, {k: f"{v:+.3%}" if k != "x_u" else f"{v * 1e6:+.3f} µm"
                     for k, v in err.items()})
        for k in ("K_v", "K_m", "K_e"):
            assert abs(err[k]) <= REL_TOL, (seed, k, err[k], ident.format())
        assert abs(err["x_u"]) <= X_U_TOL, (seed, ident.format())
        assert ident.m.value == truth.m and ident.steps is not None
        assert len(ident.steps.segments) == 4 and ident.steps.currents == [-0.1, -0.05, 0.05,
                                                                           0.1]
        assert not ident.warnings, ident.warnings


def test_intervals_cover_the_truth_and_are_narrower_than_the_tolerance(identified, truth):
    # Twelve 95 % intervals all covering would pass with probability 0.54 only: each estimate
    # is held within twice its interval's half-width (about 3.9 sigma, a miss in 10^4), and
    # the intervals' calibration is test_intervals_are_calibrated_over_seeds's.
    for seed, ident in identified:
        for k in ("K_v", "K_m", "K_e", "x_u"):
            e = getattr(ident, k)
            assert abs(e.value - getattr(truth, k)) <= 2.0 * e.half_width, (seed, k, e.format())
        for k in ("K_v", "K_m", "K_e"):
            assert 0 < getattr(ident, k).relative < REL_TOL, (seed, k)
        # The residuals are the camera's error: sqrt(0.05² + 0.5²/12) = 0.153 µm RMS (noise
        # plus uniform rounding); 10 % covers the quantisation error not being exactly uniform.
        for fit in (ident.free, ident.steps):
            assert fit.residual_rms == pytest.approx(0.153e-6, rel=0.1)


@pytest.mark.slow
def test_intervals_are_calibrated_over_seeds(truth):
    covered = dict.fromkeys(("K_v", "K_m", "K_e", "x_u"), 0)
    n = 20
    for seed in range(100, 100 + n):
        free, steps = records(truth, seed)
        ident = identify(free, truth.m, steps)
        for k in covered:
            covered[k] += getattr(ident, k).covers(getattr(truth, k))
    print(covered)
    assert all(c >= 17 for c in covered.values()), covered


def test_exact_on_an_ideal_camera(truth):
    """No noise, no rounding: the model is the plant's exact solution, so the fit is exact up to
    the solver's tolerance (1e-12 relative steps; 1e-7 leaves room for conditioning)."""
    free, steps = records(truth, 0, camera=lambda seed: Camera.ideal())
    ident = identify(free, truth.m, steps)
    for k, v in errors(ident, truth).items():
        assert abs(v) <= (1e-7 if k != "x_u" else 1e-12), (k, v)


def test_analytic_jacobian_matches_finite_differences():
    """The intervals come from the Jacobian: check it against central differences (step 1e-6
    relative: truncation ~1e-12, rounding ~1e-10 of the model's µm values, so 1e-6)."""
    tau = np.arange(300) * 1e-3
    theta = np.array([9.15, -122.4, 3.0, 40.0, 25.0])
    for fixed in (None, 2.5):
        th = theta if fixed is None else np.delete(theta, 2)
        _, J = _free_response(th, tau, fixed)
        for j in range(th.size):
            h = 1e-6 * abs(th[j])
            d = np.zeros(th.size)
            d[j] = h
            num = (_free_response(th + d, tau, fixed)[0] - _free_response(th - d, tau, fixed)[0])
            num /= 2 * h
            assert np.max(np.abs(J[:, j] - num)) <= 1e-6 * np.max(np.abs(num)), (fixed, j)


def test_given_x_u_is_used(truth):
    free, steps = records(truth, 0)
    ident = identify(free, truth.m, steps, x_u=truth.x_u)
    assert ident.x_u.value == truth.x_u and ident.x_u.std == 0.0
    assert "given" in ident.x_u.source and "given" in ident.free.x_eq.source
    for k in ("K_v", "K_m", "K_e"):
        assert abs(errors(ident, truth)[k]) <= REL_TOL


def test_held_current_shifts_the_equilibrium(truth):
    """A free response under a held 20 mA: the fit finds x_eq = x_u + K_e i/K_m (7.6 µm away),
    and x_u follows with the steps' K_e; same tolerances."""
    free, steps = records(truth, 3, current=0.02)
    ident = identify(free, truth.m, steps)
    assert ident.free.i_held == 0.02
    shift = truth.K_e * 0.02 / truth.K_m
    assert ident.free.x_eq.value - truth.x_u == pytest.approx(shift, abs=X_U_TOL)
    err = errors(ident, truth)
    assert abs(err["x_u"]) <= X_U_TOL and ident.x_u.covers(truth.x_u)
    for k in ("K_v", "K_m", "K_e"):
        assert abs(err[k]) <= REL_TOL


def test_without_steps_K_e_is_the_base_devices(truth, default_device):
    free, _ = records(truth, 0)
    ident = identify(free, truth.m, None, base=default_device)
    assert ident.K_e.value == default_device.K_e and ident.K_e.std == 0.0
    assert "not identified" in ident.K_e.source and ident.steps is None


# -- bad records --------------------------------------------------------------------------


def _free_csv(tmp_path, truth, name="free.csv", edit=None):
    t, x, _ = free_response_record(truth, pixel_camera(0))
    cols = {"t": t, "x": x}
    if edit:
        cols = edit(cols)
    path = tmp_path / name
    lines = [",".join(cols)] + [",".join(repr(float(cols[c][k])) for c in cols)
                                for k in range(len(cols["t"]))]
    path.write_text("\n".join(lines) + "\n")
    return path


def _set(col, k, value):
    def edit(cols):
        cols = {c: v.copy() for c, v in cols.items()}
        cols[col][k] = value
        return cols
    return edit


BAD_FREE = {
    # name: (edit of the columns, expected words of the message)
    "too short": (lambda c: {k: v[:MIN_FREE_SAMPLES - 1] for k, v in c.items()},
                  [f"too short: {MIN_FREE_SAMPLES - 1} frames", f"at least {MIN_FREE_SAMPLES}"]),
    "non-monotonic time": (_set("t", 50, 0.0), ["line 52, column t", "strictly increasing"]),
    "non-uniform time": (_set("t", 50, 0.0505), ["line 52, column t", "uniformly spaced",
                                                  "dropped frame"]),
    "NaN": (_set("x", 70, float("nan")), ["line 72, column x", "nan",
                                           "finite number [m]"]),
    "missing column": (lambda c: {"t": c["t"]}, ["missing column 'x' [m]"]),
    "unknown column": (lambda c: {**c, "I": c["t"] * 0}, ["unknown column 'I'"]),
    "no divergence": (lambda c: {"t": c["t"], "x": np.round(c["x"][0] + 1e-6 * np.sin(
        c["t"] * 30), 9)}, ["no divergence", "runs away", f"{MIN_DIVERGENCE * 1e6:g} µm"]),
}


@pytest.mark.parametrize("case", BAD_FREE, ids=list(BAD_FREE))
def test_bad_free_response_is_refused_with_a_clear_message(tmp_path, truth, case):
    edit, words = BAD_FREE[case]
    path = _free_csv(tmp_path, truth, edit=edit)
    with pytest.raises(RecordError) as exc:
        identify_files(path, truth.m)
    msg = str(exc.value)
    assert str(path) in msg
    for w in words:
        assert w in msg, msg


def test_a_stable_spring_is_no_free_response(truth):
    """Records that move but do not run away. An oscillating stable spring (K_m = +5e-3 N/m)
    fails the model-free rule: its last reading is not its farthest. An overdamped one
    (K_m = +1e-4 N/m, poles -1.7 and -7.5 1/s) creeps monotonically towards x_u and passes
    that rule; the fit of eq. (3) then finds the stable spring and refuses it."""
    oscillating = truth.with_overrides(K_m=5e-3)
    t, x, _ = free_response_record(oscillating, pixel_camera(0), edge=1.0, max_time=0.5)
    with pytest.raises(RecordError, match=r"osc.csv: no divergence: .* its last reading is its "
                                          r"farthest"):
        fit_free(record_from_arrays(t, x, source="osc.csv"), truth.m)
    creeping = truth.with_overrides(K_m=1e-4)
    t, x, _ = free_response_record(creeping, pixel_camera(0), edge=1.0, max_time=0.5)
    assert abs(x[-1] - x[0]) == pytest.approx(np.max(np.abs(x - x[0])), abs=1e-6)
    with pytest.raises(RecordError, match=r"creep.csv: no divergence: the best fit of eq\. "
                                          r"\(3\) has K_m = ([0-9.e+-]+) N/m >= 0") as exc:
        fit_free(record_from_arrays(t, x, source="creep.csv"), truth.m)
    # ... and it is that spring's stiffness (same 3 % as the identification's).
    K_m = float(re.search(r"K_m = ([0-9.e+-]+) N/m", str(exc.value)).group(1))
    assert K_m == pytest.approx(1e-4, rel=REL_TOL)


def test_free_response_current_must_be_held(tmp_path, truth):
    t, x, _ = free_response_record(truth, pixel_camera(0))
    i = np.zeros_like(t)
    i[200] = 0.01
    path = write_record(tmp_path / "free.csv", t, x, i)
    with pytest.raises(RecordError, match=r"line 202 \(t = 0\.2 s\), column i: .* one held "
                                          r"current"):
        identify_files(path, truth.m)


@pytest.mark.slow
def test_bad_steps_records(tmp_path, truth):
    free = _free_csv(tmp_path, truth)
    t, x, i = steps_record(truth, pixel_camera(5))
    no_i = write_record(tmp_path / "steps_no_i.csv", t, x)
    with pytest.raises(RecordError, match="steps_no_i.csv: missing column 'i' \\[A\\]"):
        identify_files(free, truth.m, no_i)
    one = write_record(tmp_path / "steps_one.csv", *steps_record(truth, pixel_camera(5),
                                                                 currents=(0.1,)))
    with pytest.raises(RecordError, match=f"steps_one.csv: too short: .*two distinct values, "
                                          f"each held for at least {MIN_SEGMENT} frames "
                                          f"\\(found: 0.1 A\\)"):
        identify_files(free, truth.m, one)
    flipped = write_record(tmp_path / "steps_flipped.csv", t, x, -i)
    with pytest.raises(RecordError, match="K_e = .* <= 0"):
        identify_files(free, truth.m, flipped)


def test_csv_round_trip_is_exact(tmp_path, truth):
    t, x, i = steps_record(truth, pixel_camera(5))
    rec = read_record(write_record(tmp_path / "s.csv", t, x, i), ("t", "x", "i"))
    assert np.array_equal(rec.t, t) and np.array_equal(rec.x, x) and np.array_equal(rec.i, i)
    assert len(rec.sha256) == 64 and rec.lines[0] == 2


# -- the command ------------------------------------------------------------------------------


def virco(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "virco", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd)


@pytest.fixture(scope="module")
def record_files(tmp_path_factory, truth):
    d = tmp_path_factory.mktemp("records")
    write_record(d / "free.csv", *free_response_record(truth, pixel_camera(0))[:2])
    write_record(d / "steps.csv", *steps_record(truth, pixel_camera(1000)))
    return d


@pytest.mark.slow
def test_identify_command_writes_a_device_that_loads_back(tmp_path, record_files, truth,
                                                         default_device):
    out = tmp_path / "SN42.toml"
    r = virco("identify", "--free-response", record_files / "free.csv", "--mass", truth.m,
              "--steps", record_files / "steps.csv", "--out", out)
    assert r.returncode == 0, r.stderr
    for k in ("K_v", "K_m", "K_e", "x_u"):
        assert f"{k} " in r.stdout and "95 % CI" in r.stdout
    assert "sigma_camera = " in r.stdout  # the camera noise, for the [force] section
    dev = load_device(out)
    assert dev.name == "SN42"
    ident, want, text, _ = identify_files(record_files / "free.csv", truth.m,
                                          record_files / "steps.csv", name="SN42")
    assert out.read_text() == text  # deterministic: the same records give the same file
    assert dict(dev.values) == dict(want.values)  # exact round trip of every key
    for k in ("K_v", "K_m", "K_e"):
        assert abs(getattr(dev, k) / getattr(truth, k) - 1) <= REL_TOL
    # Everything but the plant comes from the base device (here the default).
    for f in ("K_m_c", "K_v_c", "w0", "K_i", "i_max", "Ts", "K_Oo_max"):
        assert getattr(dev, f) == getattr(default_device, f)
    assert "free.csv (sha256 " in text and "steps.csv (sha256 " in text


@pytest.mark.slow
def test_identify_command_writes_nothing_on_error(tmp_path, record_files, truth):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0.0,0.0\n0.001,nan\n")
    out = tmp_path / "SN.toml"
    r = virco("identify", "--free-response", bad, "--mass", truth.m, "--out", out)
    assert r.returncode == 2
    assert "bad.csv: line 3, column x: nan breaks the rule" in r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == [bad]
    r = virco("identify", "--free-response", record_files / "free.csv", "--mass", "-1",
              "--out", out)
    assert r.returncode == 2 and "--mass -1.0: plant.m = -1.0 [kg] breaks the rule: must be " \
        "finite and > 0" in r.stderr
    assert not out.exists()
    r = virco("identify", "--free-response", record_files / "free.csv", "--mass", "8",
              "--out", out)  # 8 mg typed as kg
    assert r.returncode == 2 and "plant.m = 8.0 kg is outside the plausible range [1e-07, " \
        "0.001] kg; did you type mg (8 mg = 8e-06 kg)?" in r.stderr, r.stderr
    assert not out.exists()


@pytest.mark.parametrize("noise,quantum,want", [
    (0.05e-6, "pixel", np.hypot(0.05, 0.5 / np.sqrt(12))),
    (0.05e-6, 0.05e-6, np.hypot(0.05, 0.05 / np.sqrt(12))),
    (0.2e-6, None, 0.2)])
def test_camera_noise_is_reported_from_the_free_response(truth, noise, quantum, want):
    """The camera noise sigma of the free response's residual, with its interval, against the
    camera's own: its sub-pixel noise and its rounding, sqrt(noise² + step²/12) [µm]; within
    10 % (the rounding error is not exactly uniform where the indenter creeps). The report
    names the [force] key it is for; the device keeps the base's [force] section."""
    cam = Camera(noise_rms=noise, quantum=quantum, seed=5)
    t, x, _ = free_response_record(truth, cam)
    ident = identify(record_from_arrays(t, x, None, source="free.csv"), truth.m)
    s = ident.sigma_camera
    assert s.value == pytest.approx(want * 1e-6, rel=0.1)
    assert 0 < s.relative < 0.1 and s.unit == "m"
    assert "sigma_camera" in ident.format() and "[force] sigma_camera" in s.source
    assert ident.to_json()["sigma_camera"]["value"] == s.value
    assert ident.device(truth).sigma_camera == truth.sigma_camera
