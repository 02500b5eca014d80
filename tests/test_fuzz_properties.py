"""Property-based tests: virco_step with arbitrary doubles always commands a finite current within
+-i_max, and reports only documented status bits.

The oracle is the ABI contract itself (docs/firmware.md), not another implementation: whatever the
readings and references (NaN, infinities, denormals, values far outside any float), the coil
driver must receive a finite current no larger than i_max. Both generated builds are driven;
for the float build ctypes rounds each double to float on the way in, as a caller's cast would
(1e300 becomes inf, 1e-320 becomes 0).
"""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from virco.codegen.golden import GOLDEN
from virco.design.device import SCHEMA
from virco.harness.runners.firmware import Firmware

FOLDERS = {g.config.real: g.path for g in GOLDEN if g.config.controller == "virco"}
SETTINGS = settings(max_examples=120, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _documented_bits(folder) -> tuple[int, float]:
    """The union of the VIRCO_STATUS_* bits and VIRCO_I_MAX, read from the generated virco.h."""
    header = (folder / "virco.h").read_text()
    bits = [int(v, 16) for v in re.findall(r"#define VIRCO_STATUS_\w+ 0x([0-9a-fA-F]+)u", header)]
    i_max = float(re.search(r"#define VIRCO_I_MAX \(([-+0-9.eE]+)f?\)", header).group(1))
    assert bits, "virco.h documents no status bit"
    mask = 0
    for b in bits:
        mask |= b
    return mask, i_max


@pytest.fixture(scope="module", params=sorted(FOLDERS))
def controller(request):
    folder = FOLDERS[request.param]
    mask, i_max = _documented_bits(folder)
    return Firmware(folder), mask, i_max


@pytest.fixture(scope="module")
def second(controller):
    """A second controller of the same library: its own state, nothing shared."""
    fw = controller[0]
    return Firmware(fw.folder, library=fw.library)


#: Any double at all: NaN, +-inf, denormals, +-1.8e308, signed zeros.
ANY = st.floats(allow_nan=True, allow_infinity=True, allow_subnormal=True)
#: Readings and references the instrument can produce: inside the camera's frame, +-1 mm.
PHYSICAL = st.floats(min_value=-1e-3, max_value=1e-3, allow_subnormal=True)
#: Sequences mixing the extremes with physical values, so a bad sample can follow good ones.
MIXED = st.one_of(PHYSICAL, ANY, st.sampled_from([math.nan, math.inf, -math.inf, 1e300,
                                                  -1e300, 3.5e38, 5e-324, -0.0]))


def _drive(fw, x0, pairs, mask, i_max):
    fw.init(x0)
    for x_meas, x_ref in pairs:
        i = fw.step(x_meas, x_ref)
        status = fw.status()
        assert math.isfinite(i) and abs(i) <= i_max, (x0, x_meas, x_ref, i)
        assert status & ~mask == 0, f"undocumented status bits {status:#x}"


@SETTINGS
@given(x0=MIXED, pairs=st.lists(st.tuples(MIXED, MIXED), min_size=1, max_size=40))
def test_any_doubles_give_a_finite_current_within_i_max(controller, x0, pairs):
    fw, mask, i_max = controller
    _drive(fw, x0, pairs, mask, i_max)


@SETTINGS
@given(x0=PHYSICAL, pairs=st.lists(st.tuples(PHYSICAL, PHYSICAL), min_size=1, max_size=40))
def test_physical_inputs_give_a_finite_current_within_i_max(controller, x0, pairs):
    """Any sequence inside the frame, however jumpy (a full-frame jump every sample), keeps the
    current finite and clamped, fault logic or not: this property holds for any finite input
    a camera can deliver, and must never regress."""
    fw, mask, i_max = controller
    _drive(fw, x0, pairs, mask, i_max)


@pytest.mark.slow
@SETTINGS
@given(pairs=st.lists(st.tuples(MIXED, MIXED), min_size=1, max_size=30),
       x0=PHYSICAL, tail=st.lists(st.tuples(PHYSICAL, PHYSICAL), min_size=1, max_size=20))
def test_reinit_recovers_from_any_history(controller, second, pairs, x0, tail):
    """Whatever came before, virco_init starts afresh: the same physical inputs after init give
    bit-for-bit the same currents as on a fresh controller (no state survives init)."""
    fw, mask, i_max = controller
    second.init(x0)
    want = [second.step(a, b) for a, b in tail]
    fw.init(x0)
    for a, b in pairs:
        fw.step(a, b)
    fw.init(x0)
    got = [fw.step(a, b) for a, b in tail]
    assert got == want


def _faults_at(bound: str) -> dict:
    """The [faults] section at the schema's plausible bounds: the widest field of view, and
    every other limit at its ``"hi"`` (wide: nothing ever latches) or ``"lo"`` (narrow: every
    count 1, every time one sample or less)."""
    out = {}
    for f in SCHEMA:
        if f.section != "faults":
            continue
        if f.key == "x_min":
            out[f.key] = f.lo
        elif f.key == "x_max":
            out[f.key] = f.hi
        else:
            out[f.key] = f.hi if bound == "hi" else f.lo
    return out


#: Devices at the widest and narrowest bounds the schema accepts for the [faults] section.
WIDE = _faults_at("hi")
NARROW = _faults_at("lo")


@pytest.fixture(scope="module", params=[(r, b) for r in ("double", "float")
                                        for b in ("wide", "narrow")],
                ids=lambda p: f"{p[0]}-{p[1]}")
def extreme(request, make_firmware):
    real, bounds = request.param
    device, fw = make_firmware(real=real, **(WIDE if bounds == "wide" else NARROW))
    mask, i_max = _documented_bits(fw.folder)
    return fw, mask, i_max


@pytest.mark.slow
@SETTINGS
@given(x0=MIXED, pairs=st.lists(st.tuples(MIXED, MIXED), min_size=1, max_size=60))
def test_extreme_devices_keep_state_estimates_and_current_finite(extreme, x0, pairs):
    """For a device at the schema's extremes no input makes a state, an estimate or the current
    non-finite: e.g. a reading of 1e308 (rejected, outside the view) must not overflow
    (x - x_u)/1 µm on its way to the range test."""
    fw, mask, i_max = extreme
    fw.init(x0)
    for x_meas, x_ref in pairs:
        i = fw.step(x_meas, x_ref)
        assert math.isfinite(i) and abs(i) <= i_max, (x0, x_meas, x_ref, i)
        assert fw.status() & ~mask == 0
        assert all(math.isfinite(v) for v in fw.state()), (x0, x_meas, x_ref, fw.state())
        for f in (fw.virtual_input, fw.position_estimate, fw.force_estimate):
            assert math.isfinite(f()), (f.__name__, x0, x_meas, x_ref)
