"""cppcheck's MISRA C:2012 addon over generated firmware, against the recorded deviations.

The deviations (``misra/deviations.md`` of :mod:`virco.firmware_c`, shipped with virco) are a
table; each row covers one finding id in one region of the code (the CasADi core, the template
wrapper, the header) and only on source lines matching its pattern, so a new violation of an
already deviated rule elsewhere is still caught. :func:`analyse` runs cppcheck on copies of
folders (the addon writes a ``.dump`` next to the source) and sorts every finding into covered
or not; ``virco build`` fails on any uncovered one, and the tests also on a stale row.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from ... import firmware_c
from .target import ABI

__all__ = ["MISRA_DIR", "CPPCHECK", "Finding", "MisraResult", "cppcheck_command", "deviations",
           "analyse", "cppcheck_version"]

#: The deviations table and the suppressions list.
MISRA_DIR = firmware_c.path("misra")
#: The cppcheck command.
CPPCHECK = "cppcheck"
CORE_BEGIN = "---- Numeric core"
CORE_END = "---- End of the numeric core"


@dataclasses.dataclass(frozen=True)
class Finding:
    """One cppcheck message: in which folder, its id, the region, the source line, the text."""

    folder: str
    id: str
    region: str
    line: str
    message: str

    def covered_by(self, row: dict) -> bool:
        return row["id"] == self.id and row["region"] == self.region \
            and row["pattern"].search(self.line) is not None

    def describe(self) -> str:
        return f"{self.folder}: {self.id} in {self.region}: {self.line!r} ({self.message})"


@dataclasses.dataclass
class MisraResult:
    """Every finding, the ones no deviation covers, the deviations no finding needs, unused
    functions outside the ABI and findings of cppcheck's own checks (not MISRA, not
    ``unusedFunction``)."""

    findings: list[Finding]
    uncovered: list[Finding]
    stale: list[dict]
    unused_outside_abi: set[str]
    not_misra: list[Finding]

    @property
    def clean(self) -> bool:
        """No finding outside the recorded deviations (stale rows do not make code unclean)."""
        return not (self.uncovered or self.unused_outside_abi or self.not_misra)


def cppcheck_command(folder: Path) -> list[str]:
    """The command of deviations.md, on a (copy of a) generated folder."""
    return [CPPCHECK, "--enable=all", "--addon=misra", "--std=c99",
            "--platform=arm32-wchar_t4", f"--suppressions-list={MISRA_DIR / 'suppressions.txt'}",
            "--xml", "--quiet", "-I", str(folder), str(folder / "virco.c")]


def cppcheck_version() -> str | None:
    if shutil.which(CPPCHECK) is None:
        return None
    out = subprocess.run([CPPCHECK, "--version"], capture_output=True, text=True)
    return out.stdout.strip() or None


def deviations() -> list[dict]:
    """Rows of the deviations table: finding id, region, line pattern (compiled)."""
    rows = []
    for line in (MISRA_DIR / "deviations.md").read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
        if len(cells) == 5 and re.match(r"^(misra-c2012-[\d.]+|[a-zA-Z]+)$", cells[0]) \
                and cells[0] != "Finding":
            pattern = cells[3].strip("`").replace("\\|", "|")
            rows.append({"id": cells[0], "region": cells[2], "pattern": re.compile(pattern)})
    return rows


def _region_and_text(folder: Path, file: str, line: int) -> tuple[str, str]:
    path = Path(file)
    lines = (folder / path.name).read_text(encoding="utf-8").splitlines()
    text = lines[line - 1].strip() if 0 < line <= len(lines) else ""
    if path.name == "virco.h":
        return "header", text
    begin = next(i for i, t in enumerate(lines, 1) if CORE_BEGIN in t)
    end = next(i for i, t in enumerate(lines, 1) if CORE_END in t)
    return ("core" if begin < line < end else "wrapper"), text


def analyse(folders: dict[str, Path], timeout: float = 300.0) -> MisraResult:
    """Run cppcheck with the MISRA addon over each folder (name -> path), in parallel, on
    copies; sort the findings against :func:`deviations`.

    Raises
    ------
    RuntimeError
        If cppcheck fails (exit status not 0) on a folder.
    FileNotFoundError
        If cppcheck is not installed.
    """
    if shutil.which(CPPCHECK) is None:
        raise FileNotFoundError(f"{CPPCHECK} not found on PATH")
    rows = deviations()
    work = Path(tempfile.mkdtemp(prefix="virco-misra-"))
    try:
        procs = []
        for name, folder in folders.items():
            copy = work / name
            copy.mkdir()
            for f in ("virco.c", "virco.h"):
                shutil.copy2(Path(folder) / f, copy / f)
            procs.append((name, copy, subprocess.Popen(
                cppcheck_command(copy), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True)))
        findings = []
        for name, copy, proc in procs:
            _, xml = proc.communicate(timeout=timeout)
            if proc.returncode != 0:
                raise RuntimeError(f"cppcheck failed on {name} (exit {proc.returncode}): "
                                   f"{xml.strip()[-500:]}")
            for error in ET.fromstring(xml).iter("error"):
                loc = error.find("location")
                if loc is None:
                    findings.append(Finding(name, error.get("id"), "none", "",
                                            error.get("msg")))
                    continue
                region, text = _region_and_text(copy, loc.get("file"), int(loc.get("line")))
                findings.append(Finding(name, error.get("id"), region, text, error.get("msg")))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    unused = set()
    for f in findings:
        if f.id == "unusedFunction":
            m = re.search(r"'(\w+)'", f.message)
            unused.add(m.group(1) if m else f.message)
    return MisraResult(
        findings=findings,
        uncovered=[f for f in findings if not any(f.covered_by(r) for r in rows)],
        stale=[r for r in rows if not any(f.covered_by(r) for f in findings)],
        unused_outside_abi=unused - set(ABI),
        not_misra=[f for f in findings
                   if not (f.id.startswith("misra-") or f.id == "unusedFunction")],
    )
