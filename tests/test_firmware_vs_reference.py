"""The generated C (double) does what the independent Python reference does.

Tolerance: relative deviation <= 1e-9 on every ABI output, where the deviation of a trajectory is
``max |c - ref| / max |ref|`` over the trajectory (a pointwise ratio is meaningless where a signal
crosses zero). The two implementations differ only in rounding (scaled vs SI state, Taylor vs
Pade matrix exponential: ~1e-15 relative in Ad, Bd), and the integrator eigenvalues at 1
(docs/design.md, "The rejection integrates") let rounding accumulate linearly at most: 1e-9 leaves a
margin of
~1e4 over what 2000 steps can accumulate, while a real semantic difference (order of update,
x_u handling, anti-windup, a sign) shows up at 1e-3 or more.
"""

from __future__ import annotations

import numpy as np
import pytest

from virco.harness.experiments.mcdc import open_loop_inputs
from virco.harness.reference import ReferenceController

REL_TOL = 1e-9
OUTPUTS = ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf")

# Devices that exercise every branch of the design: retuned, exact gains, x_u != 0 (docs/design.md,
# "x_u in the output injection"),
# the other discretisations, no integral action.
VARIANTS = {
    "default": {},
    # Certified only with relaxed [certificate] settings (a 1.65 s and a 4.4 s slowest mode).
    "w0=100": {"w0": 100.0},
    "exact-gains": {"gains": "exact"},
    "x_u!=0": {"x_u": 3.3e-4},
    "tustin": {"method": "tustin"},
    "euler": {"method": "euler", "w0": 100.0},
    "K_i=0": {"K_i": 0.0},
}


def rel_dev(got: np.ndarray, ref: np.ndarray) -> float:
    scale = np.max(np.abs(ref))
    return float(np.max(np.abs(got - ref)) / scale) if scale > 0 else float(np.max(np.abs(got)))


def assert_every_path_visited(status: np.ndarray, n_fault: int = 100) -> None:
    n = len(status)
    # saturated, rejected, reference rejected, frozen, re-seeded, force-limited
    for bit in (1, 2, 4, 16, 32, 64):
        assert np.count_nonzero(status[: n - n_fault] & bit) >= 1, bit
    assert not np.any(status[: n - n_fault] & 8), "the fault must latch only at the end"
    assert np.all(status[-90:] & 8)


@pytest.mark.slow
@pytest.mark.parametrize("variant", VARIANTS, ids=list(VARIANTS))
def test_open_loop_matches_reference(make_firmware, variant):
    device, fw = make_firmware(**VARIANTS[variant])
    ref = ReferenceController(device)
    x_meas, x_ref = open_loop_inputs(device.x_u)
    fw.init(x_meas[0])
    ref.init(x_meas[0])
    assert fw.step(x_meas[0], x_meas[0]) == 0.0 and ref.step(x_meas[0], x_meas[0]) == 0.0
    got = fw.run(x_meas, x_ref)
    want = ref.run(x_meas, x_ref)
    assert_every_path_visited(want["status"])
    np.testing.assert_array_equal(got["status"], want["status"])
    for key in OUTPUTS:
        assert rel_dev(got[key], want[key]) <= REL_TOL, key
    assert np.max(np.abs(got["i"])) <= device.i_max


def test_step_by_step_equals_whole_trajectory(make_firmware):
    device, fw = make_firmware()
    x_meas, x_ref = open_loop_inputs(device.x_u)
    fw.init(x_meas[0])
    whole = fw.run(x_meas, x_ref)
    fw.init(x_meas[0])
    for k in range(len(x_meas)):
        assert fw.step(x_meas[k], x_ref[k]) == whole["i"][k]
        assert fw.virtual_input() == whole["virtual_input"][k]
        assert fw.position_estimate() == whole["position_estimate"][k]
        assert fw.force_estimate() == whole["force_estimate"][k]
        assert fw.status() == whole["status"][k]


def test_two_controllers_do_not_share_state(make_firmware):
    """Reentrancy: two instances of the same library keep separate states."""
    from virco.harness.runners.firmware import Firmware
    device, a = make_firmware()
    b = Firmware(a.folder, a.library)
    a.init(0.0)
    b.init(5e-6)
    ia = [a.step(0.0, 1e-6) for _ in range(20)]
    b.init(0.0)
    ib = [b.step(0.0, 1e-6) for _ in range(20)]
    assert ia == ib


@pytest.mark.slow
def test_anti_windup_holds_the_integrator_only_when_it_would_wind_up(make_firmware):
    """A reference far out saturates; the first unsaturated current after it returns must match
    the reference implementation, which it cannot if the integrator wound up. (Open loop, the
    reading stays put under the full current, which the ES-LKF takes for an obstacle pushing
    back with K_e i_max = 0.75 µN: the force limit is set out of the way, at 100 µN.)"""
    device, fw = make_firmware(F_max=1e-4)
    ref = ReferenceController(device)
    n = 400
    x_meas = 1e-9 * (np.arange(n) % 2)  # a live camera: the reading changes every frame
    # At rest through the acquisition window after init (acquire_time) ends the
    # re-acquisition; then the far reference.
    start = round(device.acquire_time / device.Ts) + 1
    x_ref = np.where((np.arange(n) < start + 200) & (np.arange(n) >= start), 1e-3, 0.0)
    fw.init(0.0)
    ref.init(0.0)
    got, want = fw.run(x_meas, x_ref), ref.run(x_meas, x_ref)
    assert np.all(want["status"][start:start + 200] == 1)
    for key in OUTPUTS:
        assert rel_dev(got[key], want[key]) <= REL_TOL, key


#: Devices whose detector keys sit at an end of their plausible ranges: no probe, the
#: smallest move of the reference counted (1 nm), a re-seed from one returning reading.
DETECTOR_ENDS = {"probe off": {"freeze_probe_speed": 0.0},
                 "smallest reference move": {"freeze_ref_move": 1e-9},
                 "one re-seed frame": {"reseed_frames": 1}}


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["default", "x_u!=0", *DETECTOR_ENDS])
def test_every_vector_set_matches_reference(make_firmware, variant):
    """The vectors of the MC/DC run (every path: rejected, frozen by each rule, re-seeded,
    latched, safe state, force limit, saturation, the field of view's edges, impossible inits,
    the paper's closed-loop tests) on firmware generated here from the device, not the
    checked-in folders: every output within 1e-9 of the reference, relative to its largest
    value floored at 1 mA, 1 µm and 1 nN, and the same status word at every sample."""
    from virco.harness.experiments.mcdc import back_to_back

    device, fw = make_firmware(**{**VARIANTS, **DETECTOR_ENDS}[variant])
    rows = back_to_back(fw, device)
    assert len(rows) >= 20 and sum(r["steps"] for r in rows.values()) > 50_000
    bad = {name: r for name, r in rows.items() if not r["worst"] <= REL_TOL or r["status_differs"]}
    assert not bad
