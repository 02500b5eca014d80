"""The harness build under AddressSanitizer and UndefinedBehaviorSanitizer.

The machinery is :mod:`virco.sanitizers` (``virco build`` runs it as its ``sanitizers``
check); here it runs on the checked-in folders: the closed loop and the fuzz inputs must run
without a report, and bit-identical to the ordinary build. A negative control proves that the
same flags and child environment do report a heap overflow and a signed overflow.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import in_ci
from virco.codegen.golden import GOLDEN
from virco.design.device import default_device_path
from virco import sanitizers as san
from virco.harness.runners.firmware import HOST_FLAGS, build_shared

#: A whole build (or whole-folder analysis) per module: the quick loop (-m 'not slow') skips it.
pytestmark = pytest.mark.slow

FOLDERS = {g.config.real: str(g.path) for g in GOLDEN if g.config.controller == "virco"}

# Deliberate bugs, to prove a report would be seen: a heap overflow and a signed overflow.
BUGS_C = r"""
#include <stdlib.h>
int bug_heap_overflow(int n) {
    int *p = malloc(4 * sizeof *p); int r; p[n] = 1; r = p[0]; free(p); return r;
}
int bug_signed_overflow(int x) { return x + 2147483647; }
"""


def _env() -> dict:
    try:
        return san.child_env()
    except san.SanitizerUnavailable as exc:
        if in_ci():
            pytest.fail(f"{exc} -- CI must run this test, not skip it")
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def fuzz():
    return san.fuzz_inputs()


@pytest.fixture(scope="module")
def sanitized(fuzz):
    _env()
    return san.sanitized_run(FOLDERS, default_device_path(), fuzz)


def test_closed_loop_and_fuzz_run_clean_under_asan_and_ubsan(sanitized, fuzz):
    xm, _ = fuzz
    for real in FOLDERS:
        assert sanitized[f"{real}/closed/i"].size == 5701
        assert sanitized[f"{real}/fuzz/i"].size == xm.size
        assert sanitized[f"{real}/fuzzstep/i"].size == san.STEP_CALLS
    # The fuzz really reached the extremes it is meant to exercise.
    assert np.isnan(xm).any() and np.isinf(xm).any() and (np.abs(xm) > 1e300).any()
    assert ((xm != 0) & (np.abs(xm) < 2.3e-308)).any()


def test_sanitized_build_computes_the_same_bits(sanitized, fuzz, default_device):
    # Exact, NaN payloads included: same source, same -O2, same SSE arithmetic.
    ordinary = san.reference_run(FOLDERS, default_device, fuzz)
    assert set(ordinary) == set(sanitized)
    diff = san.differing_samples(sanitized, ordinary)
    assert not any(diff.values()), {k: v for k, v in diff.items() if v}


def test_differing_samples_sees_one_bit():
    a = {"x": np.array([1.0, np.nan, 3.0])}
    b = {"x": np.nextafter(a["x"], 4.0)}
    b["x"][1] = np.nan
    assert san.differing_samples(a, b) == {"x": 2}
    assert san.differing_samples(a, {"x": a["x"][:2]}) == {"x": 3}


@pytest.mark.parametrize("bug", ["bug_heap_overflow", "bug_signed_overflow"])
def test_the_setup_would_report_a_bug(tmp_path, bug):
    """Negative control: the same build flags and child environment do report a heap overflow
    and a signed overflow, so a clean run above means no report, not no instrumentation."""
    (tmp_path / "bugs.c").write_text(BUGS_C)
    lib = build_shared(tmp_path, extra_sources=(), flags=HOST_FLAGS + san.SANITIZE)
    code = (f"import ctypes; lib = ctypes.CDLL({str(lib)!r}); "
            f"print(lib.{bug}(4 if {bug == 'bug_heap_overflow'} else 1))")
    proc = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True,
                          text=True, timeout=60)
    with pytest.raises(san.SanitizerReport):
        san.check_clean(proc)
    assert any(m in proc.stderr for m in san.REPORT_MARKERS), proc.stderr
