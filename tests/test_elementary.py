"""The simulated world's elementary functions (harness/world/elementary.py and
harness/runners/c/virco_elementary.h): accurate against mpmath, the Python and the C the same
bits, and the only ones the world calls."""

from __future__ import annotations

import ctypes
import math
import re
import subprocess
from pathlib import Path

import mpmath
import numpy as np
import pytest
from scipy import stats

from virco.harness.runners.firmware import HOST_FLAGS
from virco.harness.world import elementary as el

ROOT = Path(__file__).resolve().parents[1]
HEADER = ROOT / "harness" / "runners" / "c" / "virco_elementary.h"

_RNG = np.random.default_rng(11)
#: Arguments per function: the ranges the world uses and both sides of every reduction's seams.
ARGUMENTS = {
    "exp": np.concatenate([_RNG.uniform(-30, 30, 2000), _RNG.uniform(-740, 709, 300),
                           _RNG.uniform(-1e-4, 1e-4, 200), [0.0, 0.5 * math.log(2.0), -745.0]]),
    "log": np.concatenate([np.exp(_RNG.uniform(-700, 700, 1000)), _RNG.uniform(0.6, 1.5, 1200),
                           [1.0, 0.7071067811865476, 0.7071067811865475, 5e-324, 1.7e308]]),
    "sin": np.concatenate([_RNG.uniform(-7, 7, 2000), _RNG.uniform(-1e4, 1e4, 500),
                           _RNG.uniform(-1e-5, 1e-5, 100), [math.pi / 4, 3 * math.pi / 4]]),
    "cos": np.concatenate([_RNG.uniform(-7, 7, 2000), _RNG.uniform(-1e4, 1e4, 500),
                           [0.0, math.pi / 4, 3.0]]),
    "sinh": np.concatenate([_RNG.uniform(-8, 8, 2000), _RNG.uniform(-0.6, 0.6, 500),
                            [0.5, -0.5, 0.49999999999999994]]),
    "cosh": np.concatenate([_RNG.uniform(-8, 8, 2000), [0.0, 1e-8]]),
    "atan": np.concatenate([_RNG.uniform(-4, 4, 2000), _RNG.uniform(-1e3, 1e3, 300),
                            [1.0, 0.2679491924311227, -0.2679491924311228]]),
    "atanh": np.concatenate([_RNG.uniform(-0.999, 0.999, 2000), [0.5, -0.5, 1e-9]]),
}
#: Largest error in ulps of the exact value (measured: exp 1.06, log 2.55, sin 1.53, cos 1.5,
#: sinh 1.70, cosh 1.22, atan 1.91, atanh 1.41).
ULPS = {"exp": 1.2, "log": 2.7, "sin": 1.7, "cos": 1.7, "sinh": 1.9, "cosh": 1.4, "atan": 2.1,
        "atanh": 1.6}


def _ulps(name: str) -> float:
    f, exact = getattr(el, name), getattr(mpmath, name)
    worst = 0.0
    with mpmath.workdps(40):
        for x in ARGUMENTS[name]:
            want = exact(mpmath.mpf(float(x)))
            got = f(float(x))
            worst = max(worst, float(abs(mpmath.mpf(got) - want) / math.ulp(float(want))))
    return worst


@pytest.mark.parametrize("name", sorted(ARGUMENTS))
def test_within_a_few_ulps_of_the_exact_value(name):
    assert _ulps(name) <= ULPS[name]


def test_near_a_zero_of_the_sine_and_cosine_the_error_is_absolute():
    """Next to k pi/2 the reduced argument is x less k times the three parts of pi/2, whose sum
    is pi/2 to 8.5e-32: an absolute error of k times that (measured 1.7e-29 at 100 pi), a
    relative one of up to ~7 ulps at the double nearest pi/2 (cos(pi/2) = 6.1e-17)."""
    with mpmath.workdps(40):
        for x in (math.pi / 2, math.pi, 3 * math.pi / 2, 100 * math.pi):
            k = round(x / (math.pi / 2))
            for f, exact in ((el.sin, mpmath.sin), (el.cos, mpmath.cos)):
                want = exact(mpmath.mpf(x))
                assert abs(mpmath.mpf(f(x)) - want) <= k * 1e-31 + 1.2e-16 * abs(want)


def test_special_values():
    assert math.isnan(el.exp(math.nan)) and el.exp(800.0) == math.inf and el.exp(-800.0) == 0.0
    assert el.log(0.0) == -math.inf and math.isnan(el.log(-1.0)) and el.log(math.inf) == math.inf
    assert math.isnan(el.sin(math.inf)) and math.isnan(el.cos(math.nan))
    assert el.atan2(0.0, 0.0) == 0.0 and el.atan2(1.0, 0.0) == math.pi / 2
    assert el.atan2(1.0, -1.0) == pytest.approx(3 * math.pi / 4, rel=1e-15)
    assert el.atan2(-1.0, -1.0) == pytest.approx(-3 * math.pi / 4, rel=1e-15)
    assert el.atanh(1.0) == math.inf and el.exp(0.0) == 1.0 and el.log(1.0) == 0.0
    # Arrays in, arrays out, element by element the scalar's bits.
    x = ARGUMENTS["sin"][:50]
    assert np.array_equal(el.sin(x), [el.sin(float(v)) for v in x])


def test_the_reductions_constants_are_the_split_values():
    """ln 2 and pi/2 in parts whose products by the reduction's integer are exact."""
    with mpmath.workdps(50):
        assert abs(mpmath.mpf(el._LN2_HI) + el._LN2_LO - mpmath.log(2)) < 1e-25
        assert abs(mpmath.mpf(el._PIO2_1) + el._PIO2_2 + el._PIO2_3 - mpmath.pi / 2) < 1e-30
    for part, free_bits in ((el._LN2_HI, 20), (el._PIO2_1, 20), (el._PIO2_2, 20)):
        mantissa = int(math.frexp(part)[0] * 2**53)
        assert mantissa % 2**free_bits == 0


@pytest.fixture(scope="module")
def c_functions(tmp_path_factory):
    """virco_elementary.h behind a small shared library, with the harness's flags."""
    work = tmp_path_factory.mktemp("elementary")
    src = work / "shim.c"
    src.write_text('#include "virco_elementary.h"\n'
                   "void run(int f, const double *x, const double *y, double *out, int n) {\n"
                   "    int i;\n"
                   "    for (i = 0; i < n; ++i) {\n"
                   "        switch (f) {\n"
                   "        case 0: out[i] = ve_exp(x[i]); break;\n"
                   "        case 1: out[i] = ve_log(x[i]); break;\n"
                   "        case 2: out[i] = ve_sin(x[i]); break;\n"
                   "        case 3: out[i] = ve_cos(x[i]); break;\n"
                   "        case 4: out[i] = ve_sinh(x[i]); break;\n"
                   "        case 5: out[i] = ve_cosh(x[i]); break;\n"
                   "        case 6: out[i] = ve_atan(x[i]); break;\n"
                   "        case 7: out[i] = ve_atanh(x[i]); break;\n"
                   "        default: out[i] = ve_atan2(x[i], y[i]); break;\n"
                   "        }\n    }\n}\n")
    lib = work / "shim.so"
    subprocess.run(["cc", *HOST_FLAGS, "-I", str(HEADER.parent), str(src), "-o", str(lib),
                    "-lm"], check=True, capture_output=True)
    shim = ctypes.CDLL(str(lib))
    ptr = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    shim.run.argtypes = [ctypes.c_int, ptr, ptr, ptr, ctypes.c_int]
    shim.run.restype = None

    def call(f: int, x, y=None):
        x = np.ascontiguousarray(x, dtype=float)
        y = np.ascontiguousarray(np.zeros_like(x) if y is None else y, dtype=float)
        out = np.empty_like(x)
        shim.run(f, x, y, out, x.size)
        return out

    return call


NAMES = ("exp", "log", "sin", "cos", "sinh", "cosh", "atan", "atanh")


@pytest.mark.parametrize("index,name", list(enumerate(NAMES)))
def test_c_and_python_are_the_same_bits(c_functions, index, name):
    x = np.concatenate([ARGUMENTS[name], [math.nan, math.inf, -math.inf, 0.0, -0.0]])
    python = np.asarray(getattr(el, name)(x))
    c = c_functions(index, x)
    assert np.array_equal(python.view(np.uint64), c.view(np.uint64))


def test_c_and_python_atan2_are_the_same_bits(c_functions):
    y = _RNG.uniform(-3, 3, 2000)
    x = np.concatenate([_RNG.uniform(-3, 3, 1996), [0.0, 0.0, -1.0, -1.0]])
    y[-4:] = [1.0, -1.0, 0.0, -0.0]
    assert np.array_equal(np.asarray(el.atan2(y, x)).view(np.uint64),
                          c_functions(8, y, x).view(np.uint64))


def test_gaussian_draws_are_normal_and_a_stream():
    g = el.Gaussian(7)
    z = g.draws(20001)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(z.mean()) < 0.03 and z.std() == pytest.approx(1.0, abs=0.02)
    one_by_one = el.Gaussian(7)
    assert np.array_equal([one_by_one.draw() for _ in range(7)], z[:7])
    state = one_by_one.state
    ahead = one_by_one.draws(5)
    one_by_one.restore(state)
    assert np.array_equal(one_by_one.draws(5), ahead) and np.array_equal(ahead, z[7:12])


#: What the world must not call: the C library's (or numpy's) transcendental functions.
_PYTHON_CALLS = re.compile(r"\b(?:math|np|numpy)\.(?:exp|expm1|log|log1p|log10|log2|sin|cos|"
                           r"tan|sinh|cosh|tanh|atan|atan2|arctan2|arctan|asin|acos|atanh|"
                           r"arctanh|power|pow)\(|\.standard_normal\(|\.normal\(")
_C_CALLS = re.compile(r"(?<![\w.])(?:exp|expm1|log|log1p|log10|sin|cos|tan|sinh|cosh|tanh|atan|"
                      r"atan2|asin|acos|atanh|pow)\(")


def test_the_world_calls_no_library_transcendental():
    """The simulated world (plant, oocyte, camera, coil) and the compiled batch world compute
    their exponentials, logarithms and angles with the functions above alone."""
    for path in sorted((ROOT / "harness" / "world").glob("*.py")):
        if path.name != "elementary.py":
            assert not _PYTHON_CALLS.findall(path.read_text()), path
    batch = (ROOT / "harness" / "runners" / "c" / "virco_batch.c").read_text()
    assert not _C_CALLS.findall(batch)
    assert "-ffp-contract=off" in HOST_FLAGS
