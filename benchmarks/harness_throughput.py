"""Figure 3: closed-loop steps per second of the harness, three ways, against the hand-written step.

* naive: one ctypes call to ``virco_step`` per sample, the plant (harness/world/plant.py, elastic
  oocyte, exact integrator) in Python;
* one call per trajectory: the open-loop trajectory API (``Firmware.run``: C loop over a
  recorded input, four accessors per step), and a closed-loop trial in C on the realistic plant
  (``virco_batch_trace``), both in this process;
* batched Monte Carlo: ``virco sweep``'s path (:func:`virco.harness.runners.batch.run_parallel`),
the
  realistic plant (elastic, Hertz, viscoelastic drawn per trial), every core.

The baseline is the hand-written controller's closed-loop C step on a linear plant
(:mod:`benchmarks.host_step`), timed between the Monte Carlo rounds. The figure is the Monte
Carlo's marginal cost per simulated step per core: the batch run of one round's trials in this
process (one core; the library loaded, no process start), over the hand-written step, the median
over rounds. The batch is timed in CPU time of the thread that runs it (``time.thread_time``):
a batch lasts 0.1 s or more, and on a shared machine its wall time also counts the time other
processes hold the core, which the baseline's median over sub-millisecond rounds leaves out;
CPU time is the core's own cost of the batch, on the same footing as the baseline. The same
trials split over every core (``run_parallel``) give the throughput, in wall time.
``valgrind --tool=callgrind``, when installed, adds the instructions per simulated step of each
oocyte model (``benchmarks/c/batch_count.c``: one ``virco_batch_run`` call, as ``virco sweep``
makes it) beside the hand-written step's, which do not drift.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

from virco.codegen.golden import FIRMWARE_DIR
from virco.design.device import default_device_path, load_device
from virco.harness.experiments import monte_carlo
from virco.harness.runners import batch
from virco.harness.runners.firmware import Firmware
from virco.harness.world.oocyte import ElasticOocyte
from virco.harness.world.plant import Indenter

from . import host_step

__all__ = ["ThroughputFigures", "measure"]

FOLDER = FIRMWARE_DIR / "eggsense_table1"
_COUNT_C = Path(__file__).resolve().parent / "c" / "batch_count.c"


@dataclasses.dataclass
class ThroughputFigures:
    """Steps per second of each path, and the Monte Carlo cost against the hand step."""

    steps_per_s: dict[str, float]
    hand_ns: float
    mc_ns: float          # per step, wall, on `jobs` processes
    ratio: float          # per core: core_ns / hand_ns, median over rounds
    ratio_spread: tuple[float, float]
    trials: int
    jobs: int
    core_ns: float = 0.0  # per step on one core, CPU time (the marginal cost)
    model_ns: dict = dataclasses.field(default_factory=dict)  # per core, by oocyte model
    #: callgrind instructions per simulated step, by oocyte model, and the hand step's (or empty)
    model_instructions: dict = dataclasses.field(default_factory=dict)
    hand_instructions: float | None = None


def _naive(device, x_ref: np.ndarray, steps: int) -> float:
    fw = Firmware(FOLDER)
    plant = Indenter(device, ElasticOocyte(0.02, x_c=device.x_u), x0=x_ref[0])
    fw.init(plant.x)
    t0 = time.perf_counter()
    for k in range(steps):
        plant.step(fw.step(plant.x, x_ref[k]), device.Ts)
    return steps / (time.perf_counter() - t0)


def _open_loop(x_ref: np.ndarray, repeat: int = 20) -> float:
    fw = Firmware(FOLDER)
    t0 = time.perf_counter()
    for _ in range(repeat):
        fw.init(x_ref[0])
        fw.run(x_ref, x_ref)
    return repeat * x_ref.size / (time.perf_counter() - t0)


def _closed_loop_trial(device, x_ref: np.ndarray, trials: np.ndarray) -> float:
    lib = batch.BatchLibrary(batch.library_path(FOLDER))
    t0 = time.perf_counter()
    for row in trials:
        lib.trace(row, x_ref, device.Ts)
    return trials.size * x_ref.size / (time.perf_counter() - t0)


def _core_ns(lib, trials: np.ndarray, x_ref: np.ndarray, Ts: float) -> float:
    """CPU ns per simulated step of ``trials`` run by ``virco sweep``'s batch in this thread."""
    t0 = time.thread_time_ns()
    lib.run(trials, x_ref, Ts, batch.SWEEP_SUBSTEPS)
    return (time.thread_time_ns() - t0) / (trials.size * x_ref.size)


def instructions(work: Path, table: np.ndarray, x_ref: np.ndarray, Ts: float,
                 per_model: int = 8) -> dict[str, float]:
    """Instructions per simulated step of ``virco_batch_run`` by oocyte model, under callgrind
    (the first ``per_model`` trials of each model in ``table``); empty without valgrind."""
    if shutil.which("valgrind") is None:
        return {}
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    library = batch.library_path(FOLDER)
    exe = work / "batch_count"
    subprocess.run(["cc", "-std=c99", "-O2", str(_COUNT_C), str(library),
                    f"-Wl,-rpath,{library.parent}", "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    np.ascontiguousarray(x_ref, dtype=np.float64).tofile(work / "x_ref.bin")
    out = {}
    for k, name in enumerate(batch.MODELS):
        rows = np.ascontiguousarray(table[table["model"] == k][:per_model])
        if not rows.size:
            continue
        rows.tofile(work / f"{name}.bin")
        proc = subprocess.run(
            ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
             "--toggle-collect=virco_batch_run", str(exe), str(work / f"{name}.bin"),
             str(rows.size), str(batch.TRIAL_DTYPE.itemsize), str(batch.RESULT_DTYPE.itemsize),
             str(work / "x_ref.bin"), str(x_ref.size), repr(float(Ts)),
             str(batch.SWEEP_SUBSTEPS)], capture_output=True, text=True)
        found = re.search(r"Collected : (\d+)", proc.stderr)
        if proc.returncode == 0 and found:
            out[name] = int(found.group(1)) / (rows.size * x_ref.size)
    return out


def measure(work: Path, trials: int = 10_000, rounds: int = 5, jobs: int | None = None,
            naive_steps: int = 2000) -> ThroughputFigures:
    """Time the four paths; the Monte Carlo runs ``trials`` trials in ``rounds`` rounds."""
    device = load_device(default_device_path())
    x_ref = monte_carlo.reference(device)
    jobs = jobs or os.cpu_count() or 1
    exe = host_step.build(work, "double")
    table = monte_carlo.draw_trials(device, trials, seed=0)
    batch.run_parallel(FOLDER, table[:jobs * 4], x_ref, device.Ts, jobs=jobs)  # warm up
    rates = {
        "naive: ctypes call per step, plant in Python": _naive(device, x_ref, naive_steps),
        "open-loop trajectory in one call (Firmware.run)": _open_loop(x_ref),
        "closed-loop trial in one call (C plant, 1 core)": _closed_loop_trial(
            device, x_ref, table[:6]),
    }
    lib = batch.BatchLibrary(batch.library_path(FOLDER))
    core_share = max(1, trials // (4 * rounds))  # trials per round timed on one core
    mc, core, hand, ratios = [], [], [], []
    models = {name: [] for name in batch.MODELS}
    for chunk in np.array_split(table, rounds):
        hand_ns = statistics.median(host_step.time_rounds(exe, 31, 20_000)["hand"])
        t0 = time.perf_counter()
        batch.run_parallel(FOLDER, chunk, x_ref, device.Ts, jobs=jobs)
        mc.append((time.perf_counter() - t0) / (chunk.size * x_ref.size) * 1e9)
        one = chunk[:core_share]
        ns = _core_ns(lib, one, x_ref, device.Ts)
        for k, name in enumerate(batch.MODELS):  # the same trials, by model (not a figure)
            sel = one[one["model"] == k]
            if sel.size:
                models[name].append(_core_ns(lib, sel, x_ref, device.Ts))
        core.append(ns)
        hand.append(hand_ns)
        ratios.append(ns / hand_ns)
    rates[f"batched Monte Carlo ({jobs} processes)"] = 1e9 / statistics.median(mc)
    q = statistics.quantiles(ratios, n=4) if len(ratios) > 1 else [ratios[0]] * 3
    hand_ir = host_step.instructions(exe, "hand")
    return ThroughputFigures(steps_per_s=rates, hand_ns=statistics.median(hand),
                             mc_ns=statistics.median(mc), ratio=statistics.median(ratios),
                             ratio_spread=(q[0], q[2]), trials=trials, jobs=jobs,
                             core_ns=statistics.median(core),
                             model_ns={k: statistics.median(v) for k, v in models.items() if v},
                             model_instructions=instructions(work / "count", table, x_ref,
                                                             device.Ts),
                             hand_instructions=hand_ir[0] if hand_ir else None)
