"""Frama-C EVA over a generated folder: no run-time error and ``|i| <= i_max`` at every step.

The driver calls ``virco_init`` with any reading of [-1, 1] m, then ``virco_step`` any number of
times, each with any reading and any reference of [-1, 1] m (EVA's ``Frama_C_*_interval`` and
``Frama_C_nondet``: an unbounded loop), and asserts after every step the current's bound and
that every accessor (``virco_virtual_input``, ``virco_position_estimate``,
``virco_force_estimate``, ``virco_force_eslkf``) is finite: :data:`ASSERTIONS` in all. EVA
(``-eva-precision 2``) computes an over-approximation of every value every variable can take
on every path; the proof holds when it reports no alarm (no overflow, no non-finite value, no
invalid memory access, no undefined behaviour) and every assertion valid (docs/firmware.md,
"State bounds", says what is proved and under which assumptions).

>>> DRIVER.count("virco_step"), ASSERTIONS
(1, 5)
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

__all__ = ["ASSERTIONS", "DRIVER", "INPUT_RANGE", "PRECISION", "Proof", "ProofUnavailable",
           "prove", "frama_c_version"]

#: Every reading and reference the analysis covers [m].
INPUT_RANGE = (-1.0, 1.0)
#: EVA's precision level (0 to 11): the lowest at which the proof holds for the shipped folders.
PRECISION = 2
#: Longest analysis of one folder [s] (measured ~30 s on a 2-core machine).
TIMEOUT = 900

DRIVER = """#include "virco.h"
#include "__fc_builtin.h"
int main(void)
{
    virco_t c;
    virco_real_t i;
    virco_init(&c, Frama_C_@REAL@_interval(@LO@, @HI@));
    while (Frama_C_nondet(0, 1)) {
        virco_real_t x_meas = Frama_C_@REAL@_interval(@LO@, @HI@);
        virco_real_t x_ref = Frama_C_@REAL@_interval(@LO@, @HI@);
        virco_real_t I_hat, x_hat, F_hat, F_eslkf;
        i = virco_step(&c, x_meas, x_ref);
        /*@ assert -VIRCO_I_MAX <= i <= VIRCO_I_MAX; */
        I_hat = virco_virtual_input(&c);
        x_hat = virco_position_estimate(&c);
        F_hat = virco_force_estimate(&c);
        F_eslkf = virco_force_eslkf(&c);
        /*@ assert \\is_finite(I_hat); */
        /*@ assert \\is_finite(x_hat); */
        /*@ assert \\is_finite(F_hat); */
        /*@ assert \\is_finite(F_eslkf); */
    }
    return 0;
}
"""


#: The driver's assertions: the current's bound, and four accessors finite.
ASSERTIONS = DRIVER.count("assert ")


class ProofUnavailable(RuntimeError):
    """Frama-C is not installed (or cannot run): the proof cannot be attempted."""


@dataclasses.dataclass(frozen=True)
class Proof:
    """What EVA reported for one folder.

    Attributes
    ----------
    real : str
        ``double`` or ``float``.
    alarms : int
        Alarms EVA generated (0 for a proof).
    valid, unknown, invalid : int
        The driver's assertions EVA proved, could not decide, refuted (of
        :data:`ASSERTIONS`).
    coverage : float
        Share of the analysed functions' statements EVA reached [%].
    frama_c : str
        Frama-C's version.
    seconds : float
        Wall time of the analysis.
    """

    real: str
    alarms: int
    valid: int
    unknown: int
    invalid: int
    coverage: float
    frama_c: str
    seconds: float

    @property
    def proven(self) -> bool:
        return (self.alarms == 0 and self.valid == ASSERTIONS and self.unknown == 0
                and self.invalid == 0 and self.coverage == 100.0)

    def summary(self) -> str:
        """One line."""
        lo, hi = INPUT_RANGE
        verdict = ("no run-time error, |i| <= i_max and every accessor finite, proven at every "
                   "step" if self.proven else
                   f"NOT proven: {self.alarms} alarms, {self.valid} of {ASSERTIONS} assertions "
                   f"valid ({self.unknown} unknown, {self.invalid} invalid)")
        return (f"proof {self.real}: Frama-C {self.frama_c} EVA (-eva-precision {PRECISION}), "
                f"virco_init then an unbounded loop of virco_step, every reading and reference "
                f"in [{lo:g}, {hi:g}] m: {verdict}; {self.coverage:g} % of the statements "
                f"reached ({self.seconds:.0f} s)")

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "proven": self.proven, "precision": PRECISION,
                "inputs_m": list(INPUT_RANGE)}


def _frama_c() -> str:
    path = shutil.which("frama-c")
    if path is None:
        raise ProofUnavailable("frama-c not found on PATH (Debian: apt-get install "
                               "frama-c-base)")
    return path


def frama_c_version() -> str:
    """``frama-c -version``'s line, e.g. ``25.0-beta (Manganese)``.

    Raises
    ------
    ProofUnavailable
    """
    try:
        out = subprocess.run([_frama_c(), "-version"], capture_output=True, text=True,
                             timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        raise ProofUnavailable(f"frama-c cannot run: {exc}") from None
    return out.stdout.strip().splitlines()[0] if out.stdout.strip() else "unknown"


def _count(pattern: str, log: str) -> re.Match:
    m = re.search(pattern, log)
    if m is None:
        raise RuntimeError(f"Frama-C's report has no line matching {pattern!r}:\n{log[-2000:]}")
    return m


def prove(folder: str | Path) -> Proof:
    """Run the analysis on a generated folder's ``virco.c`` (copied into a private temporary
    folder with the driver; nothing is written into ``folder``).

    Raises
    ------
    ProofUnavailable
        Without Frama-C.
    RuntimeError
        When Frama-C fails or its report cannot be read.
    """
    folder = Path(folder)
    real = json.loads((folder / "design.json").read_text(encoding="utf-8"))["real"]
    frama_c = _frama_c()
    version = frama_c_version()
    lo, hi = INPUT_RANGE
    with tempfile.TemporaryDirectory(prefix="virco-proof-") as tmp:
        work = Path(tmp)
        for name in ("virco.c", "virco.h"):
            shutil.copyfile(folder / name, work / name)
        driver = (DRIVER.replace("@REAL@", real).replace("@LO@", repr(lo))
                  .replace("@HI@", repr(hi)))
        (work / "driver.c").write_text(driver, encoding="utf-8")
        start = time.monotonic()
        # Absolute names: frama-c runs its preprocessor from a folder of its own.
        out = subprocess.run([frama_c, "-eva", "-eva-precision", str(PRECISION),
                              str(work / "driver.c"), str(work / "virco.c"), "-main", "main"],
                             cwd=work, capture_output=True, text=True, timeout=TIMEOUT)
        seconds = time.monotonic() - start
    log = out.stdout
    if out.returncode != 0:
        raise RuntimeError(f"frama-c exited with {out.returncode}:\n{(log + out.stderr)[-2000:]}")
    alarms = _count(r"(\d+) alarms? generated by the analysis", log)
    assertions = _count(r"Assertions\s+(\d+) valid\s+(\d+) unknown\s+(\d+) invalid", log)
    coverage = _count(r"statements reached \(out of \d+\): (\d+)% coverage", log)
    return Proof(real=real, alarms=int(alarms[1]), valid=int(assertions[1]),
                 unknown=int(assertions[2]), invalid=int(assertions[3]),
                 coverage=float(coverage[1]), frama_c=version, seconds=round(seconds, 1))
