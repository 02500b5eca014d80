"""Figure 4: the certificate inside every ``virco generate`` against its eigenvalue work, the
whole test suite (``python -m pytest -q --durations=N``) with the slowest tests named, and the
quick loop (``python -m pytest -q -m "not slow"``) against the README's promise for it
(:data:`QUICK_LOOP_SECONDS`, :data:`QUICK_LOOP_SHARE`; ``tests/test_quick_loop.py`` holds the
README to these and counts the share). (``virco generate`` end to end is a row of figure 5,
:mod:`benchmarks.commands`.)
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["CertificateFigures", "SuiteFigures", "QuickLoopFigures", "QUICK_LOOP",
           "QUICK_LOOP_SECONDS", "QUICK_LOOP_SHARE", "measure_certificate", "measure_suite",
           "measure_quick_loop", "summary_counts"]

ROOT = Path(__file__).resolve().parent.parent
#: The quick loop of the README's "Tests" section, and what it promises on a 2-core machine:
#: at most this long [s], with at least this share of the tests.
QUICK_LOOP = [sys.executable, "-m", "pytest", "-q", "-m", "not slow"]
QUICK_LOOP_SECONDS = 45.0
QUICK_LOOP_SHARE = 0.60


def _seconds(cmd: list[str], cwd: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True, capture_output=True)
    return time.perf_counter() - t0


@dataclasses.dataclass
class SuiteFigures:
    """The test suite's wall time [s], its summary line and its slowest tests."""

    seconds: float
    summary: str
    slowest: list[tuple[float, str]]


def measure_suite(durations: int = 10) -> SuiteFigures:
    """Run the whole suite once (``python -m pytest -q``) and parse ``--durations``."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           f"--durations={durations}"], cwd=ROOT, capture_output=True,
                          text=True)
    seconds = time.perf_counter() - t0
    slowest = [(float(s), name) for s, name in
               re.findall(r"^([\d.]+)s (?:call|setup|teardown)\s+(\S+)", proc.stdout, re.M)]
    summary = next((line.strip("= ") for line in reversed(proc.stdout.splitlines())
                    if re.search(r"\d+ (passed|failed)", line)), "no summary")
    return SuiteFigures(seconds=seconds, summary=summary, slowest=slowest)


def summary_counts(output: str) -> dict[str, int]:
    """The counts of pytest's last summary line (``passed``, ``deselected``, ``failed``, ...)."""
    line = next((line for line in reversed(output.splitlines())
                 if re.search(r"\d+ (passed|failed|error|deselected|tests? collected)", line)),
                "")
    return {word: int(n) for n, word in re.findall(r"(\d+) (\w+)", line)}


@dataclasses.dataclass
class QuickLoopFigures:
    """The quick loop's wall time [s], its summary line, the tests it ran and all of them."""

    seconds: float
    summary: str
    ran: int
    total: int

    @property
    def share(self) -> float:
        return self.ran / self.total if self.total else 0.0

    @property
    def met(self) -> bool:
        return self.seconds <= QUICK_LOOP_SECONDS and self.share >= QUICK_LOOP_SHARE


def measure_quick_loop() -> QuickLoopFigures:
    """Run the quick loop once, as the README gives it (its cache off, so that no run before
    it changes what it does)."""
    t0 = time.perf_counter()
    proc = subprocess.run([*QUICK_LOOP, "-p", "no:cacheprovider"], cwd=ROOT,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    counts = summary_counts(proc.stdout)
    ran = sum(counts.get(word, 0) for word in ("passed", "failed", "skipped", "xfailed",
                                                "xpassed", "error", "errors"))
    summary = next((line.strip("= ") for line in reversed(proc.stdout.splitlines())
                    if re.search(r"\d+ (passed|failed)", line)), "no summary")
    # Its workers (pytest-xdist) do not report what they deselected: all tests, collected.
    every = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q",
                            "-p", "no:cacheprovider"], cwd=ROOT, capture_output=True, text=True)
    return QuickLoopFigures(seconds=seconds, summary=summary, ran=ran,
                            total=summary_counts(every.stdout).get("tests", 0))


@dataclasses.dataclass
class CertificateFigures:
    """CPU time of one robust-stability certificate and of its eigenvalue work alone [s]."""

    certify: float
    eigvals: float
    cases: int

    @property
    def ratio(self) -> float:
        return self.certify / self.eigvals


def measure_certificate(rounds: int = 7) -> CertificateFigures:
    """``certify`` (run inside every ``virco generate``) against ``numpy.linalg.eigvals`` on the
    same stack of closed-loop matrices, timed interleaved; the best of the rounds (CPU time).

    The baseline is the irreducible part: the certificate's overhead is building the loops and
    reducing the radii.
    """
    import numpy as np

    from virco.design.certificate import certify
    from virco.design.device import default_device_path, load_device
    from virco.design.loop import closed_loop
    from virco.design.synthesis import make_design

    design = make_design(load_device(default_device_path()))
    dev = design.device
    cert = certify(design)
    K = np.asarray(cert.K_Oo)
    loop = closed_loop(design, K[None, :, None], cert.factors[:, None, None, :],
                       cert.latencies[None, None, :], dev.latency_max)
    F = loop.F.reshape((-1,) + loop.F.shape[-2:])

    def cpu(f, *args) -> float:
        t = time.process_time()
        f(*args)
        return time.process_time() - t

    best = {"certify": math.inf, "eigvals": math.inf}
    for _ in range(rounds):
        best["certify"] = min(best["certify"], cpu(certify, design))
        best["eigvals"] = min(best["eigvals"], cpu(np.linalg.eigvals, F))
    return CertificateFigures(certify=best["certify"], eigvals=best["eigvals"],
                              cases=int(cert.rho.size))
