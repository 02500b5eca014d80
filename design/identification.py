"""Identification of the indenter's plant parameters from recorded experiments (Section II).

Without oocyte, eq. (3) is ``m x'' + K_v x' + K_m (x - x_u) = K_e i``. The mass ``m`` comes from
the balance; the motion then determines the m-relative parameters ``K_v/m``, ``K_m/m``, ``K_e/m``.

The fits are :func:`virco.design.free_response.fit_free` (``K_v``, ``K_m``, ``x_u``) and
:func:`virco.design.current_steps.fit_steps` (``K_e``); intervals as in
:mod:`virco.design.estimate`; the device file as :func:`virco.design.device_file.device_file_text`
writes it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .current_steps import MIN_SEGMENT, StepsFit, fit_steps
from .device import Device, plausibility
from .device_file import device_file_text
from .estimate import CONFIDENCE, Estimate, estimate
from .free_response import MIN_FREE_SAMPLES, FreeFit, camera_noise, fit_free
from .records import Record

__all__ = ["Identification", "PRECISION_WARNING", "identify", "identify_files"]

#: Relative CI half-width above which the result carries a warning to record again.
PRECISION_WARNING = 0.03


@dataclasses.dataclass(frozen=True)
class Identification:
    """The identified plant of one indenter: ``m, K_v, K_m, K_e, x_u`` with intervals."""

    m: Estimate
    K_v: Estimate
    K_m: Estimate
    K_e: Estimate
    x_u: Estimate
    free: FreeFit
    steps: StepsFit | None
    warnings: list

    @property
    def estimates(self) -> tuple[Estimate, ...]:
        return (self.m, self.K_v, self.K_m, self.K_e, self.x_u)

    def __repr__(self) -> str:
        parts = ", ".join(f"{e.name} = {e.value:.4g} {e.unit}"
                          + (f" ± {e.relative * 100:.2g} %" if e.half_width and e.unit != "m"
                             else "") for e in self.estimates)
        return f"Identification({parts}; {len(self.warnings)} warnings)"

    @property
    def sigma_camera(self) -> Estimate:
        """The camera noise seen in the free response (:func:`camera_noise`); reported, not
        written into the device: the ``[force]`` section stays the base device's."""
        return camera_noise(self.free)

    def overrides(self) -> dict:
        """The device keys this identification sets."""
        return {e.name: e.value for e in self.estimates}

    def device(self, base: Device, name: str = "identified") -> Device:
        """``base`` (target, observer, controller, ... values) with the identified plant.

        Raises
        ------
        DeviceError
            An identified value breaks its key's rule or plausible range: named with the
            records it came from (a unit slip in a record, or a wrong mass, which scales
            ``K_v``, ``K_m`` and ``K_e`` alike).
        """
        from .device import DeviceError, field

        for e in self.estimates:
            f = field(e.name)
            problem = ("breaks the rule: must be " + f.rule if not f.check(e.value)
                       else plausibility(f, e.value))
            if problem:
                problem = problem.split("; did you type")[0]  # not typed: fitted
                raise DeviceError(f"{e.source}: identified {f.name} = {e.value:.6g} {f.unit} "
                                  f"{problem} (is the mass, {self.m.value:g} kg, right? K_v, "
                                  f"K_m and K_e scale with it; are the records in s, m, A?)")
        dev = base.with_overrides(**self.overrides())
        return Device(name=name, values=dev.values, source=dev.source)

    def format(self) -> str:
        f = self.free
        lines = [f"free response: {f.n} frames, residual RMS {f.residual_rms * 1e6:.3f} µm, "
                 f"poles {f.poles[0]:+.4g} {f.poles[1]:+.4g} 1/s (initial guess K_v/m = "
                 f"{f.start[0]:.4g} 1/s, K_m/m = {f.start[1]:.4g} 1/s² from the "
                 f"{f.start_method}), held current {f.i_held:g} A"]
        if self.steps is not None:
            s = self.steps
            currents = ", ".join(f"{c:g}" for c in s.currents)
            lines.append(f"steps: {len(s.segments)} held-current segments ({currents} A), "
                         f"{s.n} frames, residual RMS {s.residual_rms * 1e6:.3f} µm; x_u implied "
                         f"{s.x_u.value * 1e6:.4g} µm")
        lines += [e.format() for e in self.estimates]
        lines.append(self.sigma_camera.format())
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_json(self) -> dict:
        out = {e.name: e.to_json() for e in self.estimates}
        out["method"] = {
            "confidence": CONFIDENCE,
            "free_response": "nonlinear least squares (Levenberg-Marquardt) on the exact solution "
                             "of eq. (3); initial guess from the linear recursion fit",
            "steps": "linear least squares of held-current segments at the free response's "
                     "poles; K_e = K_m * dx_eq/di",
            "intervals": "linearised: s^2 (J^T J)^-1, Student t; K_v, K_m uncertainty "
                         "propagated into K_e by the delta method",
        }
        out["free_response"] = {"frames": self.free.n, "residual_rms_m": self.free.residual_rms,
                                "poles": self.free.poles.tolist(), "held_current_A":
                                self.free.i_held}
        if self.steps is not None:
            out["steps"] = {"frames": self.steps.n, "segments": len(self.steps.segments),
                            "currents_A": self.steps.currents,
                            "residual_rms_m": self.steps.residual_rms,
                            "x_u_implied": self.steps.x_u.to_json()}
        out["sigma_camera"] = self.sigma_camera.to_json()
        out["warnings"] = list(self.warnings)
        return out


def identify(free: Record, m: float, steps: Record | None = None, x_u: float | None = None,
             base: Device | None = None) -> Identification:
    """Identify the plant from a free response (and a steps record for ``K_e``).

    Parameters
    ----------
    free : Record
        The free response.
    m : float
        Mass from the balance [kg].
    steps : Record, optional
        Constant-current steps; without it ``K_e`` is the base device's (not identified).
    x_u : float, optional
        Known unstable equilibrium [m]; otherwise fitted from the free response.
    base : Device, optional
        Where ``K_e`` comes from without a steps record (default: Table I).
    """
    if not (math.isfinite(m) and m > 0.0):
        raise ValueError(f"mass {m!r} kg: must be finite and > 0")
    fit = fit_free(free, m, x_u)
    warnings = []
    if steps is not None:
        sfit = fit_steps(steps, m, fit, x_u)
        K_e = sfit.K_e
    else:
        if base is None:
            from .device import default_device_path, load_device
            base = load_device(default_device_path())
        sfit = None
        K_e = estimate("K_e", base.K_e, 0.0, 1, "N/A", f"base device {base.name} "
                        "(not identified: no steps record)")
    if x_u is not None:
        xu = estimate("x_u", x_u, 0.0, 1, "m", "given (--x-u)")
    elif fit.i_held == 0.0:
        xu = dataclasses.replace(fit.x_eq, name="x_u")
    else:
        # x_u = x_eq - K_e i_f / K_m: delta method over (K_m/m, x_eq) and K_e's own variance.
        Km = fit.K_m.value
        g = np.array([0.0, K_e.value * fit.i_held / (Km * Km) * m, 1.0])
        var = g @ fit.cov @ g + (fit.i_held / Km) ** 2 * K_e.std ** 2
        xu = estimate("x_u", fit.x_eq.value - K_e.value * fit.i_held / Km, math.sqrt(var),
                       fit.dof, "m", fit.source + " and K_e (held current)")
    mass = estimate("m", m, 0.0, 1, "kg", "balance (--mass)")
    for e in (fit.K_v, fit.K_m, K_e):
        if e.std > 0 and e.relative > PRECISION_WARNING:
            warnings.append(f"{e.name} is known to ±{e.relative * 100:.1f} % only (95 %): record "
                            f"again, longer or released further from x_u")
    if sfit is not None and x_u is None:
        diff = sfit.x_u.value - xu.value
        tol = math.hypot(sfit.x_u.half_width, xu.half_width)
        if abs(diff) > tol:
            warnings.append(f"the steps imply x_u = {sfit.x_u.value * 1e6:.4g} µm, the free "
                            f"response {xu.value * 1e6:.4g} µm ({diff * 1e6:+.3g} µm, beyond "
                            f"their intervals): did the magnets move between the records?")
    return Identification(m=mass, K_v=fit.K_v, K_m=fit.K_m, K_e=K_e, x_u=xu, free=fit,
                          steps=sfit, warnings=warnings)


#: A record's mean frame interval may differ from the device's sampling period by this factor
#: at most (a camera run at another rate); beyond it the times are in another unit.
FRAME_INTERVAL_FACTOR = 10.0


def check_frame_interval(record, Ts: float) -> None:
    """Refuse a record whose frames are not about ``Ts`` (the camera's frame interval) apart:
    its times are in another unit than seconds, and every value identified from it would be
    wrong by a power of that factor.

    Raises
    ------
    RecordError
        Naming the record, its interval, the device's and the unit its times look to be in.
    """
    from .records import RecordError

    ratio = record.Ts / Ts
    if 1 / FRAME_INTERVAL_FACTOR <= ratio <= FRAME_INTERVAL_FACTOR:
        return
    units = {1e3: "ms", 1e6: "µs", 1e-3: "ks"}
    unit = next((u for f, u in units.items() if f / 3 <= ratio <= f * 3), None)
    hint = (f": are its times in {unit}? (t is in s)" if unit else
            ": the record and the device are of different cameras")
    raise RecordError(f"{record.source}: frames {record.Ts:.3g} s apart, {ratio:.3g} times the "
                      f"device's sampling.Ts = {Ts:g} s (the camera's frame interval; at most "
                      f"{FRAME_INTERVAL_FACTOR:g} times more or less){hint}")


def identify_files(free_response, mass: float, steps=None, x_u: float | None = None,
                   base=None, name: str = "identified"):
    """Read the records, identify, and make the device and its file text.

    Parameters
    ----------
    free_response, steps : path
        The records (``steps`` optional).
    mass : float
        [kg].
    x_u : float, optional
        [m].
    base : path, optional
        Device file for everything but the plant (default: Table I).
    name : str
        Name of the identified device.

    Returns
    -------
    (Identification, Device, str, dict)
        The identification, the device, its TOML text and the records by role.

    Raises
    ------
    RecordError, DeviceError
        A bad record, or identified values that break a device rule (e.g. ``x_u`` outside the
        field of view).
    """
    from .device import default_device_path, load_device
    from .records import read_record

    base_dev = load_device(base or default_device_path())
    records = {"free response": read_record(free_response, ("t", "x"), MIN_FREE_SAMPLES)}
    if steps is not None:
        records["steps"] = read_record(steps, ("t", "x", "i"), 2 * MIN_SEGMENT)
    for r in records.values():
        check_frame_interval(r, base_dev.Ts)
    ident = identify(records["free response"], mass, records.get("steps"), x_u, base_dev)
    device = ident.device(base_dev, name)
    return ident, device, device_file_text(ident, base_dev, records), records
