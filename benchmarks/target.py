"""Figure 2: instructions per ``virco_step`` on the Cortex-M4F under QEMU, generated float
against the hand-written float controller, with flash and stack of both.

The measurement is the processor-in-the-loop benchmark of the microcontroller work
(:mod:`benchmarks.target_instructions`, :mod:`virco.harness.runners.pil`); this module only picks
the
rows figure 2 compares. It needs ``arm-none-eabi-gcc`` and ``qemu-system-arm``.
"""

from __future__ import annotations

import shutil

__all__ = ["available", "measure"]

GENERATED, HAND, BEFORE = "generated float", "hand-written float", "generated float, CasADi printer"


def available() -> str | None:
    """None when the cross toolchain and QEMU are installed, else what is missing."""
    missing = [t for t in ("arm-none-eabi-gcc", "qemu-system-arm") if shutil.which(t) is None]
    return ", ".join(missing) + " not installed" if missing else None


def measure(steps: int = 500) -> dict[str, dict]:
    """Rows of :func:`benchmarks.target_instructions.measure` by variant name."""
    from . import target_instructions
    return {row["variant"]: row for row in target_instructions.measure(steps)}
