"""Processor-in-the-loop: the float firmware on an emulated Cortex-M4F (QEMU mps2-an386).

A closed-loop run of the host build (the paper's load/unload on a 0.02 N/m oocyte, noisy seeded
camera) is recorded; the target replays its measurements and references. Because the host build
computes exactly what ran in that loop, the target's outputs being bit-identical to it means the
target ran the same closed loop, which is then held to the float bound against the float64
reference closing the loop with the same camera (``test_float_precision.py``).
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import require_tool
from test_float_precision import POSITION_BOUND, RMS_BOUND, current_bound
from virco.sanitizers import fuzz_inputs
from virco.codegen.golden import GOLDEN
from virco.harness.runners import pil
from virco.harness.world.camera import Camera
from virco.harness.runners.firmware import Firmware
from virco.harness.reference import ReferenceController
from virco.harness.experiments.scenarios import load_unload
from virco.harness.runners.target import BUDGET, cross_build

FLOAT = next(g.path for g in GOLDEN if g.config.real == "float" and g.config.controller == "virco")


@pytest.fixture(scope="module")
def image(tmp_path_factory):
    require_tool("arm-none-eabi-gcc")
    require_tool("qemu-system-arm")
    return pil.build_image(FLOAT, tmp_path_factory.mktemp("pil"))


@pytest.fixture(scope="module")
def recorded(default_device):
    """The host float build (-ffp-contract=off) and the reference, each closing the loop."""
    host = Firmware(FLOAT, library=pil.host_library(FLOAT))
    run = load_unload(host, default_device, 0.02, camera=Camera(seed=5, latency=1))
    ref = load_unload(ReferenceController(default_device), default_device, 0.02,
                      camera=Camera(seed=5, latency=1))
    return host, run, ref


@pytest.fixture(scope="module")
def target_run(image, recorded):
    _, run, _ = recorded
    return pil.run_image(image, run.trace["x_meas"], run.trace["x_ref"], "float")


@pytest.mark.slow
def test_target_is_bit_identical_to_the_host_build(recorded, target_run):
    host, run, _ = recorded
    xm, xr = run.trace["x_meas"], run.trace["x_ref"]
    assert target_run.steps == len(xm) == 5701
    host.init(xm[0])
    replay = host.run(xm, xr)
    # Exact equality of every bit, for every output of every step: no tolerance.
    assert pil.bit_identical(target_run.outputs, replay, "float") == dict.fromkeys(
        (*pil.OUTPUTS, "status"), 0)
    # ... and so to the closed loop itself (the replay reproduces it exactly on the host).
    assert pil.bit_identical(target_run.outputs, run.trace, "float")["i"] == 0
    print(f"QEMU: {target_run.steps} steps in {target_run.seconds:.3f} s")


@pytest.mark.slow
def test_target_matches_host_on_arbitrary_inputs(image):
    """NaN (with payloads), infinities, float-overflowing values, denormals and jumps: the
    target's VFP and the host's SSE take the same paths and round alike, bit for bit (no
    flush-to-zero or default-NaN mode differs between them where it reaches an output)."""
    xm, xr = fuzz_inputs(2000, seed=77)
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 -> float32 is inf, as in C
        run = pil.run_image(image, xm, xr, "float")
        host = Firmware(FLOAT, library=pil.host_library(FLOAT))
        host.init(xm[0])
        want = host.run(xm, xr)
    assert pil.bit_identical(run.outputs, want, "float") == dict.fromkeys(
        (*pil.OUTPUTS, "status"), 0)


@pytest.mark.slow
def test_target_closed_loop_is_within_the_float_bound(default_device, recorded, target_run):
    _, run, ref = recorded
    out, want = target_run.outputs, ref.trace
    di = np.max(np.abs(out["i"] - want["i"]))
    dx = np.max(np.abs(out["position_estimate"] - want["position_estimate"]))
    print(f"target vs double reference: |di| {di:.2e} A, |dx_hat| {dx:.2e} m")
    assert di <= current_bound(default_device)
    assert dx <= POSITION_BOUND
    assert np.max(np.abs(out["i"])) <= default_device.i_max
    assert run.figures["rms_error"] <= RMS_BOUND and not run.figures["lost"]


@pytest.mark.slow
def test_target_state_and_stack_agree_with_the_static_report(target_run):
    """sizeof(virco_t) on the emulated target equals the cross build's figure, and the stack
    virco_step really used (painted below the caller, deepest over all 5701 steps) is at most
    the static -fstack-usage figure and under the 100 B budget."""
    report = cross_build(FLOAT)
    assert target_run.state_bytes == report["ram"]["state_bytes"]
    static = report["stack"]["virco_step"]["bytes"]
    assert 0 < target_run.step_stack_bytes <= static <= BUDGET["step_stack"]
    print(f"step stack: {target_run.step_stack_bytes} B used, {static} B static")


@pytest.mark.slow
def test_instructions_per_step(image, recorded):
    """Instructions from entry to return of virco_step, counted in QEMU's execution trace, lie
    between the shortest and the longest path through the function's control-flow graph, found
    from its disassembly without running it (the graph has no loop: every step is bounded)."""
    _, run, _ = recorded
    n = 60
    counts = pil.count_instructions(image, run.trace["x_meas"][:n], run.trace["x_ref"][:n],
                                    "float")
    paths = pil.static_path_lengths(image, "virco_step")
    assert counts.shape == (n,)
    assert paths["calls"] == [], "a float step calls no helper"
    # The input guard, once for the reading and once for the reference, counted in the paths.
    assert paths["callees"] == ["virco_finite", "virco_finite"]
    assert paths["shortest"] <= counts.min() and counts.max() <= paths["longest"]
    print(f"instructions per step: mean {counts.mean():.1f}, min {counts.min()}, "
          f"max {counts.max()}; paths {paths['shortest']}..{paths['longest']} of "
          f"{paths['instructions']} instructions")


@pytest.mark.slow
def test_instruction_count_sees_the_rejection_path(image):
    """NaN, infinities and out-of-frame readings take other paths than valid ones: the counter
    distinguishes them (a counter stuck on one value would not), and stays within the bounds."""
    xm = np.array([1e-6, np.nan, 1.0, np.inf, 2e-6])
    xr = np.array([1e-6, 1e-6, np.nan, -np.inf, 2e-6])
    counts = pil.count_instructions(image, xm, xr, "float")
    paths = pil.static_path_lengths(image, "virco_step")
    assert len(set(counts.tolist())) > 1
    assert paths["shortest"] <= counts.min() and counts.max() <= paths["longest"]
