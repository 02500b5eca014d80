"""Figure 5: the commands people wait for, end to end, against the libraries' bare import.

Each command runs as a user runs it (the console script, a fresh process, Python start-up
included), round after round, interleaved with the baseline
``python -c "import numpy, scipy.linalg, casadi, jinja2"``: the import every command pays
before it does anything. The figure is the median over rounds of each round's ratio (the
machine may be shared: its speed drifts, the ratio much less), with the median seconds beside.

* ``virco simulate --scenario stiffness-sweep`` and ``--scenario force-indentation --controller
  both``: once more with the scenarios' Python closed loop (``harness/experiments/closed_loop.py``
  on ``harness/world/plant.py``, ``scenarios.COMPILED = False``), the "before";
* ``virco tune --w0 100:300:20``;
* ``virco generate``, and its imports (``python -X importtime``): the modules it loads beyond the
  bare import and the heaviest of them;
* ``virco build`` of the default device (with a serial), every check included.

The processes run with Python's bytecode cache on (as an installed virco has it), after one
warm-up round that also fills the compiled-library and template caches.
"""

from __future__ import annotations

import dataclasses
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["BARE_IMPORT", "COMMANDS", "CommandFigures", "ImportFigures", "measure",
           "measure_imports"]

BARE_IMPORT = "import numpy, scipy.linalg, casadi, jinja2"

#: (label, arguments of ``virco``, target) per row; the target is in seconds, or a ratio to the
#: bare import when it ends in "x".
COMMANDS = [
    ("virco simulate --scenario stiffness-sweep",
     ["simulate", "--scenario", "stiffness-sweep"], "30"),
    ("virco simulate --scenario force-indentation --controller both",
     ["simulate", "--scenario", "force-indentation", "--controller", "both"], "10"),
    ("virco tune --w0 100:300:20", ["tune", "--w0", "100:300:20"], "10"),
    ("virco generate", ["generate", "--out", "{out}"], "1.5x"),
    # The default device with a serial; every check, on 2 cores its independent ones at once.
    ("virco build", ["build", "--device", "{device}", "--out", "{out}-build"], "20"),
]
#: Rows also timed with the Python closed loop (once: it is the slow "before").
PYTHON_LOOP = ("stiffness-sweep", "force-indentation")

_PYTHON_LOOP = ("import sys; import virco.harness.experiments.scenarios as s; s.COMPILED = False; "
                "from virco.cli import main; sys.exit(main(sys.argv[1:]))")


def _env() -> dict:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # an installed virco has its bytecode
    return env


def _seconds(cmd: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=_env())
    seconds = time.perf_counter() - t0
    if proc.returncode not in (0, 1):  # 1: a scenario lost the indenter, still a full run
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")
    return seconds


def _virco() -> list[str]:
    script = Path(sys.executable).with_name("virco")
    return [str(script)] if script.is_file() else [
        sys.executable, "-c", "import sys; from virco.cli import main; sys.exit(main())"]


@dataclasses.dataclass
class CommandFigures:
    """One row: medians over rounds."""

    label: str
    seconds: float
    bare_import: float
    ratio: float
    target: str
    python_loop: float | None = None

    @property
    def met(self) -> bool:
        if self.target.endswith("x"):
            return self.ratio <= float(self.target[:-1])
        return self.seconds <= float(self.target)


def measure(work: Path, rounds: int = 5, python_loop: bool = True) -> list[CommandFigures]:
    """Time every row of :data:`COMMANDS` against the bare import, interleaved."""
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    virco = _virco()
    bare = [sys.executable, "-c", BARE_IMPORT]
    from virco.design.device import default_device_path, load_device

    device = work / "SN0001.toml"  # virco build needs a serial
    device.write_text(load_device(default_device_path()).with_overrides(serial="SN0001")
                      .to_toml(), encoding="utf-8")

    def command(args, r):
        return virco + [a.format(out=work / f"out_{r}", device=device) for a in args]

    for _, args, _ in COMMANDS:  # warm-up: bytecode, compiled libraries, template cache
        _seconds(command(args, "warm"), work)
    runs = {label: [] for label, _, _ in COMMANDS}
    base = {label: [] for label, _, _ in COMMANDS}
    for r in range(rounds):
        for label, args, _ in COMMANDS:
            base[label].append(_seconds(bare, work))
            runs[label].append(_seconds(command(args, r), work))
    out = []
    for label, args, target in COMMANDS:
        ratios = [a / b for a, b in zip(runs[label], base[label])]
        row = CommandFigures(label=label, seconds=statistics.median(runs[label]),
                             bare_import=statistics.median(base[label]),
                             ratio=statistics.median(ratios), target=target)
        if python_loop and any(name in args for name in PYTHON_LOOP):
            row.python_loop = _seconds([sys.executable, "-c", _PYTHON_LOOP, *args], work)
        out.append(row)
    return out


@dataclasses.dataclass
class ImportFigures:
    """What ``virco generate`` imports beyond the bare import (``python -X importtime``)."""

    extra_modules: list[str]
    extra_ms: float          # the time spent importing them (their own, summed) [ms]
    heaviest: list[tuple[float, str]]  # (self ms, module) of every module, heaviest first
    forbidden: list[str]     # loaded although generate does not use them


#: Modules a generate must not load (tests/test_startup.py checks the same).
FORBIDDEN = ("matplotlib", "scipy", "multiprocessing", "tqdm", "control", "virco.harness")


def _importtime(code: list[str]) -> dict[str, tuple[float, float]]:
    proc = subprocess.run([sys.executable, "-X", "importtime", *code], capture_output=True,
                          text=True, env=_env())
    times = {}
    for line in proc.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)", line)
        if m:
            times[m.group(4)] = (int(m.group(1)) / 1e3, int(m.group(2)) / 1e3)
    return times


def measure_imports() -> ImportFigures:
    with tempfile.TemporaryDirectory(prefix="virco-bench-import-") as tmp:
        gen = _importtime(["-c", "import sys; from virco.cli import main; "
                                 f"sys.exit(main(['generate', '--out', {tmp + '/out'!r}]))"])
    bare = _importtime(["-c", BARE_IMPORT])
    extra = sorted(set(gen) - set(bare))
    return ImportFigures(
        extra_modules=extra, extra_ms=sum(gen[m][0] for m in extra),
        heaviest=sorted(((gen[m][0], m) for m in extra), reverse=True),
        forbidden=[m for m in gen if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)])
