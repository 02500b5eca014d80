"""docs/performance.md: the table of one ``python -m benchmarks`` run with the method behind it.

The page is written whole by ``python -m benchmarks --markdown docs/performance.md``: the method
below (the same text for every run), the machine, the command and its duration, and every figure
of the run. No figure on it is typed by hand; ``tests/test_performance_page.py`` checks that the
page is this module's output.
"""

from __future__ import annotations

from typing import NamedTuple

from .commands import BARE_IMPORT

__all__ = ["HEADER", "METHOD", "Row", "render"]

#: The page's first line: what wrote it.
HEADER = "<!-- Written by python -m benchmarks --markdown; do not edit by hand. -->"


class Row(NamedTuple):
    """One figure: what is measured, its value, the baseline timed beside it, their ratio, the
    target the ratio (or time) must meet, and what else the run measured of it."""

    figure: str
    measured: str
    baseline: str
    ratio: str
    target: str
    note: str


METHOD = f"""\
# Performance

How fast the generated firmware runs against a controller written by hand, how fast the
simulated indenter runs trials, and how long the commands people wait for take.

## Method

The benchmarks are **checkout-only**: they time the checked-in golden firmware and
`firmware_c/hand/` against the virco installed from the checkout (`pip install -e .`); elsewhere
`python -m benchmarks` stops with one line saying so. `--quick` is a smoke run;
`--skip-suite`, `--skip-target` and `--skip-commands` leave figures out; `--json FILE` writes
every figure for scripts; `--markdown FILE` writes this page.

Every figure is a ratio against a baseline timed in the same run, interleaved with it, the
median over rounds: the machine may be shared, and its speed drifts between minutes while the
ratio drifts much less. Instruction counts (callgrind on the host, QEMU on the target), which do
not drift, are given beside the times. On a loaded machine there is no second core to spare,
and the ratios rise.

* **Figures 1–3** have for baseline `firmware_c/hand/virco_hand.c`: the same semantics written
  by hand behind the same ABI, the constants inline (`tests/test_hand_minimal.py`: equal to the
  generated code on every path, in double and float). The generated core is CasADi's SX
  algorithm printed by `codegen/sx_printer.py` (truth values as `int`, `if_else` as one select,
  one branch on the fault latch, the state updated in place, the status word as an integer);
  `CoreConfig(printer="casadi")` keeps CasADi's own printer: the "before" rows.
* **Figure 2** is the processor-in-the-loop count of `benchmarks/target_instructions.py`: the
  instructions of one `virco_step` on the emulated Cortex-M4 (it needs `arm-none-eabi-gcc` and
  `qemu-system-arm`), with the controller's flash and stack.
* **Figure 3** is the simulated indenter's throughput (`harness/runners/batch.py`, as
  `virco sweep` runs it). The Monte Carlo row is the marginal cost per simulated step on one
  core, in CPU time (a batch in one process, the library loaded), over the hand-written
  closed-loop step: a batch lasts a tenth of a second and more, and its wall time would count
  the time other processes hold the core, which the baseline's median over sub-millisecond
  rounds leaves out. Callgrind's instructions per simulated step of each oocyte model are given
  beside it.
* **Figure 4** is the robust-stability certificate inside `virco generate`, in CPU time, against
  the bare eigenvalue calls of its closed loops, and the test suite's wall time with its slowest
  tests.
* **Figure 5** times the commands people wait for end to end, as a user runs them (the console
  script, a fresh process), against `python -c "{BARE_IMPORT}"` in the same rounds. The
  experiment scenarios run their closed loop in C (`docs/experiments.md`, "How a scenario
  runs"); the Python closed loop, timed once, is the "before". `virco tune` computes its rows on
  every core and prints each as it is ready. `virco generate` loads nothing it does not use
  (`tests/test_startup.py`; the line under the row lists its imports beyond the bare ones, from
  `python -X importtime`): no scipy; the certificate's eigenvalue problems run in one thread
  per core (`design/spectral.py`) while the firmware functions are built and printed, and
  OpenBLAS starts with one thread (`design/threads.py`).
"""


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render(table: list, *, machine: str, command: str, commit: str, load: tuple[float, float],
           minutes: float) -> str:
    """The page for one run.

    Parameters
    ----------
    table : list
        The run's figures in order: a :class:`Row` per figure, a string per note under a row.
    machine : str
        CPU, cores, OS, Python and C compiler, as ``benchmarks.machine`` gives them.
    command : str
        The command line that ran.
    commit : str
        The checkout's commit, and whether its files differed from it (``git describe``).
    load : (float, float)
        The one-minute load average when the run started and when it ended (other work on the
        machine: the times, and less so the ratios, rise with it).
    minutes : float
        How long the run took [min].

    Returns
    -------
    str
        The Markdown page, ending in a newline.
    """
    lines = [HEADER, "", METHOD.rstrip("\n"), "", "## One run", "",
             f"`{command}` at {commit}, on {machine}; load average {load[0]:.1f} at the start "
             f"and {load[1]:.1f} at the end; {minutes:.0f} min.", "",
             "| figure | measured | baseline | ratio | target | also measured |",
             "| --- | ---: | ---: | ---: | ---: | --- |"]
    notes = []
    for item in table:
        if isinstance(item, Row):
            lines.append("| " + " | ".join(_cell(c) for c in item) + " |")
        else:
            notes.append(item.strip())
    if notes:
        lines += [""] + [f"* {note.strip('()')}" if note.startswith("(") else f"* `{note}`"
                         for note in notes]
    return "\n".join(lines) + "\n"
