"""Frama-C EVA over a generated folder: no run-time error, ``|i| <= i_max`` and every state
within its bound at every step.

The driver calls ``virco_init`` with any value of the real type, then ``virco_step`` any number
of times, each with any reading and any reference (EVA's ``Frama_C_*_interval`` over every
finite value, NaN and both infinities: an unbounded loop), and asserts after every step the
current's bound, every accessor (``virco_virtual_input``, ``virco_position_estimate``,
``virco_force_estimate``, ``virco_force_eslkf``) finite and every state within the bound that
design.json's ``state_bounds`` records. EVA (``-eva-precision 2``) computes an
over-approximation of every value every variable can take on every path; the proof holds when it
reports no alarm (no overflow, no invalid memory access, no undefined behaviour) and every
assertion valid. NaN and the infinities are values of the analysis
(``-warn-special-float none``): what must stay finite is asserted (docs/firmware.md, "State
bounds", says what is proved and under which assumptions).

>>> DRIVER.count("virco_step"), FIXED_ASSERTIONS
(1, 5)
"""

from __future__ import annotations

import dataclasses
import decimal
import json
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["DRIVER", "FIXED_ASSERTIONS", "INPUTS", "PRECISION", "Proof", "ProofUnavailable",
           "prove", "frama_c_version", "state_assertions"]

#: What the analysis feeds ``virco_init`` and ``virco_step``.
INPUTS = "every value of the real type, NaN and the infinities included"
#: EVA's precision level (0 to 11): the lowest at which the proof holds for the shipped folders.
PRECISION = 2
#: Longest analysis of one folder [s] (measured ~30 s on a 2-core machine).
TIMEOUT = 900

DRIVER = """/* The whole firmware in this unit: the assertions read its state. */
#include "virco.c"
#include "__fc_builtin.h"
/* Any value of the real type: every finite one, NaN, +inf or -inf. */
static virco_real_t virco_any(void)
{
    virco_real_t x = Frama_C_@REAL@_interval(-@MAX@, @MAX@);
    int k = Frama_C_interval(0, 3);
    if (k == 1) {
        x = @ONE@ / @ZERO@;
    } else if (k == 2) {
        x = -@ONE@ / @ZERO@;
    } else if (k == 3) {
        x = @ZERO@ / @ZERO@;
    }
    return x;
}
int main(void)
{
    virco_t c;
    virco_real_t i;
    virco_init(&c, virco_any());
    while (Frama_C_nondet(0, 1)) {
        virco_real_t x_meas = virco_any();
        virco_real_t x_ref = virco_any();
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
@STATES@
    }
    return 0;
}
"""

#: The driver's assertions before the states': the current's bound, and four accessors finite.
FIXED_ASSERTIONS = DRIVER.count("assert ")


def _exact(value: float) -> str:
    """A value's exact decimal (ACSL reads constants as real numbers)."""
    return format(decimal.Decimal(float(value)), "f")


def state_assertions(design: dict) -> list[str]:
    """One ACSL assertion per entry of design.json's ``state_bounds``.

    A real state's bound is rounded outward to the firmware's real type (its clamps compare with
    the table's value in that type); an integer's is exact.

    >>> state_assertions({"real": "float", "state": ["a: x"], "int_state": ["n: k"],
    ...     "state_bounds": [{"state": "a", "lo": -0.1, "hi": 0.1, "integer": False},
    ...                      {"state": "n", "lo": 0, "hi": 3, "integer": True}]})
    ... # doctest: +NORMALIZE_WHITESPACE
    ['/*@ assert -0.100000001490116119384765625 <= c.xs[0] <= 0.100000001490116119384765625; */',
     '/*@ assert 0 <= c.ns[0] <= 3; */']
    """
    real = np.float32 if design["real"] == "float" else np.float64
    names = [n.split(":")[0] for n in design["state"]]
    int_names = [n.split(":")[0] for n in design["int_state"]]
    out = []
    for b in design["state_bounds"]:
        if b["integer"]:
            where = f"c.ns[{int_names.index(b['state'])}]"
            lo, hi = str(int(b["lo"])), str(int(b["hi"]))
        else:
            lo_r, hi_r = real(b["lo"]), real(b["hi"])
            # (Compared as Python floats: NumPy would compare in the real type.)
            lo_r = lo_r if float(lo_r) <= b["lo"] else np.nextafter(lo_r, real(-np.inf))
            hi_r = hi_r if float(hi_r) >= b["hi"] else np.nextafter(hi_r, real(np.inf))
            where = f"c.xs[{names.index(b['state'])}]"
            lo, hi = _exact(float(lo_r)), _exact(float(hi_r))
        out.append(f"/*@ assert {lo} <= {where} <= {hi}; */")
    return out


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
    assertions : int
        The driver's assertions: :data:`FIXED_ASSERTIONS` and one per state bound.
    valid, unknown, invalid : int
        The driver's assertions EVA proved, could not decide, refuted.
    coverage : float
        Share of the analysed functions' statements EVA reached [%].
    frama_c : str
        Frama-C's version.
    seconds : float
        Wall time of the analysis.
    """

    real: str
    alarms: int
    assertions: int
    valid: int
    unknown: int
    invalid: int
    coverage: float
    frama_c: str
    seconds: float

    @property
    def proven(self) -> bool:
        return (self.alarms == 0 and self.valid == self.assertions and self.unknown == 0
                and self.invalid == 0 and self.coverage == 100.0)

    def summary(self) -> str:
        """One line."""
        states = self.assertions - FIXED_ASSERTIONS
        verdict = (f"no run-time error, |i| <= i_max, every accessor finite and the {states} "
                   f"states within their bounds, proven at every step" if self.proven else
                   f"NOT proven: {self.alarms} alarms, {self.valid} of {self.assertions} "
                   f"assertions valid ({self.unknown} unknown, {self.invalid} invalid)")
        return (f"proof {self.real}: Frama-C {self.frama_c} EVA (-eva-precision {PRECISION}), "
                f"virco_init then an unbounded loop of virco_step, {INPUTS}: {verdict}; "
                f"{self.coverage:g} % of the statements reached ({self.seconds:.0f} s)")

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self), "proven": self.proven, "precision": PRECISION,
                "inputs": INPUTS}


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
    design = json.loads((folder / "design.json").read_text(encoding="utf-8"))
    real = design["real"]
    states = state_assertions(design)
    frama_c = _frama_c()
    version = frama_c_version()
    suffix = "f" if real == "float" else ""
    largest = np.finfo(np.float32 if real == "float" else np.float64).max
    with tempfile.TemporaryDirectory(prefix="virco-proof-") as tmp:
        work = Path(tmp)
        for name in ("virco.c", "virco.h"):
            shutil.copyfile(folder / name, work / name)
        driver = (DRIVER.replace("@REAL@", real).replace("@MAX@", repr(float(largest)) + suffix)
                  .replace("@ONE@", "1.0" + suffix).replace("@ZERO@", "0.0" + suffix)
                  .replace("@STATES@", "\n".join("        " + a for a in states)))
        (work / "driver.c").write_text(driver, encoding="utf-8")
        start = time.monotonic()
        # Absolute names: frama-c runs its preprocessor from a folder of its own. NaN and the
        # infinities are values of the analysis, not alarms: the assertions say what is finite.
        out = subprocess.run([frama_c, "-eva", "-eva-precision", str(PRECISION),
                              "-warn-special-float", "none", str(work / "driver.c"),
                              "-main", "main"],
                             cwd=work, capture_output=True, text=True, timeout=TIMEOUT)
        seconds = time.monotonic() - start
    log = out.stdout
    if out.returncode != 0:
        raise RuntimeError(f"frama-c exited with {out.returncode}:\n{(log + out.stderr)[-2000:]}")
    alarms = _count(r"(\d+) alarms? generated by the analysis", log)
    assertions = _count(r"Assertions\s+(\d+) valid\s+(\d+) unknown\s+(\d+) invalid", log)
    coverage = _count(r"statements reached \(out of \d+\): (\d+)% coverage", log)
    return Proof(real=real, alarms=int(alarms[1]),
                 assertions=FIXED_ASSERTIONS + len(states), valid=int(assertions[1]),
                 unknown=int(assertions[2]), invalid=int(assertions[3]),
                 coverage=float(coverage[1]), frama_c=version, seconds=round(seconds, 1))
