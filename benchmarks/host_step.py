"""Figure 1: the closed-loop controller step on the host, generated against hand-written.

One executable (``benchmarks/c/step_bench.c``) links every implementation of the ABI, each
compiled from its own folder with the same flags and its symbols renamed, and times them in
turn, round after round, on a closed loop with a linear plant:

* ``gen``: the shipped generated firmware (``firmware_c/eggsense_table1[_float]/virco.c``);
* ``hand``: ``firmware_c/hand/virco_hand.c`` with the same device's constants inline
  (:mod:`virco.harness.runners.hand`), the baseline;
* ``casadi``: the same law generated with CasADi's own printer (``printer='casadi'``), the
  "before" of the typed printer.

Timing is the median over rounds of each round's ratio to the baseline: many short rounds
(20 000 steps, under a millisecond per side), so that a round another process interrupts is an
outlier the median ignores, and the machine's drift cancels within a round. ``valgrind
--tool=callgrind``, when installed, adds
the instructions per step, which do not drift at all.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import statistics
import subprocess
from pathlib import Path

import numpy as np
import scipy.linalg

from virco.codegen.config import CoreConfig, FirmwareConfig
from virco.codegen.generate import render, write_folder
from virco.codegen.golden import FIRMWARE_DIR
from virco.design.device import default_device_path, load_device
from virco.harness.runners.hand import hand_folder

__all__ = ["FLAGS", "SIDES", "StepFigures", "build", "linear_plant", "measure"]

#: The documented build (``cc -std=c99 -O2``), for every side alike.
FLAGS = ("-std=c99", "-O2")
#: Implementations in the executable, in its output order.
SIDES = ("gen", "hand", "casadi")
#: Stiffness of the elastic oocyte the linear plant is in contact with [N/m].
K_OO = 0.02
#: Reference: a triangle of this amplitude [m] and period [samples].
AMPLITUDE, PERIOD = 10e-6, 4000

_ABI = ("virco_size", "virco_init", "virco_step", "virco_virtual_input",
        "virco_position_estimate", "virco_force_estimate", "virco_force_eslkf", "virco_status")
_C = Path(__file__).resolve().parent / "c" / "step_bench.c"


def linear_plant(device, K_Oo: float = K_OO) -> tuple[float, ...]:
    """(p00, p01, p10, p11, g0, g1): exact ZOH of eq. (3) with an elastic oocyte, over Ts."""
    m, K_v, K, K_e = device.m, device.K_v, device.K_m + K_Oo, device.K_e
    M = np.zeros((3, 3))
    M[:2, :2] = np.array([[0.0, 1.0], [-K / m, -K_v / m]]) * device.Ts
    M[1, 2] = K_e / m * device.Ts
    E = scipy.linalg.expm(M)
    return (E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2])


def _compile(cc: str, source: Path, include: Path, side: str, out: Path) -> Path:
    renames = [f"-D{name}={side}_{name}" for name in _ABI]
    subprocess.run([cc, *FLAGS, "-I", str(include), *renames, "-c", str(source), "-o", str(out)],
                   check=True, capture_output=True, text=True)
    return out


def build(work: Path, real: str, cc: str = "cc") -> Path:
    """The benchmark executable for one real type, built in ``work``."""
    work = Path(work) / real
    work.mkdir(parents=True, exist_ok=True)
    shipped = FIRMWARE_DIR / ("eggsense_table1" if real == "double" else "eggsense_table1_float")
    hand = hand_folder(shipped, work / "hand")
    device = load_device(default_device_path())
    before = write_folder(render(device, FirmwareConfig(CoreConfig(real, printer="casadi"))),
                          work / "casadi")
    objects = [_compile(cc, shipped / "virco.c", shipped, "gen", work / "gen.o"),
               _compile(cc, hand / "virco_hand.c", hand, "hand", work / "hand.o"),
               _compile(cc, before / "virco.c", before, "casadi", work / "casadi.o")]
    exe = work / "step_bench"
    subprocess.run([cc, *FLAGS, "-DWITH_CASADI", "-I", str(shipped), str(_C),
                    *map(str, objects), "-o", str(exe)], check=True, capture_output=True, text=True)
    return exe


def _plant_args(device) -> list[str]:
    return [repr(float(v)) for v in linear_plant(device)] + [repr(AMPLITUDE), str(PERIOD)]


def time_rounds(exe: Path, rounds: int, steps: int) -> dict[str, list[float]]:
    """ns per closed-loop step of every side, one list entry per round."""
    device = load_device(default_device_path())
    out = subprocess.run([str(exe), "time", str(rounds), str(steps), *_plant_args(device)],
                         check=True, capture_output=True, text=True).stdout
    ns: dict[str, list[float]] = {s: [] for s in SIDES}
    for line in out.splitlines():
        for side, value in re.findall(r"(\w+)=([\d.]+)", line):
            ns[side].append(float(value))
    return ns


def instructions(exe: Path, side: str, steps: int = 20000) -> tuple[float, float] | None:
    """(closed-loop step, virco_step alone) instructions per step under callgrind, or None."""
    if shutil.which("valgrind") is None:
        return None
    device = load_device(default_device_path())
    counts = []
    for function in (f"run_{side}", f"{side}_virco_step"):
        proc = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
                               f"--toggle-collect={function}", str(exe), "count", side,
                               str(steps), *_plant_args(device)],
                              capture_output=True, text=True)
        found = re.search(r"Collected : (\d+)", proc.stderr)
        if proc.returncode != 0 or not found:
            return None
        counts.append(int(found.group(1)) / steps)
    return counts[0], counts[1]


@dataclasses.dataclass
class StepFigures:
    """Figure 1 for one real type (ns are medians over rounds; ratios against ``hand``)."""

    real: str
    ns: dict[str, float]
    ratio: dict[str, float]
    spread: dict[str, tuple[float, float]]  # (first, third) quartile of the per-round ratio
    instructions: dict[str, tuple[float, float] | None]


def measure(work: Path, rounds: int = 301, steps: int = 20_000,
            reals: tuple[str, ...] = ("double", "float"), cc: str = "cc") -> list[StepFigures]:
    """Build and time every side for each real type."""
    out = []
    for real in reals:
        exe = build(work, real, cc)
        ns = time_rounds(exe, rounds, steps)
        ratio, spread = {}, {}
        for side in SIDES:
            per_round = [a / b for a, b in zip(ns[side], ns["hand"])]
            q = statistics.quantiles(per_round, n=4)
            ratio[side], spread[side] = statistics.median(per_round), (q[0], q[2])
        out.append(StepFigures(
            real=real, ns={s: statistics.median(v) for s, v in ns.items()}, ratio=ratio,
            spread=spread, instructions={s: instructions(exe, s) for s in SIDES}))
    return out
