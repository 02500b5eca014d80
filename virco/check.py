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
    """

    name: str
    status: str
    requirement: str
    measured: dict = dataclasses.field(default_factory=dict)
    reason: str | None = None

    def to_json(self) -> dict:
        return {"status": self.status, "requirement": self.requirement,
                "measured": self.measured, "reason": self.reason}

    def line(self) -> str:
        tail = f": {self.reason}" if self.reason else ""
        return f"{self.status.upper():7} {self.name}{tail}"
