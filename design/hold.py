"""The hold check: can the firmware hold the indenter where it is used, coils saturating?

The robust-stability certificate is linear: it cannot see the current limit, nor the camera's
pixels, nor the reading-plausibility thresholds. A design it passes may still be unable to hold
the indenter: ``i_max`` too small for the force of the stiffest oocyte at the working depth, or a
``max_jump`` so fine that ordinary readings are rejected until the fault latches. :func:`hold_check`
runs the firmware's own arithmetic (the CasADi functions of :mod:`virco.design.control_law`, the
code that is generated) in a short nonlinear closed loop on the nominal plant:

* the plant is eq. (4) of the paper with the device's nominal ``m, K_v, K_m, K_e``, sampled
  exactly (zero-order hold of the saturated current); an elastic oocyte of the stiffest certified
  stiffness ``K_Oo_max`` has its surface at ``x_u`` and acts while the indenter is past it (the
  mode is chosen at the start of each sample);
* the camera is the paper's sub-pixel tracker: the true position plus white noise of
  :data:`CAMERA_NOISE` RMS (a tenth of the camera's 0.5 µm pixel),
  drawn from a fixed seed so that the check is deterministic. (Readings rounded to whole pixels
  would repeat pixel for pixel while the indenter is held, which the firmware's frozen-camera
  detector rightly cannot tell from a hung camera: docs/firmware.md, "Safety envelope".)
* the reference is the paper's loading test: held :data:`APPROACH` before the surface, ramped
  to :data:`DEPTH` into the oocyte in :data:`RAMP` seconds (5 µm/s), held, ramped back and held
  (:data:`HOLD` each).

The design is refused (:class:`HoldError`, a ``ValueError``) when the coils cannot hold the
deepest point (the static force balance ``(K_m + K_Oo_max) DEPTH = K_e i`` asks for more than
``i_max``), or when, anywhere in that run, the fault latches, a reading is rejected, or the
indenter is more than :data:`TOLERANCE` from the reference. The refusal names every limit hit.

Why not the edge of the field of view: the camera sees farther than the coils can hold. For the
paper's Table I the magnetic spring at 1 mm from ``x_u`` pulls with 0.98 µN, the coils give
0.75 µN at 2 A; the field of view bounds *readings*, and the instrument works within tens of µm
of ``x_u``. :attr:`HoldResult.hold_range` (``K_e i_max / |K_m|``, the farthest distance from
``x_u`` at which the coils can hold the free indenter) is reported for information.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from .control_law import STATUS_FAULT, STATUS_MEAS_REJECTED, STATUS_SATURATED, ControlLaw
from .loop import plant_zoh
from .synthesis import Design

__all__ = ["HoldError", "HoldResult", "hold_check", "camera_noise", "APPROACH", "DEPTH", "RAMP",
           "TOLERANCE", "CAMERA_NOISE"]

#: Clearance before the oocyte's surface at the start and end of the run [m] (the paper's test).
APPROACH = 2e-6
#: Deepest indentation into the stiffest certified oocyte [m] (the paper's loading test).
DEPTH = 10e-6
#: Duration of each ramp [s] (:data:`DEPTH` in 2 s, the paper's speed, over approach and depth);
#: each of the three holds lasts :data:`HOLD`.
RAMP = 2.0 * (APPROACH + DEPTH) / DEPTH
HOLD = 0.3
#: Largest distance between the indenter and the reference [m] for the indenter to count as held.
TOLERANCE = 2e-6
#: RMS noise of the check's camera [m] (the paper's tracker) and the seed of its draws.
CAMERA_NOISE = 0.05e-6
CAMERA_SEED = 0


class HoldError(ValueError):
    """The nonlinear closed loop on the nominal plant does not hold the indenter."""

    def __init__(self, result: HoldResult):
        self.result = result
        super().__init__(result.refusal())


@dataclasses.dataclass(frozen=True)
class HoldResult:
    """Figures of the hold check (SI units)."""

    K_Oo: float
    depth: float
    i_needed: float
    i_max: float
    hold_range: float
    max_error: float
    peak_current: float
    saturated: int
    rejected: int
    faulted: bool
    samples: int

    @property
    def passed(self) -> bool:
        return (self.i_needed <= self.i_max and not self.faulted and self.rejected == 0
                and self.max_error <= TOLERANCE)

    def refusal(self) -> str:
        """One line: why the design cannot hold the indenter (empty when it can)."""
        if self.passed:
            return ""
        reasons = []
        if self.i_needed > self.i_max:
            reasons.append(f"at {self.depth * 1e6:g} µm into the stiffest certified oocyte "
                           f"(K_Oo_max = {self.K_Oo:g} N/m) the coils must give "
                           f"{self.i_needed:.3g} A, more than i_max = {self.i_max:g} A (raise "
                           f"controller.i_max or lower certificate.K_Oo_max)")
        if self.rejected:
            reasons.append(f"{self.rejected} ordinary readings rejected (faults.max_jump finer "
                           f"than the prediction error with {CAMERA_NOISE * 1e6:g} µm RMS of "
                           f"camera noise)")
        if self.faulted:
            reasons.append("the fault latched")
        if self.max_error > TOLERANCE:
            reasons.append(f"the indenter strays {self.max_error * 1e6:.3g} µm from the "
                           f"reference (held means within {TOLERANCE * 1e6:g} µm)")
        return ("the design passes the linear certificate but cannot hold the indenter in the "
                "nonlinear closed loop on the nominal plant (saturated current, noisy camera): "
                + "; ".join(reasons))

    def summary(self) -> str:
        return (f"hold: {self.depth * 1e6:g} µm into K_Oo = {self.K_Oo:g} N/m needs "
                f"{self.i_needed:.3g} A of i_max {self.i_max:g} A; nonlinear closed loop: max "
                f"error {self.max_error * 1e6:.3f} µm, peak {self.peak_current:.3g} A, "
                f"{self.saturated} saturated, {self.rejected} rejected of {self.samples} samples; "
                f"the free indenter can be held up to {self.hold_range * 1e3:.3g} mm from x_u")

    def to_json(self) -> dict:
        return {"K_Oo": self.K_Oo, "depth": self.depth, "approach": APPROACH, "ramp": RAMP,
                "hold": HOLD, "tolerance": TOLERANCE, "camera_noise": CAMERA_NOISE,
                "i_needed": self.i_needed, "i_max": self.i_max, "hold_range": self.hold_range,
                "max_error": self.max_error, "peak_current": self.peak_current,
                "saturated_samples": self.saturated, "rejected_samples": self.rejected,
                "faulted": self.faulted, "samples": self.samples, "passed": self.passed}


def reference(x_u: float, Ts: float) -> np.ndarray:
    """The check's reference positions [m], one per sample."""
    lo, hi = x_u - APPROACH, x_u + DEPTH
    n_ramp, n_hold = int(round(RAMP / Ts)), int(round(HOLD / Ts))
    return np.concatenate([np.full(n_hold, lo), np.linspace(lo, hi, n_ramp), np.full(n_hold, hi),
                           np.linspace(hi, lo, n_ramp), np.full(n_hold, lo)])


#: Uniform draws summed per noise sample (:func:`camera_noise`).
UNIFORMS = 12


def camera_noise(n: int) -> np.ndarray:
    """The check's camera noise of samples ``0 .. n-1`` [m]: white, :data:`CAMERA_NOISE` RMS,
    seeded.

    Each sample is the sum of :data:`UNIFORMS` uniform draws on [0, 1) less 6 (Irwin-Hall:
    mean 0, variance 1, near-Gaussian, bounded by 6 RMS), added in a fixed order: only IEEE
    sums of the generator's exact dyadic draws, so the same bits on every machine. A Gaussian
    generator's ziggurat calls the C library's ``exp`` and ``log``, whose last bits differ
    between processors (docs/design.md, "Reproducible constants").
    """
    u = np.random.default_rng(CAMERA_SEED).random((UNIFORMS, n))
    total = u[0]
    for row in u[1:]:
        total = total + row
    return CAMERA_NOISE * (total - UNIFORMS / 2)


#: Samples per CasADi ``mapaccum`` in :func:`run_steps`.
CHUNK = 300


def run_steps(step: ca.Function, start, inputs: np.ndarray) -> np.ndarray:
    """The outputs of ``step: (state, input) -> (next state, output)`` run from ``start`` over
    the columns of ``inputs``, stacked as columns.

    The run goes through ``mapaccum`` in chunks of :data:`CHUNK` samples, one after another:
    CasADi builds a ``mapaccum`` as nested unrolled loops, which over the check's 5700 samples
    cost more to build than to run. Every sample is the same call of ``step`` on the same
    values as in one ``mapaccum`` over the whole run.
    """
    n = inputs.shape[1]
    chunk = step.mapaccum("hold_run", min(CHUNK, n))
    state, outs = start, []
    for k in range(0, n, CHUNK):
        run = chunk if k + CHUNK <= n else step.mapaccum("hold_rest", n - k)
        states, out = run(state, ca.DM(inputs[:, k:k + CHUNK]))
        state = states[:, -1]
        outs.append(np.array(out))
    return np.hstack(outs)


def hold_check(design: Design, law: ControlLaw) -> HoldResult:
    """Run the hold check (module notes) on a design and the law generated from it."""
    dev = design.device
    K_Oo = float(dev.K_Oo_max)
    x_ref = reference(dev.x_u, dev.Ts)
    p, ip = ca.DM(law.p), ca.DM(law.ip.astype(float))
    n, n_int = law.n_state, len(law.int_state_names)

    # The integer state (counts) runs in the same mapaccum as reals: it holds small whole
    # numbers, exact in double.
    xs = ca.SX.sym("xs", n)
    ns = ca.SX.sym("ns", n_int)
    plant = ca.SX.sym("plant", 2)  # [x - x_u, v]
    ref = ca.SX.sym("ref")
    noise = ca.SX.sym("noise")
    x_meas = plant[0] + dev.x_u + noise
    i, xs_next, ns_next, status = law.full_step(xs, ns, x_meas, ref, p, ip)
    (A0, B0), (A1, B1) = (plant_zoh(dev.m, dev.K_v, dev.K_m, dev.K_e, k, dev.Ts)
                          for k in (0.0, K_Oo))
    free = ca.DM(A0) @ plant + ca.DM(B0) * i
    contact = ca.DM(A1) @ plant + ca.DM(B1) * i
    plant_next = ca.if_else(plant[0] > 0, contact, free)
    step = ca.Function("hold_step", [ca.vertcat(xs, ns, plant), ca.vertcat(ref, noise)],
                       [ca.vertcat(xs_next, ns_next, plant_next), ca.vertcat(i, status, plant[0])])

    x0 = x_ref[0]
    draws = camera_noise(x_ref.size)
    xs0, ns0, _ = law.init(x0 + draws[0], p, ip)  # the first reading serves init and step 0
    start = ca.vertcat(xs0, ns0, x0 - dev.x_u, 0.0)
    out = run_steps(step, start, np.vstack([x_ref, draws]))
    current, bits, e = out[0], out[1].astype(np.int64), out[2]
    err = e + dev.x_u - x_ref
    max_error = float(np.max(np.abs(err))) if np.all(np.isfinite(err)) else math.inf
    return HoldResult(
        K_Oo=K_Oo, depth=DEPTH, i_needed=abs(dev.K_m + K_Oo) * DEPTH / dev.K_e,
        i_max=float(dev.i_max),
        hold_range=dev.K_e * dev.i_max / abs(dev.K_m) if dev.K_m != 0 else math.inf,
        max_error=max_error, peak_current=float(np.max(np.abs(current))),
        saturated=int(np.count_nonzero(bits & STATUS_SATURATED)),
        rejected=int(np.count_nonzero(bits & STATUS_MEAS_REJECTED)),
        faulted=bool(np.any(bits & STATUS_FAULT)), samples=int(x_ref.size))
