"""An identified value with its confidence interval.

Confidence intervals (95 %, two-sided)
    Linearised least squares: covariance ``s² (JᵀJ)⁻¹`` with the Jacobian ``J`` at the optimum
    and the residual variance ``s² = RSS/(n - p)``, half-width ``t_{0.975, n-p} σ`` (Student). For
    ``K_e`` (and ``x_u`` from a held current) the uncertainty of the ``K_v, K_m`` it was computed
    with is propagated (delta method, gradient by central differences) and added. The mass is
    taken as exact: its own uncertainty scales every parameter alike. Assumed: white, zero-mean
    reading errors. Pixel quantisation (0.5 µm, with 0.05 µm of sub-pixel noise) is not white
    where the indenter creeps across a pixel in many frames, right after the release, where the
    information on ``K_v`` lies. Measured on 200 simulated pairs of records (the simulation of
    ``tests/test_identify.py``): released 200 µm from ``x_u`` and recorded to 2 mm, each interval
    covers the truth in 94-95 % of them, as stated; released 100 µm away, in 91-93 %.
"""

from __future__ import annotations

import dataclasses
import math

import scipy.stats

__all__ = ["CONFIDENCE", "Estimate", "estimate"]

#: Level of the confidence intervals.
CONFIDENCE = 0.95


@dataclasses.dataclass(frozen=True)
class Estimate:
    """One identified value with its 95 % confidence interval (SI units).

    ``std`` is 0 for a value that was given (mass, ``--x-u``) or taken from the base device.
    """

    name: str
    value: float
    std: float
    half_width: float
    unit: str
    source: str

    @property
    def interval(self) -> tuple[float, float]:
        return (self.value - self.half_width, self.value + self.half_width)

    @property
    def relative(self) -> float:
        """Half-width over |value| (inf for a zero value)."""
        return self.half_width / abs(self.value) if self.value != 0.0 else math.inf

    def covers(self, truth: float) -> bool:
        lo, hi = self.interval
        return lo <= truth <= hi

    def format(self) -> str:
        if self.half_width == 0.0:
            return f"{self.name:<4} = {self.value:.6g} {self.unit}  ({self.source})"
        lo, hi = self.interval
        # A position's relative error means nothing: its origin is the camera's.
        rel = "" if self.unit == "m" else f" = ±{self.relative * 100:.2f} %"
        return (f"{self.name:<4} = {self.value:.6g} {self.unit} ± {self.half_width:.3g}{rel}  "
                f"(95 % CI [{lo:.6g}, {hi:.6g}]; {self.source})")

    def to_json(self) -> dict:
        return {"value": self.value, "std": self.std, "ci95": list(self.interval),
                "unit": self.unit, "source": self.source}



def estimate(name, value, std, dof, unit, source) -> Estimate:
    """An :class:`Estimate` with the Student-t half-width of ``dof`` degrees of freedom."""
    t = float(scipy.stats.t.ppf(0.5 + CONFIDENCE / 2.0, max(dof, 1))) if std > 0 else 0.0
    return Estimate(name, float(value), float(std), t * float(std), unit, source)
