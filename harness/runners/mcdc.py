"""MC/DC coverage of a generated folder's C, with clang's instrumentation (clang >= 18).

:func:`instrumented_library` compiles ``virco.c`` (and the harness's trajectory entry point)
with ``-fprofile-instr-generate -fcoverage-mapping -fcoverage-mcdc`` into a shared library that
:class:`~virco.harness.runners.firmware.Firmware` loads; a process that ran it writes its
counters to ``LLVM_PROFILE_FILE`` at exit. :func:`read_coverage` merges the profiles and reads
``llvm-cov``'s export and its MC/DC listing into per-function figures and the list of gaps.

What clang 19 counts (docs/firmware.md, "MC/DC coverage"): every ``&&``/``||`` expression of two
or more conditions is an MC/DC decision, wherever it stands (an assignment, a select's test);
a select on a single condition is a branch, covered when it has gone both ways.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
from pathlib import Path

__all__ = ["CODE_FUNCTIONS", "Coverage", "Gap", "ToolsMissing", "find_tools",
           "instrumented_library", "read_coverage"]

_HARNESS_C = Path(__file__).with_name("c") / "virco_harness.c"

#: The functions whose coverage is measured: the ABI's step and the core it runs.
CODE_FUNCTIONS = ("virco_step", "virco_finite", "virco_core_step", "virco_core_eslkf",
                  "virco_core_bounds", "virco_core_init", "virco_init")

#: The instrumented build: no optimisation (every condition is counted as written).
FLAGS = ("-std=c99", "-O0", "-ffp-contract=off", "-shared", "-fPIC", "-fprofile-instr-generate",
         "-fcoverage-mapping", "-fcoverage-mcdc")


class ToolsMissing(RuntimeError):
    """clang >= 18 with llvm-profdata and llvm-cov is not installed."""


def find_tools() -> dict[str, str]:
    """``clang``, ``llvm-profdata`` and ``llvm-cov`` of one LLVM release >= 18 (Debian:
    ``apt-get install clang-19 llvm-19``).

    Raises
    ------
    ToolsMissing
    """
    for suffix in ("-19", "-20", "-18", ""):
        tools = {name: shutil.which(name + suffix)
                 for name in ("clang", "llvm-profdata", "llvm-cov")}
        if all(tools.values()):
            out = subprocess.run([tools["clang"], "--version"], capture_output=True, text=True)
            m = re.search(r"clang version (\d+)\.", out.stdout)
            if m and int(m.group(1)) >= 18:
                return {**tools, "version": out.stdout.splitlines()[0].strip()}  # type: ignore
    raise ToolsMissing("clang >= 18 with llvm-profdata and llvm-cov not found on PATH (Debian: "
                       "apt-get install clang-19 llvm-19)")


def instrumented_library(folder: str | Path, work: str | Path, tools: dict) -> Path:
    """Copy ``folder``'s C into ``work`` and build the instrumented library there."""
    folder, work = Path(folder), Path(work)
    for name in ("virco.c", "virco.h", "design.json"):
        shutil.copyfile(folder / name, work / name)
    lib = work / "virco_mcdc.so"
    cmd = [tools["clang"], *FLAGS, "-I", str(work), str(work / "virco.c"), str(_HARNESS_C),
           "-o", str(lib), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}\n{proc.stderr}")
    return lib


@dataclasses.dataclass(frozen=True)
class Gap:
    """One thing the vectors did not show.

    ``kind``: ``pair`` (an MC/DC condition without an independence pair), ``never true`` or
    ``never false`` (a single-condition branch that went one way only). ``decision`` is the
    variable the decision's line assigns (the generated code's temporaries: a regenerated core
    renames them, and its justifications must be read again).
    """

    function: str
    decision: str
    condition: str
    index: int
    kind: str

    @property
    def key(self) -> str:
        return f"{self.function} {self.decision} C{self.index} {self.condition} {self.kind}"


@dataclasses.dataclass(frozen=True)
class Coverage:
    """Per function: ``decisions`` (MC/DC decisions and single-condition branches) and how many
    went both ways, ``conditions`` (of the MC/DC decisions) and how many have an independence
    pair, ``outcomes`` (every condition's true and false) and how many were seen; and the
    gaps."""

    functions: dict
    gaps: tuple[Gap, ...]
    clang: str

    def total(self, key: str) -> tuple[int, int]:
        """(covered, of) over the measured functions, for ``decisions``, ``conditions`` or
        ``outcomes``."""
        return (sum(f[key + "_covered"] for f in self.functions.values()),
                sum(f[key] for f in self.functions.values()))


def _lhs(line: str) -> str:
    m = re.search(r"\b([A-Za-z_]\w*)\s*(?:\[[^\]]*\])?\s*=[^=]", line)
    return m.group(1) if m else "?"


def _outcomes(show: str) -> dict[tuple[int, int], set]:
    """The outcomes each MC/DC decision was seen to take, from ``llvm-cov show --show-mcdc``."""
    seen: dict[tuple[int, int], set] = {}
    for block in show.split("MC/DC Decision Region ")[1:]:
        m = re.match(r"\((\d+):(\d+)\)", block)
        if m:
            seen[(int(m[1]), int(m[2]))] = set(re.findall(r"\{ [TF\-, ]+= ([TF])", block))
    return seen


def read_coverage(library: Path, profiles: list[Path], work: Path, tools: dict) -> Coverage:
    """Merge ``profiles`` and read the coverage of :data:`CODE_FUNCTIONS` in ``work/virco.c``."""
    data = work / "merged.profdata"
    subprocess.run([tools["llvm-profdata"], "merge", "-sparse", *map(str, profiles), "-o",
                    str(data)], check=True, capture_output=True)
    source = work / "virco.c"
    common = [str(library), f"-instr-profile={data}", str(source)]
    export = json.loads(subprocess.run([tools["llvm-cov"], "export", *common], check=True,
                                       capture_output=True, text=True).stdout)
    show = subprocess.run([tools["llvm-cov"], "show", "--show-mcdc", *common], check=True,
                          capture_output=True, text=True).stdout
    outcomes = _outcomes(show)
    lines = source.read_text(encoding="utf-8").splitlines()
    functions, gaps = {}, []
    for f in export["data"][0]["functions"]:
        name = f["name"].split(":")[-1]
        if name not in CODE_FUNCTIONS:
            continue
        spans = [((r[0], r[1]), (r[2], r[3]), r[6]) for r in f.get("mcdc_records", [])]
        branches = sorted(f["branches"], key=lambda b: (b[0], b[1]))

        def text(b) -> str:
            return lines[b[0] - 1][b[1] - 1:b[3] - 1] if b[0] == b[2] else f"line {b[0]}"

        inside = set()
        n_dec = cov_dec = n_cond = cov_cond = 0
        for start, end, covered in spans:
            conds = [b for b in branches if start <= (b[0], b[1]) <= end]
            inside.update(id(b) for b in conds)
            lhs = _lhs(lines[start[0] - 1])
            n_dec += 1
            cov_dec += outcomes.get(start, set()) == {"T", "F"}
            n_cond += len(covered)
            cov_cond += sum(covered)
            for k, ok in enumerate(covered):
                if not ok:
                    cond = text(conds[k]) if len(conds) == len(covered) else f"condition {k + 1}"
                    gaps.append(Gap(name, lhs, cond, k + 1, "pair"))
        for b in branches:
            if id(b) in inside:
                continue
            n_dec += 1
            cov_dec += b[4] > 0 and b[5] > 0
            for seen, kind in ((b[4], "never true"), (b[5], "never false")):
                if seen == 0:
                    gaps.append(Gap(name, _lhs(lines[b[0] - 1]), text(b), 1, kind))
        functions[name] = {
            "decisions": n_dec, "decisions_covered": cov_dec,
            "conditions": n_cond, "conditions_covered": cov_cond,
            "outcomes": 2 * len(branches),
            "outcomes_covered": sum((b[4] > 0) + (b[5] > 0) for b in branches)}
    return Coverage(functions=functions, gaps=tuple(gaps), clang=tools["version"])
