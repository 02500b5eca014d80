"""The outcome of one check of a build: what was required, what was measured, the verdict.

Shared by :mod:`virco.build`, which runs the checks, and :mod:`virco.report`, which writes them
up (and runs the check of its own figures): a module of its own, so neither imports the other.
"""

from __future__ import annotations

import dataclasses

__all__ = ["Check"]


@dataclasses.dataclass
class Check:
    """Outcome of one check.

    Attributes
    ----------
    name : str
    status : {'passed', 'failed', 'skipped'}
    requirement : str
        What was checked, with its tolerance.
    measured : dict
        The numbers measured (SI units; keys say what).
    reason : str or None
        Why it failed or was skipped.
    seconds : float or None
        How long the check took (wall time), shown on its line as it finishes; never in the
        manifest or the report, which two builds of the same inputs write byte for byte.
    """

    name: str
    status: str
    requirement: str
    measured: dict = dataclasses.field(default_factory=dict)
    reason: str | None = None
    seconds: float | None = dataclasses.field(default=None, compare=False)

    def to_json(self) -> dict:
        return {"status": self.status, "requirement": self.requirement,
                "measured": self.measured, "reason": self.reason}

    def line(self) -> str:
        took = f" ({self.seconds:.1f} s)" if self.seconds is not None else ""
        tail = f": {self.reason}" if self.reason else ""
        return f"{self.status.upper():7} {self.name}{took}{tail}"
