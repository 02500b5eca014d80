"""Generated firmware under AddressSanitizer and UndefinedBehaviorSanitizer, in closed loop.

Each folder (with the harness's trajectory entry point) is compiled with
``-fsanitize=address,undefined`` plus ``float-cast-overflow`` (not in ``undefined`` for GCC; the
status word is a real converted to uint32_t), and every report is fatal
(``-fno-sanitize-recover=all``). ctypes loads it into a Python child started with the ASan runtime
preloaded (``LD_PRELOAD``; leak detection off: the interpreter itself keeps memory to exit), which
runs the paper's load-unload test in closed loop and arbitrary (fuzz) inputs. The controller's
state is put in ``malloc``'d memory of exactly ``virco_size()`` bytes, and the trajectory arrays
are exact-size numpy buffers, so an access one byte outside either lands in an ASan red zone.

The child's outputs must also be bit-identical to the ordinary build's (:func:`reference_run`):
instrumentation must not change the arithmetic (it would mean undefined behaviour the optimiser
exploited). ``virco build`` runs this as its ``sanitizers`` check; ``tests/test_sanitizers.py``
on the checked-in folders. (It is part of the factory build, not of :mod:`virco.harness`: it
combines a runner, the sanitized build, with an experiment, the load-unload test.)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .harness.runners.firmware import HOST_FLAGS, WARNING_FLAGS, Firmware, build_shared

__all__ = ["SANITIZE", "REPORT_MARKERS", "OUTPUT_KEYS", "K_OO", "SanitizerUnavailable",
           "SanitizerReport", "fuzz_inputs", "child_env", "sanitized_run", "reference_run",
           "differing_samples"]

SANITIZE = ("-fsanitize=address,undefined", "-fsanitize=float-cast-overflow",
            "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g")
REPORT_MARKERS = ("ERROR: AddressSanitizer", "runtime error:", "SUMMARY: AddressSanitizer",
                  "SUMMARY: UndefinedBehaviorSanitizer", "LeakSanitizer")
OUTPUT_KEYS = ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf",
               "status")
#: Oocyte stiffness of the closed loop [N/m], and its camera (seed, latency in frames).
K_OO = 0.02
CAMERA = (3, 1)
#: Steps also driven one call each (``virco_step`` through ctypes), not only in one run call.
STEP_CALLS = 500


class SanitizerUnavailable(RuntimeError):
    """The C compiler has no ASan runtime: the check cannot run (the message says why)."""


class SanitizerReport(RuntimeError):
    """The sanitized child reported an error (the message holds its output)."""


# The child: closed loop and fuzz trajectories on the sanitized libraries; outputs to an .npz.
_CHILD = r"""
import ctypes, json, sys
import numpy as np
from virco.design.device import load_device
from virco.harness.experiments.scenarios import load_unload
from virco.harness.runners.firmware import Firmware
from virco.harness.world.camera import Camera

cfg = json.loads(sys.argv[1])
libc = ctypes.CDLL(None)  # malloc is ASan's: the runtime is preloaded
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
device = load_device(cfg["device"])
fuzz = np.load(cfg["fuzz"])
out = {}
for real, folder in cfg["folders"].items():
    fw = Firmware(folder, library=cfg["libs"][real])
    size = fw.size()
    state = libc.malloc(size)
    ctypes.memset(state, 0, size)
    fw._ptr = ctypes.c_void_p(state)  # the state right before an ASan red zone
    seed, latency = cfg["camera"]
    trace = load_unload(fw, device, cfg["K_Oo"], camera=Camera(seed=seed, latency=latency)).trace
    for k in cfg["keys"]:
        out[f"{real}/closed/{k}"] = trace[k]
    xm, xr = fuzz["xm"], fuzz["xr"]
    np.seterr(all="ignore")  # float firmware: numpy's cast of 1e300 to float32 warns
    fw.init(float(xm[0]))                      # init with the first (arbitrary) reading
    whole = fw.run(xm, xr)                     # one C call over the whole trajectory
    for k in cfg["keys"]:
        out[f"{real}/fuzz/{k}"] = whole[k]
    fw.init(float(xr[1]))
    n = cfg["step_calls"]
    steps = np.array([fw.step(float(a), float(b)) for a, b in zip(xm[:n], xr[:n])])
    out[f"{real}/fuzzstep/i"] = steps
np.savez(cfg["out"], **out)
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


def child_env() -> dict:
    """The environment of a child with the ASan runtime preloaded.

    Raises
    ------
    SanitizerUnavailable
        If the C compiler has no ``libasan.so``.
    """
    cc = os.environ.get("CC", "cc")
    try:
        libasan = subprocess.run([cc, "-print-file-name=libasan.so"], capture_output=True,
                                 text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SanitizerUnavailable(f"{cc} cannot be asked for its ASan runtime: {exc}") from None
    if not os.path.isabs(libasan):
        raise SanitizerUnavailable(f"{cc} has no libasan.so (apt-get install libasan8 or gcc's "
                                   f"full package)")
    env = dict(os.environ)
    env["LD_PRELOAD"] = libasan
    env["ASAN_OPTIONS"] = "detect_leaks=0:abort_on_error=0:exitcode=23"
    env["UBSAN_OPTIONS"] = "print_stacktrace=1:halt_on_error=1:exitcode=24"
    return env


def check_clean(proc: subprocess.CompletedProcess) -> None:
    """Raise :class:`SanitizerReport` unless the child exited 0 with no sanitizer output."""
    found = [m for m in REPORT_MARKERS if m in proc.stderr]
    if proc.returncode != 0 or found:
        raise SanitizerReport(f"exit status {proc.returncode}, {', '.join(found) or 'no report'}"
                              f"\n{proc.stderr[-4000:]}")


def sanitized_run(folders: Mapping[str, str | Path], device_file: str | Path,
                  fuzz: tuple[np.ndarray, np.ndarray] | None = None,
                  timeout: float = 300.0) -> dict:
    """Build each folder (real type -> path) sanitized and run the closed loop and the fuzz
    inputs on it in a child process; returns its outputs, keyed ``'{real}/{run}/{output}'``
    (runs ``closed``, ``fuzz``, ``fuzzstep``).

    Raises
    ------
    SanitizerUnavailable, SanitizerReport
    virco.harness.runners.firmware.BuildError
        If a folder does not compile with the sanitizers.
    """
    env = child_env()
    libs = {real: str(build_shared(folder, flags=HOST_FLAGS + WARNING_FLAGS + SANITIZE))
            for real, folder in folders.items()}
    xm, xr = fuzz if fuzz is not None else fuzz_inputs()
    with tempfile.TemporaryDirectory(prefix="virco-asan-") as tmp:
        np.savez(Path(tmp) / "fuzz.npz", xm=xm, xr=xr)
        cfg = {"folders": {r: str(f) for r, f in folders.items()}, "libs": libs,
               "device": str(device_file), "fuzz": str(Path(tmp) / "fuzz.npz"),
               "out": str(Path(tmp) / "out.npz"), "keys": list(OUTPUT_KEYS), "K_Oo": K_OO,
               "camera": list(CAMERA), "step_calls": STEP_CALLS}
        proc = subprocess.run([sys.executable, "-c", _CHILD, json.dumps(cfg)], env=env,
                              capture_output=True, text=True, timeout=timeout)
        check_clean(proc)
        return dict(np.load(str(cfg["out"])))


def reference_run(folders: Mapping[str, str | Path], device,
                  fuzz: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """The same runs as :func:`sanitized_run` on the ordinary (uninstrumented) builds,
    in this process."""
    from .harness.experiments.scenarios import load_unload
    from .harness.world.camera import Camera

    xm, xr = fuzz if fuzz is not None else fuzz_inputs()
    out = {}
    for real, folder in folders.items():
        fw = Firmware(folder)
        trace = load_unload(fw, device, K_OO, camera=Camera(seed=CAMERA[0],
                                                            latency=CAMERA[1])).trace
        fw.init(float(xm[0]))
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 -> float32 is inf
            whole = fw.run(xm, xr)
        fw.init(float(xr[1]))
        steps = np.array([fw.step(float(a), float(b))
                          for a, b in zip(xm[:STEP_CALLS], xr[:STEP_CALLS])])
        for k in OUTPUT_KEYS:
            out[f"{real}/closed/{k}"] = trace[k]
            out[f"{real}/fuzz/{k}"] = whole[k]
        out[f"{real}/fuzzstep/i"] = steps
    return out


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def differing_samples(a: dict, b: dict) -> dict[str, int]:
    """Per key of ``a``: samples whose bits differ in ``b`` (NaN payloads included)."""
    out = {}
    for k in sorted(a):
        x, y = _bits(a[k]), _bits(b[k])
        out[k] = max(x.size, y.size) if x.size != y.size else int(np.count_nonzero(x != y))
    return out
