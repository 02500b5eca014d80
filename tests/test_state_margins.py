"""No state bound of design.json's ``state_bounds`` is reached in normal operation.

The bounds make the proof possible (docs/firmware.md, "State bounds"); they must never change
what the firmware does. The generated firmware runs the paper's load/unload test with the
camera failing three times (the ``camera-faults`` scenario: a dropout out of contact, a
120 ms freeze on the loading ramp, a dropout at depth) on the three oocyte models, with the
default camera and with a quiet one, in the Python closed loop so that the whole state can be
read after every step. The figure is each state's largest ``|x| / bound``.

Measured (double and float alike): the positions at most 0.018 (18 µm of a 1000 µm field of
view), the hold current 0.68 and the current of the last change 0.70 (1.4 A at 10 µm into
0.05 N/m, of i_max = 2 A), the mean interval between changing readings 0.15, every other state
below 0.006 (the observers' velocities, accelerations and rates below 3e-4).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from virco.codegen.golden import GOLDEN
from virco.harness.experiments import scenarios
from virco.harness.runners.firmware import Firmware
from virco.harness.world.camera import Camera

pytestmark = pytest.mark.slow

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}

#: Largest |x| / bound each state may reach in these runs: near the measured worst.
LIMITS = {"zs1": 0.02, "dref": 0.02, "ys": 0.02, "es1": 0.02, "es5": 0.02, "i_hold": 0.72,
          "i_change": 0.72, "run_mean": 0.2}
#: Every other state.
OTHERS = 0.01


class _Watched(Firmware):
    """The firmware, with each state's largest |x| / bound over its steps."""

    def __init__(self, folder, bound: np.ndarray):
        super().__init__(folder)
        self.bound = bound
        self.worst = np.zeros(bound.size)

    def step(self, x_meas: float, x_ref: float) -> float:
        i = super().step(x_meas, x_ref)
        self.worst = np.maximum(self.worst, np.abs(self.state()) / self.bound)
        return i


@pytest.mark.parametrize("real", ["double", "float"])
def test_no_state_comes_near_its_bound(default_device, monkeypatch, real):
    monkeypatch.setattr(scenarios, "COMPILED", False)
    design = json.loads((FOLDERS[real] / "design.json").read_text())
    names = [n.split(":")[0] for n in design["state"]]
    bounds = {b["state"]: b for b in design["state_bounds"] if not b["integer"]}
    # Every real state's bound is symmetric, or the field of view's (x_u within it).
    assert all(-b["lo"] == b["hi"] or b["lo"] < 0 < b["hi"] for b in bounds.values())
    bound = np.array([max(-bounds[n]["lo"], bounds[n]["hi"]) for n in names])
    worst = np.zeros(len(names))
    for model, K in (("elastic", 0.05), ("hertz", 0.006), ("viscoelastic", 0.02)):
        for camera in (None, Camera(noise_rms=0.0, quantum=0.05e-6, latency=1)):
            fw = _Watched(FOLDERS[real], bound)
            scenarios.camera_faults(fw, default_device, model=model, K_Oo=K, camera=camera)
            worst = np.maximum(worst, fw.worst)
    for name, w in zip(names, worst):
        assert w <= LIMITS.get(name, OTHERS), (name, w)
    # The measured worst, so that a change shows: the held current at the stiff oocyte.
    assert worst[names.index("i_hold")] >= 0.6
