"""Each state's bound in design.json is the one docs/firmware.md ("State bounds") gives it,
computed here from the device's keys: positions within the field of view, the observer's
velocity, acceleration and its rate within ``W/Ts``, ``W/Ts^2``, ``W/Ts^3`` (``W`` the view's
width), the integrator within its anti-windup, the currents within ``i_max``, the offsets within
``W``, each counter at its saturation. Two devices: the default, and one whose ``x_u`` and
field of view are off-centre and whose timing keys differ, so that a bound that takes one key
for another shows; and one at the corner of the plausible ranges (10 µs samples, a minute's
shortest frozen run, a 10 s mean), where the caps that keep every run count exact in a float
comparison bind.
"""

from __future__ import annotations

import math

import pytest

from virco.design.control_law import make_control_law
from virco.design.eslkf import make_eslkf
from virco.design.synthesis import make_design

#: (x_u, x_min, x_max) and other keys of the second device [SI].
OFF_CENTRE = {"x_u": 1.2e-4, "x_min": -0.4e-3, "x_max": 1.5e-3, "max_dropout": 0.15,
              "reseed_frames": 4, "max_rejected": 7, "acquire_time": 0.02, "retract_ramp": 0.15,
              "freeze_min_run": 0.04, "freeze_factor": 12.0, "freeze_mean_max": 0.02}
#: The corner of the device file's plausible ranges where every cap of the run counts binds,
#: the run-length rule's the longest threshold (the probe's short).
CORNER = {"Ts": 1e-5, "freeze_min_run": 60.0, "freeze_mean_max": 10.0, "freeze_factor": 100.0,
          "freeze_probe_speed": 1e-3, "freeze_probe_move": 1e-8, "max_dropout": 10.0}
#: The same corner without the run-length rule (freeze_factor 0) and the longest probe: the
#: probe's count is the longest threshold.
CORNER_PROBE = {**CORNER, "freeze_factor": 0.0, "freeze_probe_speed": 1e-9,
                "freeze_probe_move": 1e-4}
#: No integral action: the integrator is pinned at 0.
NO_INTEGRAL = {"K_i": 0.0}
#: The probe turned off (freeze_probe_speed 0): no probe's time in the longest run.
PROBE_OFF = {"freeze_probe_speed": 0.0}
#: The runs' caps (docs/firmware.md, "State bounds"): 2^22 samples for the shortest frozen run
#: and for the probe's time, 2^24 for the mean interval, 2^22 for factor times the mean.
CAP = 2.0**22


@pytest.fixture(scope="module",
                params=["default", "off-centre", "corner", "corner, probe longest", "probe off",
                        "no integral action"])
def case(request, default_device):
    overrides = {"default": {}, "off-centre": OFF_CENTRE, "corner": CORNER,
                 "corner, probe longest": CORNER_PROBE, "probe off": PROBE_OFF,
                 "no integral action": NO_INTEGRAL}[request.param]
    device = default_device.with_overrides(**overrides)
    law = make_control_law(make_design(device))
    return device, {b.state: b for b in law.state_bounds}


def expected(dev) -> dict[str, tuple[float, float]]:
    """Every bound of docs/firmware.md's rules, in the state's own unit."""
    W, Ts, xs = dev.x_max - dev.x_min, dev.Ts, 1e-6  # x_scale: 1 µm
    S = make_eslkf(dev).S
    w0 = dev.w0
    view = ((dev.x_min - dev.x_u) / xs, (dev.x_max - dev.x_u) / xs)
    run_min, mean_max = min(dev.freeze_min_run / Ts, CAP), min(dev.freeze_mean_max / Ts, 4 * CAP)
    probe = run_min + min(dev.freeze_probe_move / (dev.freeze_probe_speed * Ts), CAP) \
        if dev.freeze_probe_speed > 0 else 0.0
    run_max = math.ceil(max(run_min + min(dev.freeze_factor, CAP / mean_max) * mean_max,
                            probe)) + 1
    sym = lambda b: (-b, b)  # noqa: E731
    return {
        "zs1": view, "zs2": sym(W / Ts / (w0 * xs)), "zs3": sym(W / Ts**2 / (w0**2 * xs)),
        "zs4": sym(W / Ts**3 / (w0**3 * xs)),
        "qs": sym(dev.i_max / (dev.K_i * xs) if dev.K_i > 0 else 0.0),
        "dref": view, "ys": (view[0] - W / xs, view[1] + W / xs), "run_mean": sym(run_max),
        "i_hold": sym(dev.i_max), "i_change": sym(dev.i_max), "gref": sym(W / xs),
        "ref_change": sym(W / xs), "es1": view,
        # The ES-LKF's velocity, force and force rate in its own scaling S (design/eslkf.py):
        # the speed bound, and the mass times the acceleration's and its rate's.
        "es2": sym(W / Ts / S[1]), "es3": sym(dev.m * W / Ts**2 / S[2]),
        "es4": sym(dev.m * W / Ts**3 / S[3]),
        "n_same": (-2.0**24, run_max),
        "n_coast": (0, round(dev.max_dropout / Ts) + dev.reseed_frames + 1),
        "n_agree": (0, dev.reseed_frames), "n_bad": (0, dev.max_rejected - 1),
        "faulted": (0, 1), "n_safe": (0, round(dev.retract_ramp / Ts)),
        "governing": (0, round(dev.acquire_time / Ts) + 1), "limited": (0, 1)}


def test_every_bound_follows_its_rule(case):
    device, bounds = case
    if device.Ts == CORNER["Ts"]:
        assert bounds["n_same"].hi == 2**23 + 1  # the caps bind: run_min + 2^22 samples
    want = expected(device)
    for name, (lo, hi) in want.items():
        got = bounds[name]
        assert (got.lo, got.hi) == pytest.approx((lo, hi), rel=1e-12), name
        assert got.integer == name.startswith(("n_", "faulted", "governing", "limited")), name


def test_the_eslkf_positions_share_the_view_and_every_bound_has_its_reason(case):
    device, bounds = case
    view = bounds["zs1"]
    delayed = [b for name, b in bounds.items() if name.startswith("es") and name > "es4"]
    assert delayed and all((b.lo, b.hi) == (view.lo, view.hi) for b in delayed)
    assert all(b.reason and b.lo <= b.hi for b in bounds.values())
    assert sum(not b.integer for b in bounds.values()) == 12 + 4 + len(delayed)
