"""Design assurance run by ``virco generate``: certificate, hold check, margins, noise figures,
the ES-LKF and the stability of the force-limited loop (:mod:`virco.design.force_limit`).

:func:`assess` refuses a design the certificate does not pass (:class:`CertificateError`, a
``ValueError``, so the command line prints one line and exits 2 before writing anything), or one
that passes it but cannot hold the indenter in the nonlinear closed loop with the saturated
current and the noisy camera (:class:`~virco.design.hold.HoldError`, also a ``ValueError``;
:mod:`virco.design.hold`), and otherwise returns the evidence that goes into ``design.json``.

"Nominal" means one thing throughout: the device's own plant parameters ``m, K_v, K_m, K_e``
(the centre of the certificate's box). The stiffness and the latency of an operating point are
always named beside it. Operating points reported:

* ``K_Oo_min``: the nominal plant at ``K_Oo_min`` (by default no oocyte, the free unstable
  indenter the controller holds between measurements), no camera latency;
* ``worst``: the certificate's worst case (stiffness, latency and plant corner).

Noise is given for the nominal plant at both ends of the stiffness range, ``K_Oo_min`` and
``K_Oo_max``, without latency.
"""

from __future__ import annotations

import dataclasses
import math

from .certificate import Certificate, CertificateError, start_certify
from .control_law import ControlLaw, make_control_law
from .eslkf import ESLKF, make_eslkf
from .force_law import limit_values
from .force_limit import LimitCheck, LimitError, start_check_limited_loop
from .hold import DEPTH as HOLD_DEPTH
from .hold import HoldError, HoldResult, hold_check
from .loop import PLANT_PARAMETERS
from .margins import Margins, margins
from .noise import NoiseFigures, noise_figures
from .synthesis import Design, make_design

__all__ = ["Assurance", "assess", "start_assessment", "PendingAssessment", "Attempt",
           "SIGNIFICANT_DIGITS"]

#: Analysis figures go into design.json rounded to this many significant digits: they are
#: evidence, not firmware constants, and rounding keeps the golden design.json from changing
#: with the last bits of a LAPACK build.
SIGNIFICANT_DIGITS = 7


@dataclasses.dataclass(frozen=True)
class Assurance:
    """The certificate and, for a certified design, its margins, noise figures and hold check,
    the ES-LKF and the stability check of the force-limited loop."""

    certificate: Certificate
    margins: dict[str, Margins]
    noise: dict[str, NoiseFigures]
    hold: HoldResult | None = None
    eslkf: ESLKF | None = None
    force_limit: LimitCheck | None = None

    def to_json(self) -> dict:
        """``{"certificate": ..., "margins": ..., "noise": ..., "hold": ...}`` for
        ``design.json``."""
        return _rounded({
            "certificate": self.certificate.to_json(),
            "margins": {k: m.to_json() for k, m in self.margins.items()},
            "noise": {"unit": "RMS per 1 µm RMS of white camera noise",
                      **{k: n.to_json() for k, n in self.noise.items()}},
            **({} if self.hold is None else {"hold": self.hold.to_json()}),
            **({} if self.eslkf is None else {"eslkf": self.eslkf.to_json()}),
            **({} if self.force_limit is None else {"force_limit": self.force_limit.to_json()}),
        })

    def summary(self) -> list[str]:
        """Lines for the command line."""
        c = self.certificate
        w = c.worst_case()
        lines = [f"certificate: worst spectral radius {w['spectral_radius']:.6f} <= "
                 f"{c.bound:.6f} at K_Oo = {w['K_Oo']:.4g} N/m, latency {w['latency']}, "
                 f"{c.describe_corner(c.factors[c.worst_index[0]])} "
                 f"({c.rho.size} cases)"]
        for name, m in self.margins.items():
            lines.append(f"margins ({name}, K_Oo = {m.K_Oo:.4g} N/m, latency {m.latency}): "
                         f"{m.summary()}")
        for n in self.noise.values():
            lines.append(f"noise (K_Oo = {n.K_Oo:.4g} N/m), per µm RMS of camera noise: "
                         f"{n.current * 1e3:.1f} mA RMS coil current, {n.position:.3f} µm RMS "
                         f"position (at 0.05 µm: {n.current * 0.05e3:.1f} mA, "
                         f"{n.position * 0.05:.4f} µm)")
        if self.hold is not None:
            lines.append(self.hold.summary())
        if self.eslkf is not None:
            e = self.eslkf
            lines.append(f"ES-LKF: camera noise {e.sigma * 1e6:g} µm, force-rate intensity "
                         f"{e.q:g} N^2/s^3, latency {e.latency}: bandwidth {e.w_f:.1f} rad/s, "
                         f"poles |z| <= {max(abs(e.poles)):.4f}, force error "
                         f"{e.force_std * 1e9:.2f} nN RMS (model)")
        if self.force_limit is not None:
            lines.append(self.force_limit.message())
        return lines


def assess(design: Design, law: ControlLaw | None = None) -> Assurance:
    """Certify a design, run the hold check and compute its margins and noise figures.

    Parameters
    ----------
    design : Design
    law : ControlLaw, optional
        The firmware functions of ``design`` (default: made here), run by the hold check.

    Raises
    ------
    CertificateError
        When the certificate refuses the design; the message names the worst case.
    HoldError
        When the design cannot hold the indenter (:mod:`virco.design.hold`).
    LimitError
        When the force-limited loop is not stable somewhere on the grid.
    """
    return start_assessment(design).finish(law)


class Attempt:
    """``fn(*args)`` computed ahead of the checks it follows: its value, or the exception it
    raised, which :meth:`value` raises only where the computation stands in the order."""

    def __init__(self, fn, *args):
        try:
            self._value, self.error = fn(*args), None
        except Exception as exc:  # raised again by value()
            self._value, self.error = None, exc

    def value(self):
        if self.error is not None:
            raise self.error
        return self._value


class PendingAssessment:
    """:func:`assess` under way: the certificate's and the force-limited loop's spectral radii
    (most of the work) are computed in threads (:mod:`virco.design.spectral`) from
    :func:`start_assessment` on, while the caller builds the firmware and :meth:`finish` runs
    the hold check. The outcome, refusals included and in the same order, is :func:`assess`'s:
    what is computed ahead of a check that refuses is dropped."""

    def __init__(self, design: Design):
        self.design = design
        self._cert = Attempt(start_certify, design)
        self._eslkf = Attempt(make_eslkf, design.device)
        self._limit = (None if self._eslkf.error is not None
                       else Attempt(start_check_limited_loop, design, self._eslkf.value()))

    def cancel(self) -> None:
        """Drop the work not yet done and wait for its threads (none outlives the call)."""
        for job in (self._cert, self._limit):
            if job is not None and job.error is None:
                job.value().cancel()

    def finish(self, law: ControlLaw | None = None) -> Assurance:
        """The :class:`Assurance`, or the refusal :func:`assess` names."""
        try:
            return self._finish(law)
        finally:
            self.cancel()

    def _finish(self, law: ControlLaw | None) -> Assurance:
        design = self.design
        dev = design.device
        # Computed while the radii are: the hold check and the figures that need no certificate.
        hold = Attempt(_hold, design, law)
        base = Attempt(lambda: (margins(design, dev.K_Oo_min),
                                 noise_figures(design, dev.K_Oo_min),
                                 noise_figures(design, dev.K_Oo_max)))
        cert = self._cert.value().result()
        if not cert.passed:
            raise CertificateError(cert)
        hold = hold.value()
        if not hold.passed:
            raise HoldError(hold)
        w = cert.worst_case()
        worst_factors = [w["factors"][p] for p in PLANT_PARAMETERS]
        # Also while the force-limited loop's radii are computed.
        worst = Attempt(margins, design, w["K_Oo"], worst_factors, w["latency"])
        eslkf = self._eslkf.value()
        limit = self._limit.value().result()
        if not limit.passed:
            raise LimitError(limit.message() + "; raise safety.K_limit (the stiffness the "
                             "limit assumes) to at least the stiffest oocyte")
        m_min, n_min, n_max = base.value()
        return Assurance(
            certificate=cert,
            margins={
                "K_Oo_min": m_min,
                "worst": worst.value(),
            },
            noise={"K_Oo_min": n_min, "K_Oo_max": n_max},
            hold=hold,
            eslkf=eslkf,
            force_limit=limit,
        )


def start_assessment(design: Design) -> PendingAssessment:
    """Start :func:`assess` (:class:`PendingAssessment`); ``finish(law)`` completes it."""
    return PendingAssessment(design)


def _hold(design: Design, law: ControlLaw | None) -> HoldResult:
    dev = design.device
    hold_law = law if law is not None else make_control_law(design)
    if dev.F_max < 2.0 * dev.K_Oo_max * HOLD_DEPTH:
        # The force limit would arm and stop the test short of its depth (it is meant to): the
        # hold check is of the current, so it runs with the limit out of the way.
        # (The device as it is, the limit alone moved: nothing else is validated again.)
        unlimited = dataclasses.replace(dev, values={**dev.values, "safety.F_max": 1e-4})
        hold_law = _limit_moved(hold_law, unlimited, make_eslkf(dev))
    return hold_check(design, hold_law)


def _limit_moved(law: ControlLaw, device, eslkf: ESLKF) -> ControlLaw:
    """``make_control_law(make_design(device))``, from ``law``: the law of a device that
    differs from ``device`` in its force limit alone, and ``eslkf``, that device's filter (the
    filter and the design do not depend on the limit). The same functions, the limit's
    entries of the parameter table recomputed (:func:`virco.design.force_law.limit_values`);
    a law without those entries is built again."""
    values = limit_values(device, eslkf)
    if not set(values) <= {c.name for c in law.constants}:
        return make_control_law(make_design(device))
    constants = tuple(dataclasses.replace(c, value=values[c.name]) if c.name in values else c
                      for c in law.constants)
    return dataclasses.replace(law, constants=constants)


def _rounded(obj):
    """A JSON tree with every float rounded to :data:`SIGNIFICANT_DIGITS`."""
    if isinstance(obj, float):
        if obj == 0.0 or not math.isfinite(obj):
            return obj
        return float(f"{obj:.{SIGNIFICANT_DIGITS}g}")
    if isinstance(obj, dict):
        return {k: _rounded(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v) for v in obj]
    return obj
