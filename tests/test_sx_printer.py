"""The typed printer of the numeric core (codegen/sx_printer.py) computes what CasADi computes.

Random SX functions made of every operation the printer knows (arithmetic, comparisons, logic,
nested if_else, a condition shared by many selects so that the printer branches on it) are
printed, compiled and compared with CasADi's own C (and, in double, its own evaluation) on random
inputs including NaN, +-inf and signed zeros, in double and in float. Tolerance: none (the printer
neither reorders nor re-associates arithmetic); only the sign of a zero may differ (a select
instead of CasADi's ``(c?a:0)+(!c?b:0)``).
"""

from __future__ import annotations

import ctypes
import subprocess

import casadi as ca
import numpy as np
import pytest

from virco.codegen.sx_printer import UnsupportedOperation, print_function
from virco.harness.runners.firmware import WARNING_FLAGS

N_IN = 4


def random_function(seed: int) -> ca.Function:
    rng = np.random.default_rng(seed)
    x = ca.SX.sym("x", N_IN)
    pool = [x[i] for i in range(N_IN)] + [ca.SX(float(v)) for v in (0.5, -2.0, 3.0)]
    conds = []
    for _ in range(40):
        a, b = (pool[j] for j in rng.integers(0, len(pool), 2))
        kind = rng.integers(0, 6)
        if kind == 0:
            pool.append([a + b, a - b, a * b, a / (b * b + 1.0), -a][rng.integers(0, 5)])
        elif kind == 1:
            conds.append([a < b, a <= b, a == b, a != b][rng.integers(0, 4)])
        elif kind == 2 and len(conds) >= 2:
            c, d = (conds[j] for j in rng.integers(0, len(conds), 2))
            conds.append([ca.logic_and(c, d), ca.logic_or(c, d),
                          ca.logic_not(c)][rng.integers(0, 3)])
        elif kind >= 3 and conds:
            pool.append(ca.if_else(conds[rng.integers(0, len(conds))], a, b))
    # One condition tested by many selects (the printer branches on it), as the fault latch is.
    latch = conds[0] if conds else x[0] > 0
    frozen = [ca.if_else(latch, x[i], pool[-1 - i]) for i in range(N_IN)]
    outs = ca.vertcat(*pool[-6:], *frozen, ca.if_else(conds[-1], 1.0, 0.0) if conds else 0.0)
    return ca.Function(f"f{seed}", [x], [outs], ["x"], ["y"])


def _build(source: str, name: str, real: str, tmp_path) -> ctypes.CDLL:
    src = tmp_path / f"{name}.c"
    src.write_text(source)
    lib = tmp_path / f"{name}.so"
    extra = ["-Wdouble-promotion", "-Wfloat-conversion"] if real == "float" else []
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", *WARNING_FLAGS, *extra,
                    str(src), "-o", str(lib)], check=True, capture_output=True, text=True)
    return ctypes.CDLL(str(lib))


_RUN = ("void run(const virco_real_t *x, virco_real_t *y)\n{\n"
        "    const virco_real_t *arg[1];\n    virco_real_t *res[1];\n"
        "    arg[0] = x;\n    res[0] = y;\n    (void)%s(arg, res, 0, 0);\n}\n")


def compile_function(f: ca.Function, real: str, tmp_path) -> ctypes.CDLL:
    """The printed function with a ``run(x, y)`` entry point."""
    ctype = "double" if real == "double" else "float"
    return _build(f"#include <stdint.h>\ntypedef {ctype} virco_real_t;\n"
                  + print_function(f, "core", real)
                  + _RUN % "core", f"{f.name()}_{real}", real, tmp_path)


def compile_with_casadi(f: ca.Function, real: str, tmp_path) -> ctypes.CDLL:
    """CasADi's own C of f (the oracle), same entry point; built without the warning flags
    CasADi's text does not meet."""
    ctype = "double" if real == "double" else "float"
    gen = ca.CodeGenerator("oracle", {"casadi_real": ctype, "casadi_int": "int",
                                      "with_header": False, "main": False})
    gen.add(f)
    src = tmp_path / f"oracle_{f.name()}_{real}.c"
    src.write_text(gen.dump() + f"typedef {ctype} virco_real_t;\n"
                   + _RUN.replace("(arg, res, 0, 0)", "(arg, res, 0, 0, 0)") % f.name())
    lib = tmp_path / f"oracle_{f.name()}_{real}.so"
    subprocess.run(["cc", "-std=c99", "-O2", "-shared", "-fPIC", str(src), "-o", str(lib),
                    "-lm"], check=True, capture_output=True, text=True)
    return ctypes.CDLL(str(lib))


def inputs(rng, n: int) -> np.ndarray:
    x = rng.normal(0.0, 2.0, (n, N_IN))
    special = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 0.5, -2.0, 3.0])
    mask = rng.random((n, N_IN)) < 0.15
    x[mask] = rng.choice(special, mask.sum())
    return x


def call(lib, x: np.ndarray, n_out: int) -> np.ndarray:
    y = np.empty(n_out, x.dtype)
    lib.run(x.ctypes.data_as(ctypes.c_void_p), y.ctypes.data_as(ctypes.c_void_p))
    return y


def equal(y: np.ndarray, want: np.ndarray) -> bool:
    return bool(np.all((np.isnan(y) & np.isnan(want)) | (y == want)))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("real", ["double", "float"])
def test_printed_code_equals_casadi(seed, real, tmp_path):
    f = random_function(seed)
    lib, oracle = compile_function(f, real, tmp_path), compile_with_casadi(f, real, tmp_path)
    dtype = np.float64 if real == "double" else np.float32
    n_out = f.nnz_out(0)
    for x in inputs(np.random.default_rng(100 + seed), 300).astype(dtype):
        y = call(lib, x, n_out)
        assert equal(y, call(oracle, x, n_out)), (x, y)
        if real == "double":  # and CasADi's own evaluation
            assert equal(y, np.array(f(x)).ravel()), (x, y)


def test_outputs_may_alias_inputs(tmp_path):
    x = ca.SX.sym("x", 3)
    y = ca.vertcat(x[2], x[0] + x[1], ca.if_else(x[0] < x[1], x[1], x[0]))
    f = ca.Function("swap", [x], [y], ["x"], ["y"])
    lib = compile_function(f, "double", tmp_path)
    buf = np.array([1.0, 2.0, 3.0])
    lib.run(buf.ctypes.data_as(ctypes.c_void_p), buf.ctypes.data_as(ctypes.c_void_p))
    assert buf.tolist() == [3.0, 3.0, 2.0]


def test_branches_on_a_condition_many_selects_share(tmp_path):
    text = print_function(random_function(0), "core", "double")
    assert "  if (" in text
    assert "casadi" not in text.split("*/", 1)[1] and "?:0" not in text.replace(" ", "")


def test_integer_outputs_are_computed_as_integers(tmp_path):
    x = ca.SX.sym("x", 2)
    bits = (ca.if_else(x[0] > x[1], 1, 0) + ca.if_else(x[0] > 0, 0, 2)
            + ca.if_else(ca.logic_and(x[1] < 1, x[0] != x[0]), 8, 0))
    f = ca.Function("bits", [x], [x[0] * x[1], bits], ["x"], ["y", "status"])
    text = print_function(f, "core", "double", int_outputs=("status",))
    assert "ires[0][0] = " in text and "res[1]" not in text
    lib = _build("#include <stdint.h>\ntypedef double virco_real_t;\n" + text
                 + "int run(const double *x, double *y)\n{\n    const double *arg[1];\n"
                   "    double *res[1];\n    int32_t s = -1;\n    int32_t *ires[1];\n"
                   "    arg[0] = x;\n    res[0] = y;\n    ires[0] = &s;\n"
                   "    (void)core(arg, res, 0, ires);\n    return s;\n}\n",
                 "bits", "double", tmp_path)
    for v in inputs(np.random.default_rng(1), 200):
        xv = np.ascontiguousarray(v[:2])
        y = np.empty(1)
        s = lib.run(xv.ctypes.data_as(ctypes.c_void_p), y.ctypes.data_as(ctypes.c_void_p))
        want = f(xv)
        assert s == float(want[1]) and equal(y, np.array(want[0]).ravel())
    with pytest.raises(UnsupportedOperation, match="not provably an integer"):
        print_function(f, "core", "double", int_outputs=("y",))


def test_integer_inputs_and_outputs_have_arrays_of_their_own(tmp_path):
    """Integer state in, counts and a status word out, each through its own int32 array: a
    second integer output cannot write past the first, and counts beyond 2**24 stay exact."""
    x = ca.SX.sym("x")
    n = ca.SX.sym("n", 2)
    lim = ca.SX.sym("lim")
    counts = ca.vertcat(ca.if_else(n[0] >= lim, lim, n[0] + 1), ca.if_else(x > 0, 0, n[1] + 1))
    status = ca.if_else(n[0] >= lim, 4, 0) + ca.if_else(x > 0, 1, 0)
    f = ca.Function("counts", [x, n, lim], [x * 2, counts, status],
                    ["x", "n", "lim"], ["y", "n_next", "status"])
    text = print_function(f, "core", "float", int_outputs=("n_next", "status"),
                          int_inputs=("n", "lim"))
    assert "iarg[0][1]" in text and "ires[1][0] = " in text and "ires[0][1] = " in text
    lib = _build("#include <stdint.h>\ntypedef float virco_real_t;\n" + text
                 + "void run(float x, int32_t *n, int32_t lim, float *y, int32_t *out)\n{\n"
                   "    const float *arg[1];\n    float *res[1];\n    const int32_t *iarg[2];\n"
                   "    int32_t *ires[2];\n    arg[0] = &x;\n    res[0] = y;\n"
                   "    iarg[0] = n;\n    iarg[1] = &lim;\n    ires[0] = n;\n"
                   "    ires[1] = &out[0];\n    (void)core(arg, res, iarg, ires);\n}\n",
                 "counts", "float", tmp_path)
    lib.run.argtypes = [ctypes.c_float, ctypes.c_void_p, ctypes.c_int32, ctypes.c_void_p,
                        ctypes.c_void_p]
    for n0, n1, lim_v, xv in [(2 ** 24 + 1, 7, 2 ** 30, -1.0), (2 ** 30, 0, 2 ** 30, 1.0),
                              (5, 2 ** 29, 3, -2.0)]:
        state = np.array([n0, n1], dtype=np.int32)
        out = np.array([-1, 12345], dtype=np.int32)  # out[1]: a guard after the status word
        y = np.zeros(1, dtype=np.float32)
        lib.run(xv, state.ctypes.data, lim_v, y.ctypes.data, out.ctypes.data)
        want_n0 = lim_v if n0 >= lim_v else n0 + 1
        want_n1 = 0 if xv > 0 else n1 + 1
        assert state.tolist() == [want_n0, want_n1]
        assert out.tolist() == [(4 if n0 >= lim_v else 0) + (1 if xv > 0 else 0), 12345]


def test_unknown_operations_are_refused():
    x = ca.SX.sym("x")
    with pytest.raises(UnsupportedOperation, match="OP_SIN"):
        print_function(ca.Function("s", [x], [ca.sin(x)]), "core", "double")
