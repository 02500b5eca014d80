"""The harness build under AddressSanitizer and UndefinedBehaviorSanitizer.

The generated folder (with the harness's trajectory entry point) is compiled with
``-fsanitize=address,undefined`` plus ``float-cast-overflow`` (not in ``undefined`` for GCC; the
status word is a real converted to uint32_t), and every report is fatal
(``-fno-sanitize-recover=all``). ctypes loads it into a Python child started with the ASan runtime
preloaded (``LD_PRELOAD``; leak detection off: the interpreter itself keeps memory to exit), which
runs the closed loop and the fuzz inputs. The controller's state is put in ``malloc``'d memory of
exactly ``virco_size()`` bytes, and the trajectory arrays are exact-size numpy buffers, so an
access one byte outside either lands in an ASan red zone.

The child's outputs must also be bit-identical to the ordinary build's: instrumentation must not
change the arithmetic (it would mean undefined behaviour the optimiser exploited).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import in_ci
from virco.codegen.golden import GOLDEN
from virco.harness.world.camera import Camera
from virco.harness.runners.firmware import HOST_FLAGS, WARNING_FLAGS, Firmware, build_shared
from virco.harness.experiments.scenarios import load_unload

SANITIZE = ("-fsanitize=address,undefined", "-fsanitize=float-cast-overflow",
            "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")
FOLDERS = {g.config.real: str(g.path) for g in GOLDEN if g.config.controller == "virco"}
REPORT_MARKERS = ("ERROR: AddressSanitizer", "runtime error:", "SUMMARY: AddressSanitizer",
                  "SUMMARY: UndefinedBehaviorSanitizer", "LeakSanitizer")
OUTPUT_KEYS = ("i", "virtual_input", "position_estimate", "force_estimate", "status")

# The child: closed loop and fuzz trajectories on the sanitized libraries; outputs to an .npz.
CHILD = r"""
import ctypes, json, sys
import numpy as np
from virco.design.device import default_device_path, load_device
from virco.harness.world.camera import Camera
from virco.harness.runners.firmware import Firmware
from virco.harness.experiments.scenarios import load_unload

cfg = json.loads(sys.argv[1])
libc = ctypes.CDLL(None)  # malloc is ASan's: the runtime is preloaded
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
device = load_device(default_device_path())
fuzz = np.load(cfg["fuzz"])
out = {}
for real, folder in cfg["folders"].items():
    fw = Firmware(folder, library=cfg["libs"][real])
    size = fw.size()
    state = libc.malloc(size)
    ctypes.memset(state, 0, size)
    fw._ptr = ctypes.c_void_p(state)  # the state right before an ASan red zone
    trace = load_unload(fw, device, 0.02, camera=Camera(seed=3, latency=1)).trace
    for k in cfg["keys"]:
        out[f"{real}/closed/{k}"] = trace[k]
    xm, xr = fuzz["xm"], fuzz["xr"]
    np.seterr(all="ignore")  # float firmware: numpy's cast of 1e300 to float32 warns
    fw.init(float(xm[0]))                      # init with the first (arbitrary) reading
    whole = fw.run(xm, xr)                     # one C call over the whole trajectory
    for k in cfg["keys"]:
        out[f"{real}/fuzz/{k}"] = whole[k]
    fw.init(float(xr[1]))
    steps = np.array([fw.step(float(a), float(b)) for a, b in zip(xm[:500], xr[:500])])
    out[f"{real}/fuzzstep/i"] = steps
np.savez(cfg["out"], **out)
"""

# Deliberate bugs, to prove a report would be seen: a heap overflow and a signed overflow.
BUGS_C = r"""
#include <stdlib.h>
int bug_heap_overflow(int n) { int *p = malloc(4 * sizeof *p); int r; p[n] = 1; r = p[0]; free(p); return r; }
int bug_signed_overflow(int x) { return x + 2147483647; }
"""


def fuzz_inputs(n: int = 4000, seed: int = 20240614) -> tuple[np.ndarray, np.ndarray]:
    """Arbitrary doubles: NaN (with payloads), infinities, huge, float-overflowing, denormal,
    signed zeros, in-frame physical values and raw random bit patterns, in random order."""
    rng = np.random.default_rng(seed)
    special = np.array([np.nan, -np.nan, np.inf, -np.inf, 1.7976931348623157e308, -1e300,
                        3.5e38, -3.5e38, 5e-324, -5e-324, 1e-40, 1.2e-38, 0.0, -0.0, 1e-3, -1e-3,
                        2e-3, 1e-6, -1e-6, 1.0])
    raw = rng.integers(0, 2**64, size=n, dtype=np.uint64).view(np.float64)
    physical = rng.uniform(-1.2e-3, 1.2e-3, size=n)
    picks = rng.integers(0, 3, size=(2, n))
    cols = []
    for row in picks:
        col = np.where(row == 0, rng.choice(special, size=n), np.where(row == 1, raw, physical))
        cols.append(col)
    return cols[0], cols[1]


def _child_env() -> dict:
    libasan = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True,
                             text=True, check=True).stdout.strip()
    if not os.path.isabs(libasan):
        message = "gcc has no libasan.so (apt-get install libasan8 or gcc's full package)"
        if in_ci():
            pytest.fail(message + " -- CI must run this test, not skip it")
        pytest.skip(message)
    env = dict(os.environ)
    env["LD_PRELOAD"] = libasan
    env["ASAN_OPTIONS"] = "detect_leaks=0:abort_on_error=0:exitcode=23"
    env["UBSAN_OPTIONS"] = "print_stacktrace=1:halt_on_error=1:exitcode=24"
    return env


def _assert_clean(proc: subprocess.CompletedProcess) -> None:
    found = [m for m in REPORT_MARKERS if m in proc.stderr]
    assert proc.returncode == 0 and not found, f"exit {proc.returncode}, {found}\n{proc.stderr}"


@pytest.fixture(scope="module")
def sanitized_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("asan")
    libs = {real: str(build_shared(folder, flags=HOST_FLAGS + WARNING_FLAGS + SANITIZE))
            for real, folder in FOLDERS.items()}
    xm, xr = fuzz_inputs()
    np.savez(tmp / "fuzz.npz", xm=xm, xr=xr)
    cfg = {"folders": FOLDERS, "libs": libs, "fuzz": str(tmp / "fuzz.npz"),
           "out": str(tmp / "out.npz"), "keys": list(OUTPUT_KEYS)}
    proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(cfg)], env=_child_env(),
                          capture_output=True, text=True, timeout=300)
    _assert_clean(proc)
    return dict(np.load(tmp / "out.npz")), (xm, xr)


def _bits(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def test_closed_loop_and_fuzz_run_clean_under_asan_and_ubsan(sanitized_run):
    out, (xm, _) = sanitized_run
    for real in FOLDERS:
        assert out[f"{real}/closed/i"].size == 5701
        assert out[f"{real}/fuzz/i"].size == xm.size
    # The fuzz really reached the extremes it is meant to exercise.
    assert np.isnan(xm).any() and np.isinf(xm).any() and (np.abs(xm) > 1e300).any()
    assert ((xm != 0) & (np.abs(xm) < 2.3e-308)).any()


def test_sanitized_build_computes_the_same_bits(sanitized_run, default_device):
    out, (xm, xr) = sanitized_run
    for real, folder in FOLDERS.items():
        fw = Firmware(folder)
        trace = load_unload(fw, default_device, 0.02, camera=Camera(seed=3, latency=1)).trace
        fw.init(float(xm[0]))
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 -> float32 is inf
            whole = fw.run(xm, xr)
        fw.init(float(xr[1]))
        steps = np.array([fw.step(float(a), float(b)) for a, b in zip(xm[:500], xr[:500])])
        for k in OUTPUT_KEYS:
            # Exact, NaN payloads included: same source, same -O2, same SSE arithmetic.
            np.testing.assert_array_equal(_bits(out[f"{real}/closed/{k}"]), _bits(trace[k]))
            np.testing.assert_array_equal(_bits(out[f"{real}/fuzz/{k}"]), _bits(whole[k]))
        np.testing.assert_array_equal(_bits(out[f"{real}/fuzzstep/i"]), _bits(steps))


@pytest.mark.parametrize("bug", ["bug_heap_overflow", "bug_signed_overflow"])
def test_the_setup_would_report_a_bug(tmp_path, bug):
    """Negative control: the same build flags and child environment do report a heap overflow
    and a signed overflow, so a clean run above means no report, not no instrumentation."""
    (tmp_path / "bugs.c").write_text(BUGS_C)
    lib = build_shared(tmp_path, extra_sources=(), flags=HOST_FLAGS + SANITIZE)
    code = (f"import ctypes; lib = ctypes.CDLL({str(lib)!r}); "
            f"print(lib.{bug}(4 if {bug == 'bug_heap_overflow'} else 1))")
    proc = subprocess.run([sys.executable, "-c", code], env=_child_env(), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode != 0
    assert any(m in proc.stderr for m in REPORT_MARKERS), proc.stderr

