"""Device files: the identified parameters of one EggSense indenter and its VIRCO tuning.

A device file is TOML with SI units and the paper's symbols. :data:`SCHEMA` is the one place where
each key's meaning, unit, rule and default (if any) is written; the loader, the validation
messages, ``design.json`` and the documentation all read it from here.

Keys without a default are required; a file with exactly those keys is complete. Unknown sections
and keys are rejected, so a typo cannot be silently ignored.
"""

from __future__ import annotations

import dataclasses
import math
import re
import reprlib
import tomllib
from pathlib import Path
from collections.abc import Callable, Mapping
from typing import Any

from .user_file import read_user_text

__all__ = [
    "DeviceError",
    "Field",
    "SCHEMA",
    "Device",
    "load_device",
    "device_from_mapping",
    "default_device_path",
    "CAMERA_PIXEL",
    "plausibility",
    "check_value",
    "field",
]


class DeviceError(ValueError):
    """A device file, or a value overriding one, breaks a rule of :data:`SCHEMA`."""


_REQUIRED = object()


@dataclasses.dataclass(frozen=True)
class Field:
    """One key of a device file.

    Parameters
    ----------
    section, key : str
        Where the value lives in the TOML file (``[section] key = ...``).
    unit : str
        SI unit, ``"-"`` for a dimensionless number or a choice.
    meaning : str
        What the value is, in the paper's words where it has them.
    rule : str
        The validation rule, as shown in error messages.
    check : callable
        Returns True when the (already type-checked) value satisfies ``rule``.
    default : object
        Value used when the key is absent; ``_REQUIRED`` for a required key.
    choices : tuple of str, optional
        For string keys, the accepted values.
    integer : bool
        The value is a whole number (a count); stored as ``int``.
    lo, hi : float, optional
        The physically plausible range ``[lo, hi]`` (in ``unit``) of a number. A value that
        satisfies ``rule`` but lies outside it is refused as implausible, with a hint when it
        looks like a unit slip (mA typed for A, ms for s, mg for kg, µm for m, ...); see
        :func:`plausibility`.
    pattern : str, optional
        For free-text keys (not a choice), the regular expression the whole value must match.
    """

    section: str
    key: str
    unit: str
    meaning: str
    rule: str
    check: Callable[[Any], bool]
    default: Any = _REQUIRED
    choices: tuple[str, ...] = ()
    integer: bool = False
    lo: float | None = None
    hi: float | None = None
    pattern: str | None = None

    @property
    def required(self) -> bool:
        return self.default is _REQUIRED

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}"


def _finite(v: float) -> bool:
    return math.isfinite(v)


def _positive(v: float) -> bool:
    return math.isfinite(v) and v > 0.0


def _nonnegative(v: float) -> bool:
    return math.isfinite(v) and v >= 0.0


def _num(section, key, unit, meaning, rule, check, default=_REQUIRED, span=(None, None)):
    return Field(section, key, unit, meaning, rule, check, default, lo=span[0], hi=span[1])


def _count(section, key, meaning, rule, check, default=_REQUIRED, span=(None, None)):
    return Field(section, key, "-", meaning, rule, check, default, integer=True, lo=span[0],
                 hi=span[1])


def _choice(section, key, meaning, choices, default):
    return Field(section, key, "-", meaning, "one of " + ", ".join(repr(c) for c in choices),
                 lambda v, c=choices: v in c, default, tuple(choices))


#: The EggSense camera's pixel pitch in the object plane [m]: the resolution of a reading, below
#: which no plausibility threshold on readings can be meaningful.
CAMERA_PIXEL = 0.5e-6
#: Largest count limit (2^24 frames, 4.7 hours at 1 ms): far beyond any plausible fault
#: tolerance. (The firmware's counts are int32 in both real types; the limit also keeps them
#: exact where a host reads them back as a float.)
MAX_COUNT = 2 ** 24
#: Largest stiffness grid of the certificate: at 10000 points (17 plant corners, 2 latencies)
#: it takes about 5 s on one core.
MAX_K_OO_POINTS = 10_000
#: Largest n_K_Oo * (latency_max + 1)^2: the certificate's work, about 5 s on one core.
CERTIFICATE_WORK = 40_000
#: A serial number: what the factory engraves and the firmware reports (``VIRCO_SERIAL``).
SERIAL_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,31}"
SERIAL_RULE = ("1 to 32 characters from A-Z, a-z, 0-9, '.', '_', '-', the first a letter or "
               "digit")

FINITE = "finite"
POSITIVE = "finite and > 0"
NONNEGATIVE = "finite and >= 0"

#: Every key a device file may hold, in file order.
SCHEMA: tuple[Field, ...] = (
    _num("plant", "m", "kg", "indenter mass, weighed on a precision balance", POSITIVE, _positive,
         span=(1e-7, 1e-3)),
    _num("plant", "K_v", "N*s/m", "viscous friction of the indenter in the culture medium",
         NONNEGATIVE, _nonnegative, span=(0.0, 1e-2)),
    _num("plant", "K_m", "N/m", "magnetic spring stiffness, negative for the unstable spring",
         FINITE, _finite, span=(-0.1, 0.1)),
    _num("plant", "K_e", "N/A", "coil electric stiffness: force per ampere of coil current",
         POSITIVE, _positive, span=(1e-9, 1e-4)),
    _num("plant", "x_u", "m", "unstable equilibrium position in the camera frame", FINITE, _finite,
         span=(-1e-2, 1e-2)),
    _num("target", "K_m_c", "N/m", "target model stiffness K_m^c of eq. (5)", POSITIVE, _positive,
         span=(1e-5, 1.0)),
    _num("target", "K_v_c", "N*s/m", "target model friction K_v^c of eq. (5)", POSITIVE, _positive,
         span=(1e-7, 0.1)),
    _num("observer", "w0", "rad/s", "GeLESO setting parameter w_0", POSITIVE, _positive,
         span=(1.0, 1e4)),
    _choice("observer", "gains",
            "GeLESO gains: 'paper' is L = [4w0, 6w0^2, 4w0^3, w0^4] as in the paper (what runs on "
            "the instrument); 'exact' places all four observer poles at -w0",
            ("paper", "exact"), "paper"),
    _num("controller", "K_i", "A/(m*s)", "integral gain on the tracking error x_ref - x_hat",
         NONNEGATIVE, _nonnegative, span=(0.0, 1e7)),
    _num("controller", "i_max", "A", "coil current limit, symmetric", POSITIVE, _positive,
         span=(0.01, 20.0)),
    _num("sampling", "Ts", "s", "camera and control period", POSITIVE, _positive,
         span=(1e-5, 1e-2)),
    _choice("sampling", "method",
            "discretisation of the continuous GeLESO (10): exact zero-order hold, Tustin "
            "(bilinear) or forward Euler",
            ("zoh", "tustin", "euler"), "zoh"),
    _num("faults", "x_min", "m",
         "lower edge of the camera's field of view: a reading or reference below it is "
         "physically impossible and rejected", FINITE, _finite, -1.0e-3, span=(-1e-2, 1e-2)),
    _num("faults", "x_max", "m",
         "upper edge of the camera's field of view: a reading or reference above it is "
         "rejected", FINITE, _finite, 1.0e-3, span=(-1e-2, 1e-2)),
    _num("faults", "max_jump", "m",
         "largest plausible distance between a reading and the observer's prediction for it; "
         "a reading further away is rejected and the observer coasts on its prediction (no "
         "finer than two camera pixels)", POSITIVE, _positive, 5.0e-6,
         span=(2 * CAMERA_PIXEL, 1e-3)),
    _count("faults", "max_rejected",
           "consecutive returning readings that are not self-consistent (each further than "
           "max_jump from the one before) after which the controller latches a fault and "
           "stays in the safe state until virco_init",
           f"a whole number in [1, {MAX_COUNT}] (2^24)",
           lambda v: 1 <= v <= MAX_COUNT, 10, span=(1, MAX_COUNT)),
    # Camera dropouts, frozen readings and re-acquisition (docs/firmware.md, "Safety envelope").
    _num("faults", "max_dropout", "s",
         "longest time without a usable reading (missing, rejected or frozen) that the "
         "controller coasts through on its prediction, holding the reference; beyond it the "
         "fault latches", POSITIVE, _positive, 0.2, span=(1e-3, 10.0)),
    _num("faults", "reseed_jump", "m",
         "a fresh reading further than this from the prediction (and within max_jump) "
         "re-seeds the observer at once, bumplessly, instead of correcting it through its "
         "gains, whose virtual input would ring on the error: the camera returning from a "
         "freeze that was not recognised", POSITIVE, _positive, 1e-6, span=(0.5e-6, 1e-3)),
    _num("faults", "max_coast", "s",
         "longest time without a usable reading that the controller coasts on its prediction; "
         "beyond it, and until a reading is used again, it is in the safe state (the fault "
         "latches only at max_dropout): the unstable spring makes a blind prediction drift",
         POSITIVE, _positive, 0.05, span=(1e-3, 10.0)),
    _num("faults", "acquire_time", "s",
         "for this long after virco_init every fresh reading corrects the observer, however "
         "far from its prediction (no re-seed, no jump rule): the host's init says the camera "
         "is back, and an indenter still moving fast after a latch is caught only by an "
         "observer that follows it (at least one sample)",
         POSITIVE, _positive, 0.03, span=(1e-3, 1.0)),
    _count("faults", "reseed_frames",
           "consecutive self-consistent returning readings (each within max_jump of the one "
           "before) from which a coasting observer re-seeds itself when they are far from its "
           "prediction", "a whole number in [1, 1000]", lambda v: 1 <= v <= 1000, 5,
           span=(1, 1000)),
    _num("faults", "freeze_min_run", "s",
         "shortest run of identical readings the frozen-camera detector ever judges frozen",
         POSITIVE, _positive, 0.03, span=(1e-3, 60.0)),
    _num("faults", "freeze_factor", "-",
         "how many recent mean intervals between changing readings a run of identical "
         "readings may last beyond freeze_min_run before the frozen-camera detector judges it "
         "frozen",
         NONNEGATIVE, _nonnegative, 15.0, span=(0.0, 100.0)),
    _num("faults", "freeze_mean_max", "s",
         "longest the frozen-camera detector counts the recent mean interval between "
         "changing readings (bounds the detection time of a quiet camera)",
         POSITIVE, _positive, 0.025, span=(1e-3, 10.0)),
    _num("faults", "freeze_memory", "-",
         "how many changes of the reading the frozen-camera detector's mean interval between "
         "them averages over (a running average)", "finite and >= 1",
         lambda v: math.isfinite(v) and v >= 1.0, 8.0, span=(1.0, 1e4)),
    _num("faults", "freeze_mean_start", "s",
         "mean interval between changing readings the frozen-camera detector assumes at init, "
         "before the camera has shown its own", POSITIVE, _positive, 0.005, span=(1e-3, 10.0)),
    _num("faults", "freeze_force", "N",
         "growth of the coil's push towards the oocyte (K_e times the current) since the "
         "reading last changed beyond which the frozen-camera detector judges a run of "
         "identical readings at least freeze_min_run long frozen (holding a still indenter "
         "needs the oocyte to push back as much harder, and a creeping oocyte's force only "
         "relaxes)",
         POSITIVE, _positive, 15.0e-9, span=(1e-11, 1e-5)),
    _num("faults", "freeze_quiet_mean", "s",
         "a camera whose recent mean interval between changing readings is at least this "
         "long is quiet (its readings change with the indenter's motion, not with noise): a "
         "run of its readings is not judged frozen by its length, only by the reference's "
         "move (freeze_ref_move) or the push (freeze_force)", NONNEGATIVE, _nonnegative, 0.0015,
         span=(0.0, 0.5)),
    _num("faults", "freeze_ref_move", "m",
         "a run of identical readings at least freeze_min_run long is judged frozen once the "
         "host's reference has moved this far since the reading last changed (a live camera "
         "would have seen the indenter follow); a quiet camera's run only so or by the push, "
         "since a still indenter read by a quiet camera is not a frozen camera (more than 0: "
         "a move compared with 0 would count the rounding of the reference's arithmetic)",
         POSITIVE, _positive, 0.3e-6, span=(1e-9, 1e-4)),
    _num("faults", "freeze_probe_speed", "m/s",
         "with no oocyte held back, a run of identical readings at least freeze_min_run long "
         "moves the law's reference away from the oocyte this fast, so that a live camera sees "
         "the indenter follow (0: no probe)", NONNEGATIVE, _nonnegative, 5e-6,
         span=(0.0, 1e-3)),
    _num("faults", "freeze_probe_move", "m",
         "a run probed (freeze_probe_speed) for as long as it takes to move the law's "
         "reference this far, with no oocyte held back throughout, is judged frozen",
         POSITIVE, _positive, 0.5e-6, span=(1e-8, 1e-4)),
    # Robust-stability certificate (design/certificate.py): the range it must hold over.
    _num("certificate", "K_Oo_min", "N/m",
         "softest elastic oocyte of the certified stiffness range (0: no oocyte, the free "
         "unstable indenter)", NONNEGATIVE, _nonnegative, 0.0, span=(0.0, 1.0)),
    _num("certificate", "K_Oo_max", "N/m",
         "stiffest elastic oocyte of the certified stiffness range (the paper measures up to "
         "0.05 N/m)", NONNEGATIVE, _nonnegative, 0.05, span=(0.0, 1.0)),
    _count("certificate", "n_K_Oo",
           "number of stiffnesses of the certificate's grid, evenly spaced over "
           "[K_Oo_min, K_Oo_max]", f"a whole number in [2, {MAX_K_OO_POINTS}] (the certificate "
           "then takes seconds)", lambda v: 2 <= v <= MAX_K_OO_POINTS, 201,
           span=(2, MAX_K_OO_POINTS)),
    _num("certificate", "uncertainty", "-",
         "relative deviation of the true m, K_v, K_m, K_e from the device values; the "
         "certificate checks every corner of the box (and its centre)",
         "finite, >= 0 and < 1", lambda v: math.isfinite(v) and 0.0 <= v < 1.0, 0.10,
         span=(0.0, 0.5)),
    Field("certificate", "latency_max", "samples",
          "largest camera latency certified: the observer reads x(t_k - j Ts), j = 0..latency_max",
          "a whole number in [0, 10]", lambda v: 0 <= v <= 10, 1, integer=True, lo=0, hi=10),
    _num("certificate", "tau_max", "s",
         "slowest closed-loop time constant allowed: the spectral radius must not exceed "
         "exp(-Ts/tau_max)", POSITIVE, _positive, 1.0, span=(1e-3, 1e3)),
    # PID baseline of Section III (design/pid.py), for simulation only: exact discrete pole
    # placement on model (4) at one nominal stiffness. Read by no other law.
    _num("pid", "K_Oo_nominal", "N/m",
         "the one oocyte stiffness the PID baseline is designed for, in model (4)",
         NONNEGATIVE, _nonnegative, 0.02, span=(0.0, 1.0)),
    _num("pid", "omega_n", "rad/s",
         "natural frequency of the PID loop's dominant closed-loop pole pair at K_Oo_nominal",
         POSITIVE, _positive, 45.0, span=(0.1, 1e4)),
    _num("pid", "zeta", "-", "damping ratio of that pair", "finite, > 0 and < 1",
         lambda v: math.isfinite(v) and 0.0 < v < 1.0, 0.7, span=(0.05, 0.99)),
    _num("pid", "p_3", "rad/s",
         "third closed-loop pole of the PID loop, at -p_3 (the integral action's)",
         POSITIVE, _positive, 45.0, span=(0.1, 1e4)),
    _num("pid", "p_4", "rad/s",
         "fourth closed-loop pole, at -p_4 (the derivative filter's; its time constant "
         "follows from the placement)", POSITIVE, _positive, 90.0, span=(0.1, 1e4)),
    # Force measurement: the ES-LKF of design/eslkf.py (docs/design.md, "The ES-LKF").
    _num("force", "sigma_camera", "m",
         "RMS of the camera's position noise the ES-LKF assumes (white; include the "
         "quantisation, step^2/12; virco identify reports it from the free response)",
         POSITIVE, _positive, 0.05e-6, span=(1e-9, 1e-5)),
    _num("force", "q_force_rate", "N^2/s^3",
         "intensity of the white noise driving the rate of F_Oo (integrated random walk): "
         "larger follows force changes faster, with more noise",
         POSITIVE, _positive, 2.0e-14, span=(1e-20, 1e-8)),
    _count("force", "latency",
           "camera latency the ES-LKF models: the reading of frame k shows the position at "
           "frame k - latency", "a whole number in [0, 10]", lambda v: 0 <= v <= 10, 1,
           span=(0, 10)),
    # Force-limited indentation (design/force_limit.py).
    _num("safety", "F_max", "N",
         "largest force the indenter may apply to the oocyte (-F_Oo, by the ES-LKF): the "
         "reference is capped so that it is not exceeded", POSITIVE, _positive, 1.0e-6,
         span=(1e-9, 1e-4)),
    _num("safety", "K_limit", "N/m",
         "stiffness the force limiter assumes: once the force reaches F_max/2 the reference "
         "may run at most (F_max - force)/K_limit ahead of the indenter, which keeps any "
         "oocyte up to this stiffness below F_max", POSITIVE, _positive, 0.05,
         span=(1e-4, 10.0)),
    # The safe state of a frozen camera or a latched fault (docs/firmware.md, "Safe state").
    _num("safety", "i_retract", "A",
         "current of the safe state: it pulls the indenter away from the oocyte (towards -x) "
         "with a force K_e*i_retract, which outweighs the unstable spring up to "
         "K_e*i_retract/|K_m| beyond x_u", NONNEGATIVE, _nonnegative, 0.05, span=(0.0, 2.0)),
    _num("safety", "retract_ramp", "s",
         "the safe state's current ramps from the hold current to -i_retract over this time, "
         "so that a stiff oocyte does not catapult the indenter out", POSITIVE, _positive, 0.2,
         span=(1e-3, 10.0)),
    _num("safety", "F_free", "N",
         "the safe state skips its ramp and retracts at once while the ES-LKF's force on the "
         "oocyte (-F_Oo) is below this: an indenter that holds no oocyte back cannot be thrown "
         "out, and the unstable spring is quick", POSITIVE, _positive, 2.0e-8,
         span=(1e-10, 1e-5)),
    _num("safety", "hold_tau", "s",
         "time constant of the hold current, the running average of the current over the "
         "samples whose reading changed, from which the safe state's ramp starts",
         POSITIVE, _positive, 0.02, span=(1e-4, 10.0)),
    # Re-acquisition (docs/firmware.md, "Re-acquisition"): after virco_init, a re-seed or the
    # safe state, the law follows a reference governed from where the indenter is.
    _num("safety", "reacquire_speed", "m/s",
         "after virco_init, a re-seed or the end of the safe state the law's reference starts "
         "where the indenter is and moves to the host's reference at most this fast",
         POSITIVE, _positive, 100e-6, span=(1e-7, 1e-2)),
    _num("safety", "reacquire_tau", "s",
         "time constant of the governed reference's approach to the host's reference once "
         "within reacquire_speed*reacquire_tau of it (a first-order approach, so that the "
         "indenter arrives without overshoot)", POSITIVE, _positive, 0.3, span=(1e-3, 10.0)),
    _num("safety", "reacquire_lead", "m",
         "while re-acquiring the governed reference stays within this distance of the "
         "indenter's estimate: an indenter caught far beyond where re-acquisition began (fast, "
         "after a latch) is brought back from where it stopped, at reacquire_speed",
         POSITIVE, _positive, 30e-6, span=(1e-7, 1e-3)),
    _num("safety", "limit_hysteresis", "-",
         "hysteresis of the force limit's LIMITED bit, a fraction of F_max: once capped it is "
         "released when the reference falls below the cap by this much force over K_limit, "
         "or the force below F_max/2 by this much", NONNEGATIVE, _nonnegative, 0.1,
         span=(0.0, 0.5)),
    _num("safety", "limit_brake", "s",
         "once armed the force limit also holds the reference behind the cap by this time "
         "times the indenter's estimated speed, so that an approach brakes before the force "
         "reaches F_max instead of stopping there and overshooting (0: no braking)",
         NONNEGATIVE, _nonnegative, 0.05, span=(0.0, 0.5)),
)

# The instrument a file describes, first in file order: required by `virco build` (which
# refuses a device without it), optional for every other command.
SCHEMA = (
    Field("device", "serial", "-",
          "serial number of the indenter; in the generated header as VIRCO_SERIAL, in the "
          "build's manifest and report", SERIAL_RULE,
          lambda v: re.fullmatch(SERIAL_PATTERN, v) is not None, None, pattern=SERIAL_PATTERN),
) + SCHEMA

#: Rules between keys: (keys involved, check on the values dict, rule as shown to the user).
CROSS_RULES: list[tuple[tuple[str, ...], Callable[[Mapping[str, Any]], bool], str]] = [
    (("safety.i_retract", "controller.i_max"),
     lambda v: v["safety.i_retract"] <= v["controller.i_max"],
     "safety.i_retract <= controller.i_max"),
    (("faults.x_min", "faults.x_max"), lambda v: v["faults.x_min"] < v["faults.x_max"],
     "faults.x_min < faults.x_max"),
    (("plant.x_u", "faults.x_min", "faults.x_max"),
     lambda v: v["faults.x_min"] <= v["plant.x_u"] <= v["faults.x_max"],
     "the equilibrium plant.x_u lies inside the field of view [faults.x_min, faults.x_max]"),
    (("certificate.K_Oo_min", "certificate.K_Oo_max"),
     lambda v: v["certificate.K_Oo_min"] <= v["certificate.K_Oo_max"],
     "certificate.K_Oo_min <= certificate.K_Oo_max"),
    # A re-seed that needs more frames than the coasting may last could never happen: the
    # fault would latch first.
    (("faults.reseed_frames", "sampling.Ts", "faults.max_dropout"),
     lambda v: v["faults.reseed_frames"] * v["sampling.Ts"] <= v["faults.max_dropout"],
     "faults.reseed_frames * sampling.Ts <= faults.max_dropout (a coasting observer re-seeds "
     "before the fault latches)"),
    # Retracting at once is for an indenter that holds no oocyte back: a force below the limit.
    (("safety.F_free", "safety.F_max"), lambda v: v["safety.F_free"] <= v["safety.F_max"],
     "safety.F_free <= safety.F_max (the safe state retracts at once only below the force "
     "limit)"),
    # The certificate's cost grows with the grid and, roughly squared, with the latencies (each
    # adds a state and a case): at this limit it takes about 5 s on one core.
    (("certificate.n_K_Oo", "certificate.latency_max"),
     lambda v: v["certificate.n_K_Oo"] * (v["certificate.latency_max"] + 1) ** 2
     <= CERTIFICATE_WORK,
     f"certificate.n_K_Oo * (certificate.latency_max + 1)^2 <= {CERTIFICATE_WORK} (the "
     f"certificate then finishes in seconds)"),
]

_BY_SECTION: dict[str, dict[str, Field]] = {}
for _f in SCHEMA:
    _BY_SECTION.setdefault(_f.section, {})[_f.key] = _f


@dataclasses.dataclass(frozen=True)
class Device:
    """Validated parameters of one device.

    ``values`` maps ``"section.key"`` to a value for every key of :data:`SCHEMA` (defaults filled
    in). Attribute access by key works: ``device.w0``, ``device.K_m`` (keys are unique across
    sections).
    """

    name: str
    values: Mapping[str, Any]
    source: str = "<memory>"

    def __repr__(self) -> str:
        shown = ("m", "K_m", "K_e", "w0", "K_i", "i_max")
        parts = ", ".join(f"{k} = {self.values[_field_by_key(k).name]:g} "
                          f"{_field_by_key(k).unit}" for k in shown)
        return f"Device({self.name!r}: {parts})"

    def __getattr__(self, key: str) -> Any:
        for f in SCHEMA:
            if f.key == key:
                return self.values[f.name]
        raise AttributeError(key)

    def sections(self) -> dict[str, dict[str, Any]]:
        """The values as nested ``{section: {key: value}}``, in schema order."""
        out: dict[str, dict[str, Any]] = {}
        for f in SCHEMA:
            out.setdefault(f.section, {})[f.key] = self.values[f.name]
        return out

    def with_overrides(self, **overrides: Any) -> Device:
        """A copy with some keys replaced (by bare key name), validated by the same rules."""
        data = self.sections()
        for key, value in overrides.items():
            field = _field_by_key(key)
            data[field.section][field.key] = value
        # An optional key without a default (device.serial) that is None is absent.
        data = {s: {k: v for k, v in keys.items() if v is not None} for s, keys in data.items()}
        return device_from_mapping(data, name=self.name, source=self.source + " (overridden)")

    def to_toml(self) -> str:
        """The device as a TOML file that loads back to the same values (exact round trip)."""
        lines = []
        for section, keys in self.sections().items():
            if all(v is None for v in keys.values()):
                continue
            if lines:
                lines.append("")
            lines.append(f"[{section}]")
            for key, value in keys.items():
                if value is None:  # an optional key without a default (device.serial)
                    continue
                field = _BY_SECTION[section][key]
                text = f'"{value}"' if isinstance(value, str) else repr(value)
                lines.append(f"{key} = {text}  # [{field.unit}] {field.meaning.split(':')[0]}")
        return "\n".join(lines) + "\n"


#: Unit slips: for a unit, the units a person may have typed instead and how many of them make
#: one of it. A value outside a key's range that lands inside it when divided by the factor
#: gets the hint "did you type mA?".
_SLIPS = {
    "kg": (("g", 1e3), ("mg", 1e6), ("µg", 1e9)),
    "m": (("mm", 1e3), ("µm", 1e6)),
    "s": (("ms", 1e3), ("µs", 1e6)),
    "A": (("mA", 1e3), ("µA", 1e6)),
}


def _slips(unit: str) -> tuple[tuple[str, float], ...]:
    if unit in _SLIPS:
        return _SLIPS[unit]
    if unit[:1].isupper():  # N/m, N*s/m, N/A: the prefix goes on the force
        return ((f"m{unit}", 1e3), (f"µ{unit}", 1e6), (f"n{unit}", 1e9))
    return ()


def _hint(field: Field, value: float) -> str:
    """``"; did you type mA (2000 mA = 2 A)?"`` when a slip explains the value (every one that
    does, joined by "or"), else ``""``."""
    if field.lo is None or not math.isfinite(value):
        return ""

    # A range reaching down to 0 holds every tiny value: a correction landing a thousand times
    # below the range's largest magnitude explains nothing.
    floor = 1e-3 * max(abs(field.lo), abs(field.hi)) if field.lo <= 0.0 <= field.hi else 0.0

    def inside(v):
        return field.lo <= v <= field.hi and field.check(v) and abs(v) >= floor

    fits = [f"{name} ({value:g} {name} = {value / factor:g} {field.unit})"
            for name, factor in _slips(field.unit) if inside(value / factor)]
    if fits:
        return f"; did you type {' or '.join(fits)}?"
    if value < 0 and inside(-value):
        return f"; the sign looks wrong ({-value:g} {field.unit} would be plausible)"
    return ""


def _span(field: Field) -> str:
    return f"[{field.lo:g}, {field.hi:g}] {field.unit}"


def plausibility(field: Field, value: Any) -> str | None:
    """Why a value that keeps ``field.rule`` is still physically implausible, or None.

    >>> plausibility(_field_by_key("i_max"), 2000.0)
    'is outside the plausible range [0.01, 20] A; did you type mA (2000 mA = 2 A)?'
    """
    if field.lo is None or field.choices or field.lo <= value <= field.hi:
        return None
    return f"is outside the plausible range {_span(field)}{_hint(field, value)}"


def check_value(field: Field, value: Any, where: str) -> None:
    """Raise :class:`DeviceError` when ``value`` breaks ``field``'s rule or range.

    ``where`` names the source: the file, or the option (``--mass``).
    """
    if not field.check(value):
        raise DeviceError(f"{where}: {field.name} = {_plain(value)!r} [{field.unit}] "
                          f"breaks the rule: must be {field.rule}{_hint(field, value)}")
    problem = plausibility(field, value)
    if problem:
        raise DeviceError(f"{where}: {field.name} = {_plain(value)!r} {field.unit} {problem}")


def field(key: str) -> Field:
    """The :class:`Field` of a bare key (``"i_max"``); :class:`DeviceError` for an unknown one."""
    return _field_by_key(key)


def _field_by_key(key: str) -> Field:
    for f in SCHEMA:
        if f.key == key:
            return f
    raise DeviceError(f"unknown parameter {key!r}; known: {', '.join(f.key for f in SCHEMA)}")


#: Largest device file read [bytes]: a device file is a page of TOML; this keeps a wrong path
#: (a log, an image, /dev/zero) from being read whole.
MAX_FILE_BYTES = 1 << 20
#: Largest whole number a key takes: beyond it a float cannot count exactly.
MAX_INTEGER = 2**53

_SHOW = reprlib.Repr()
_SHOW.maxstring = _SHOW.maxother = 60
_SHOW.maxlevel = 2
_SHOW.maxlist = _SHOW.maxdict = 4


def _plain(value: Any) -> Any:
    """A numpy scalar as the Python number it holds (its repr is then a plain number, not
    ``np.float64(...)``); anything else as it is."""
    if type(value).__module__ == "numpy" and hasattr(value, "item"):
        return value.item()
    return value


def _show(value: Any) -> str:
    """``repr`` of a value from a user's file, kept to one short line (long strings, deep
    nesting, 400-digit numbers)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**30:
        digits = len(str(abs(value)))
        return f"{str(value)[:12]}...({digits} digits)"
    return _SHOW.repr(value)


def _coerce(field: Field, value: Any, where: str) -> Any:
    if field.choices or field.pattern:
        if not isinstance(value, str):
            raise DeviceError(f"{where}: {field.name} = {_show(value)} must be a string, "
                              f"{field.rule}")
        if field.choices and value not in field.choices:
            raise DeviceError(f"{where}: {field.name} = {_show(value)} [{field.unit}] breaks "
                              f"the rule: must be {field.rule}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DeviceError(f"{where}: {field.name} = {_show(value)} must be a number "
                          f"[{field.unit}] ({field.rule})")
    if isinstance(value, int) and abs(value) > 10**308 or field.integer and (
            math.isfinite(value) and abs(value) > MAX_INTEGER):
        raise DeviceError(f"{where}: {field.name} = {_show(value)} [{field.unit}] is too large "
                          f"to be {'counted exactly' if field.integer else 'a float'} "
                          f"(must be {field.rule})")
    if field.integer:
        if not (math.isfinite(value) and float(value).is_integer()):
            raise DeviceError(f"{where}: {field.name} = {_plain(value)!r} must be a "
                              f"whole number ({field.rule})")
        return int(value)
    return float(value)


def device_from_mapping(data: Mapping[str, Any], name: str = "device",
                        source: str = "<memory>") -> Device:
    """Validate a ``{section: {key: value}}`` mapping into a :class:`Device`.

    Raises
    ------
    DeviceError
        Naming the source, the key, the value and the rule broken.
    """
    values: dict[str, Any] = {}
    for section, keys in data.items():
        if section not in _BY_SECTION:
            raise DeviceError(f"{source}: unknown section [{_SHOW.repr(section)[1:-1]}]; known "
                              f"sections: "
                              f"{', '.join('[' + s + ']' for s in _BY_SECTION)}")
        if not isinstance(keys, Mapping):
            raise DeviceError(f"{source}: [{section}] must be a table of keys")
        for key, value in keys.items():
            field = _BY_SECTION[section].get(key)
            if field is None:
                raise DeviceError(f"{source}: unknown key {section}.{_SHOW.repr(key)[1:-1]} = "
                                  f"{_show(value)}; keys of [{section}]: "
                                  f"{', '.join(_BY_SECTION[section])}")
            value = _coerce(field, value, source)
            check_value(field, value, source)
            values[field.name] = value
    for field in SCHEMA:
        if field.name not in values:
            if field.required:
                raise DeviceError(f"{source}: missing required key {field.name} "
                                  f"[{field.unit}] ({field.meaning}; must be {field.rule})")
            values[field.name] = field.default
    for keys, check, rule in CROSS_RULES:
        if not check(values):
            shown = ", ".join(f"{k} = {_plain(values[k])!r}" for k in keys)
            raise DeviceError(f"{source}: {shown} breaks the rule: {rule}")
    return Device(name=name, values=values, source=source)


def load_device(path: str | Path) -> Device:
    """Read and validate a device file.

    Raises
    ------
    DeviceError
        When the file cannot be read, is not a regular file of at most :data:`MAX_FILE_BYTES`,
        is not UTF-8 TOML (or nests too deeply to parse), or breaks a rule.
    """
    path = Path(path)
    text, _ = read_user_text(path, MAX_FILE_BYTES, "device file", DeviceError)
    try:  # a UTF-8 byte-order mark (some editors write one) is not part of the text
        data = tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as exc:
        raise DeviceError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise DeviceError(f"{path}: not a device file: values nested too deeply to "
                          f"parse") from None
    return device_from_mapping(data, name=path.stem, source=str(path))


def default_device_path() -> Path:
    """The default device: Table I of the paper."""
    return Path(__file__).with_name("devices") / "eggsense_table1.toml"
