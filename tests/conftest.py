"""Shared fixtures and the golden-file update switch."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from virco.design.device import default_device_path, load_device


#: The quick loop's marker expression (the README's "Tests": python -m pytest -q -m "not slow").
QUICK_LOOP = "not slow"


def pytest_xdist_auto_num_workers(config):
    """Worker processes of ``-n auto`` (pyproject.toml's addopts): one per core for the quick
    loop over the whole of ``tests/``, whose tests are many and short; none (this process alone)
    for any other run: the full suite, whose whole builds and timed concurrency want the cores
    to themselves, and a run of a few files or tests, which workers would only slow down."""
    whole = getattr(config, "args_source", None) is pytest.Config.ArgsSource.TESTPATHS
    if config.getoption("markexpr", "") != QUICK_LOOP or not whole:
        return 0
    return os.cpu_count() or 1


def pytest_addoption(parser):
    parser.addoption("--update-golden", action="store_true", default=False,
                     help="rewrite the checked-in generated firmware under firmware_c/ "
                          "instead of comparing against it")


@pytest.fixture(scope="session")
def update_golden(request) -> bool:
    return bool(request.config.getoption("--update-golden"))


@pytest.fixture(scope="session")
def default_device():
    return load_device(default_device_path())


#: The reference design of docs/design.md's K_i table and noise figure: the default device at
#: K_i = 1e5 A/(m*s). (The default device's own K_i is 7e4; see docs/design.md.)
K_I_1E5 = 1.0e5


@pytest.fixture(scope="session")
def device_ki_1e5(default_device):
    return default_device.with_overrides(K_i=K_I_1E5)


def live(x: float, k: int) -> float:
    """A live camera's reading of a still indenter at x: it changes every frame."""
    return x + 1e-9 * (k % 2)


def settle(fw, n: int, x: float):
    """Initialise at x and hold the indenter still there for n samples, read by a live camera;
    the readings and currents of the run."""
    fw.init(x)
    readings = [live(x, k) for k in range(n)]
    return readings, [fw.step(r, x) for r in readings]


def hold_current(device, currents, readings, start: float) -> float:
    """The hold current the safe state starts from, computed here from its rule (docs/firmware.md,
    "Safe state"): an average over time, time constant hold_tau, of the currents of the samples
    whose reading differed from the one before (``start``: the reading at init), each weighted
    by the samples since the change before it (at most hold_tau/Ts); the first change after
    init, which ends no measured interval, teaches nothing."""
    beta = min(1.0, device.Ts / device.hold_tau)
    hold, last, since = 0.0, start, None  # since: samples since the last change (None: none yet)
    for i, x in zip(currents, readings):
        if not np.isfinite(x):
            continue
        if x != last:
            if since is not None:
                hold += beta * min(float(since + 1), 1.0 / beta) * (i - hold)
            since = 0
        elif since is not None:
            since += 1
        last = x
    return hold


def safe_currents(device, hold: float, forces) -> np.ndarray:
    """The currents of the safe state entered with this hold current, one per sample, given the
    ES-LKF's force F_Oo [N] held before each (``forces``): a ramp to -i_retract over
    retract_ramp, then -i_retract; the ramp ends after the sample at which the force on the
    oocyte, -F_Oo, is below F_free (nothing held back)."""
    n_ramp = max(1, round(device.retract_ramp / device.Ts))
    out, n_safe = [], 0
    for f in forces:
        out.append(hold + (-device.i_retract - hold) * (min(n_safe, n_ramp) * (1.0 / n_ramp)))
        n_safe = n_ramp if -f < device.F_free else min(n_safe + 1, n_ramp)
    return np.array(out)


def build_wheel(out: Path) -> Path:
    """The wheel of the checkout, built into ``out`` from a clean copy of its sources
    (setuptools would reuse a stale build/ of the checkout); skips without a package index
    for the build backend on a user's machine, fails in CI."""
    root = Path(__file__).resolve().parent.parent
    src = out / "src"
    shutil.copytree(root, src, ignore=shutil.ignore_patterns(
        ".git", "build", "dist", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
        "out"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                           "--disable-pip-version-check", "-w", str(out), str(src)],
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        message = f"pip wheel failed (no package index for the build backend?): {proc.stderr}"
        if in_ci():
            pytest.fail(message)
        pytest.skip(message)
    shutil.rmtree(src)
    (wheel,) = out.glob("virco-*.whl")
    return wheel


def in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def require_tool(name: str) -> str:
    """Path of a system tool; skip without it on a user's machine, fail in CI."""
    path = shutil.which(name)
    if path is None:
        message = f"{name} not found on PATH (apt-get install it; .ci/run does)"
        if in_ci():
            pytest.fail(message + " -- CI must run this test, not skip it")
        pytest.skip(message)
    return path


@pytest.fixture(scope="session")
def make_firmware(tmp_path_factory, default_device):
    """``make_firmware(real='double', **overrides)`` -> a loaded :class:`Firmware`, cached."""
    from virco.codegen.config import CoreConfig, FirmwareConfig
    from virco.codegen.generate import generate
    from virco.harness.runners.firmware import Firmware

    cache = {}

    def make(real: str = "double", controller: str = "virco", **overrides):
        key = (real, controller, tuple(sorted(overrides.items())))
        if key not in cache:
            device = default_device.with_overrides(**overrides) if overrides else default_device
            folder = tmp_path_factory.mktemp("fw")
            generate(device, folder / "out", FirmwareConfig(CoreConfig(real), controller))
            cache[key] = (device, folder / "out")
        device, path = cache[key]
        return device, Firmware(path)

    return make
