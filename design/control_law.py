"""The firmware's arithmetic at one sample, as CasADi functions ready for code generation.

Semantics at sample k (the reference :mod:`virco.harness.reference` implements the same, and
``docs/firmware.md`` states them for users, with the state diagram):

0. Validation. A reading is *valid* when finite and inside the field of view ``[x_min, x_max]``
   (narrowed to ``x_u +- VIEW_RADIUS`` so the scaled state cannot overflow). It is *frozen* when
   it equals the previous valid reading and the run of identical readings has reached
   ``freeze_min_run + freeze_factor * min(mean interval, freeze_mean_max)`` (the mean interval
   between changing readings is a running average with weight ``1/freeze_memory``, starting at
   ``freeze_mean_start``), or, once the run is ``freeze_min_run`` long, when the law's clamped
   current ``clamp(u_k)`` exceeds the current of the sample whose reading last changed by more
   than ``freeze_force / K_e`` (a still indenter would need the oocyte to push back that much
   harder). A frozen run counts as the longest run from then on (``run_max``, one past the
   largest threshold): it stays frozen until the reading changes. A valid reading that is not
   frozen is *fresh*; a fresh reading within
   ``max_jump`` of the prediction ``x_hat_k`` is *used* to correct the observer. While coasting,
   ``reseed_frames`` consecutive fresh readings, each within ``max_jump`` of the one before,
   re-seed the observer even when far from the prediction. Every other sample coasts. For
   ``acquire_time`` after init (the acquisition window) every fresh reading is used, as a
   correction, however far from the prediction: no re-seed and no jump rule.
   ``x_ref_k`` is rejected when not finite or outside the field of view, and is held at its last
   value while the observer coasted in the previous sample.
1. Fault latch: more than ``max_dropout`` samples in a row without a used reading, or
   ``max_rejected`` valid readings in a row that each jump further than ``max_jump`` from the one
   before. From that sample on the controller is in the *safe state* until init (the observer
   keeps estimating with its current), as it is while the readings were frozen in the previous
   sample: an observer misled by a run of frozen readings is not coasted on. The safe state's
   current ramps from the hold current ``i_hold`` to ``-i_retract`` in ``retract_ramp`` (in one
   sample while the ES-LKF's force on the oocyte is below ``F_free``: nothing is held back), and
   ``q`` holds; ``i_hold`` is the running average, weight ``Ts/hold_tau``, of the current of
   every other sample whose reading changed, each weighted by the samples since the change
   before it (at most ``hold_tau/Ts``; the first change after init teaches nothing).
2. ``I_hat_k`` and ``x_hat_k`` come from the observer state ``z_k`` held *before* the sample
   (so the law's current is known before the reading is classified);
   ``u_k = Kff (x_ref_k - x_u) + K_i q_k - I_hat_k`` with ``Kff = K_m_c / K_e``;
   ``i_k = clamp(u_k, -i_max, i_max)``; saturated when ``|u_k| > i_max``.
3. ``e_k = x_ref_k - x_hat_k``; ``q_{k+1} = clamp(q_k + Ts e_k, +-i_max/K_i)``, except that ``q``
   holds when the step saturated and ``e_k u_k > 0`` (conditional-integration anti-windup).
4. ``z_{k+1} = Ad z_k + Bd [i_k, x^m_k - x_u]`` with a used reading; coasting, the reading is
   replaced by the prediction ``x_hat_k`` and the virtual input's rate ``z4`` by 0; re-seeding,
   ``z1`` is set to the reading and ``z3`` moved so that ``I_hat`` (eq. (11)) is unchanged:
   the current does not jump.

Init: ``z = [x^m - x_u, 0, 0, 0]``, ``q = 0``, every count 0 but the run of identical readings,
which starts at ``-RUN_MAX`` (no reading is judged frozen before the reading first changed), so at
rest with ``x_ref = x^m`` the first current is exactly 0 (bumpless); ``governing`` starts at
``acquire_n + 1`` and counts the acquisition window down. A reading outside the field
of view at init starts the controller faulted.

The functions work on the scaled state of :mod:`virco.design.synthesis`, plus an integer state
(the counts and flags, exact in either real type). No numeric literal is put into the real
expressions: every constant is a symbol of a *parameter table* whose values the code generator
prints in the precision of the target type (a literal in CasADi's output would be a double
constant, which in single precision means software double arithmetic on a Cortex-M4F); the
counts' limits are an integer table. Coefficients that are exactly zero are left out of the
expressions altogether.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np

from . import exact, model
from .eslkf import make_eslkf
from .force_law import eslkf_bounds, eslkf_force, eslkf_state_names, eslkf_step, force_limit
from .synthesis import X_SCALE, Design

__all__ = ["Constant", "ControlLaw", "StateBound", "rejected_readings", "make_control_law",
           "STATUS_BITS", "STATE_NAMES",
           "STATUS_SATURATED", "STATUS_MEAS_REJECTED", "STATUS_REF_REJECTED", "STATUS_FAULT",
           "STATUS_FROZEN", "STATUS_RESEEDED", "STATUS_LIMITED", "INT_STATE_NAMES", "VIEW_RADIUS",
           "COUNT_MAX", "RUN_MAX", "INT_INPUTS", "INT_OUTPUTS"]

#: The last step's command exceeded ``i_max`` and was clamped.
STATUS_SATURATED = 1 << 0
#: The last reading was rejected (non-finite, outside the field of view, or further than
#: ``max_jump`` from the prediction); the observer coasted on its prediction.
STATUS_MEAS_REJECTED = 1 << 1
#: The last reference was rejected (non-finite or outside the field of view); the previous valid
#: reference was held.
STATUS_REF_REJECTED = 1 << 2
#: Latched after more than ``max_dropout`` without a used reading, after ``max_rejected``
#: valid readings in a row that jump from the one before, or at an impossible first reading:
#: the safe state (the hold current ramped to -i_retract) until ``virco_init``.
STATUS_FAULT = 1 << 3
#: The reading is judged frozen: identical for far longer than the camera's recent readings.
STATUS_FROZEN = 1 << 4
#: The coasting observer re-seeded itself from consistent returning readings this sample.
STATUS_RESEEDED = 1 << 5
#: The force limit capped the reference: the ES-LKF's force on the oocyte approaches F_max.
STATUS_LIMITED = 1 << 6

#: Readings further than this from x_u [m] lie outside any field of view the firmware accepts.
VIEW_RADIUS = 1.0
#: Largest count of the integer state (int32, with room for the increment).
COUNT_MAX = 2 ** 30
#: Bound of the run counts (exact in a float comparison): the run of identical readings starts
#: at -RUN_MAX at init, and the longest threshold is kept below RUN_MAX/2.
RUN_MAX = 2 ** 24

#: Name -> (bit, meaning), for virco.h and design.json.
STATUS_BITS = {
    "SATURATED": (STATUS_SATURATED, "the last step's command was clamped to +-VIRCO_I_MAX"),
    "MEAS_REJECTED": (STATUS_MEAS_REJECTED, "the last camera reading was not used (missing, "
                      "non-finite, outside the field of view, frozen, an impossible jump or a "
                      "returning reading not yet confirmed); the observer coasted"),
    "REF_REJECTED": (STATUS_REF_REJECTED, "the last x_ref was rejected (non-finite or outside "
                     "the field of view); the previous valid reference was held"),
    "FAULT": (STATUS_FAULT, "latched beyond max_dropout without a used reading or after "
              "max_rejected self-inconsistent readings: the safe state (the hold current ramped to "
              "-i_retract) until virco_init"),
    "FROZEN": (STATUS_FROZEN, "the camera reading is judged frozen (identical far longer than "
               "its recent intervals between changes, or while the law's push grew by more than "
               "freeze_force); the observer coasts"),
    "RESEEDED": (STATUS_RESEEDED, "the coasting observer re-seeded itself from consistent "
                 "returning readings (bumpless)"),
    "LIMITED": (STATUS_LIMITED, "the reference was capped so that the force on the oocyte "
                "(-F_Oo, ES-LKF) stays within F_max"),
}

#: The controller state vector of VIRCO, scaled.
STATE_NAMES = ("zs1: (x_hat - x_u)/x_scale", "zs2: v_hat/(w0 x_scale)",
               "zs3: z3/(w0^2 x_scale)", "zs4: z4/(w0^3 x_scale)", "qs: q/x_scale [um s]",
               "dref: last valid (x_ref - x_u)/x_scale",
               "ys: last valid (x^m - x_u)/x_scale",
               "run_mean: running mean interval between changing readings [samples]",
               "i_hold: hold current, the running average of the current over the samples whose "
               "reading changed [A]",
               "i_change: current of the last sample whose reading changed [A]",
               "gref: offset of the governed reference from the host's while re-acquiring "
               "[µm]",
               "ref_change: the law's reference when the reading last changed, moved with "
               "the probe's steps, (x - x_u)/x_scale")

#: The integer state of VIRCO (int32).
INT_STATE_NAMES = ("n_same: consecutive valid readings equal to the one before",
                   "n_coast: consecutive samples without a used reading",
                   "n_agree: consecutive fresh readings within max_jump of the one before",
                   "n_bad: consecutive valid readings further than max_jump from the one before",
                   "faulted: 1 when the fault is latched",
                   "n_safe: samples in the safe state, counted up to the retract ramp's length",
                   "governing: 1 while the law follows the governed reference (re-acquiring); "
                   "from acquire_n + 1 at virco_init down to 2, the acquisition window (its "
                   "first step anchors the offset at the estimate)",
                   "limited: 1 while the force limit's LIMITED bit is set (its hysteresis)")


@dataclasses.dataclass(frozen=True)
class StateBound:
    """The bound of one state entry, ``lo <= state <= hi`` in the state's own (scaled) unit,
    and why the step keeps it (recorded in design.json, asserted by the proof)."""

    state: str
    lo: float
    hi: float
    reason: str
    integer: bool = False

    def to_json(self) -> dict:
        return {"state": self.state, "lo": self.lo, "hi": self.hi, "reason": self.reason,
                "integer": self.integer}


def rejected_readings(x_lo: float, x_hi: float) -> tuple[float, float]:
    """The bounds [m] of what the generated step gives its core, ``x_lo - W`` and ``x_hi + W``
    (``W = x_hi - x_lo``, the field of view ``[x_lo, x_hi]``).

    A reading or reference within the view is passed on unchanged; one outside it is clamped to
    these bounds (NaN to the upper one), still outside the view and rejected by the core as the
    value it stands for would be. So nothing that is not finite enters the core's arithmetic,
    and an interval analysis sees it (docs/firmware.md, "State bounds").

    >>> rejected_readings(-1e-3, 1e-3)
    (-0.003, 0.003)
    """
    W = x_hi - x_lo
    return (x_lo - W, x_hi + W)


@dataclasses.dataclass(frozen=True)
class Constant:
    """One entry of the parameter table: its C-identifier-safe name, value and meaning."""

    name: str
    value: float
    meaning: str


class _Table:
    def __init__(self):
        self.constants: list[Constant] = []
        self.symbols: list[ca.SX] = []
        self.int_constants: list[Constant] = []
        self.int_symbols: list[ca.SX] = []

    def scalar(self, name: str, value: float, meaning: str) -> ca.SX:
        s = ca.SX.sym(name)
        self.constants.append(Constant(name, float(value), meaning))
        self.symbols.append(s)
        return s

    def matrix(self, name: str, values: np.ndarray, meaning: str) -> ca.SX:
        """A matrix whose nonzero entries are table symbols and whose zeros are structural."""
        values = np.atleast_2d(values)
        out = ca.SX(*values.shape)
        for r in range(values.shape[0]):
            for c in range(values.shape[1]):
                if values[r, c] != 0.0:
                    out[r, c] = self.scalar(f"{name}_{r}{c}", values[r, c],
                                            f"{meaning}, row {r} column {c}")
        return out

    def vector(self) -> ca.SX:
        return ca.vertcat(*self.symbols)

    def value(self, s: ca.SX) -> float:
        """The value of a table entry (a real or an integer one), by its symbol."""
        name = s.name()
        return next(c.value for c in (*self.constants, *self.int_constants) if c.name == name)

    def integer(self, name: str, value: int, meaning: str) -> ca.SX:
        """An entry of the integer table (a count's limit)."""
        s = ca.SX.sym(name)
        self.int_constants.append(Constant(name, int(value), meaning))
        self.int_symbols.append(s)
        return s

    def int_vector(self) -> ca.SX:
        return ca.vertcat(*self.int_symbols) if self.int_symbols else ca.SX(0, 1)


@dataclasses.dataclass(frozen=True)
class ControlLaw:
    """The CasADi functions of the firmware and their parameter table.

    The functions take the parameter vector ``p`` (values: ``constants``) and the integer table
    ``ip`` (values: ``int_constants``):

    * ``step(xs[n], ns[m], x_meas, x_ref, p, ip) -> (i, ns_next[m], status, flags,
      xs_next[n_law_state])``: the integer outputs before the real state, so that the printed
      code computes and stores them before the observer's rows, with fewer values live (the
      Cortex-M4F stack budget, docs/firmware.md)
    * ``init(x_meas, p, ip) -> (xs[n], ns[m], status)``
    * ``estimates(xs[n], p) -> (I_hat, x_hat, F_hat)``

    ``xs`` is the controller's real (internally scaled) state and ``ns`` its integer state
    (counts and flags, int32 in C); ``state_names`` and ``int_state_names`` name their entries
    for the C struct's documentation. ``status`` is a sum of the bits of ``status_bits``
    (name -> (bit, meaning)). :data:`INT_INPUTS` and :data:`INT_OUTPUTS` name the integer
    inputs and outputs.
    """

    step: ca.Function
    init: ca.Function
    estimates: ca.Function
    constants: tuple[Constant, ...]
    state_names: tuple[str, ...]
    status_bits: dict
    int_constants: tuple[Constant, ...] = ()
    int_state_names: tuple[str, ...] = ()
    #: ``eslkf(es[n_e], i, x_meas, flags[1], p) -> es_next[n_e]``: the ES-LKF's step, run
    #: right after ``step`` on the state's entries from ``n_law_state`` on, with ``step``'s
    #: integer output ``flags``: 1 when the reading was used without a re-seed, -1 at a
    #: re-seed, 0 when the observer coasted.
    eslkf: ca.Function | None = None
    n_law_state: int = 0
    #: ``bounds(xs[n_law_state], p) -> xs[n_law_state]``: the law's states within their bounds,
    #: run last (the ES-LKF bounds its own).
    bounds: ca.Function | None = None
    #: ``(x_lo, x_hi)`` [m]: the readings and references the core accepts; the generated step
    #: passes any other value as one of :func:`rejected_readings`.
    view: tuple[float, float] | None = None
    #: Every state's bound (real states, then integer ones), for design.json and the proof.
    state_bounds: tuple[StateBound, ...] = ()

    @property
    def n_state(self) -> int:
        return len(self.state_names)

    @property
    def p(self) -> np.ndarray:
        return np.array([c.value for c in self.constants])

    def full_step(self, xs, ns, x_meas, x_ref, p, ip):
        """``step`` then ``eslkf``, as the firmware's ``virco_step`` runs them (symbolic or
        numeric): ``(i, xs_next[n], ns_next, status)`` with the whole state."""
        i, ns_next, status, flags, law_next = self.step(xs, ns, x_meas, x_ref, p, ip)
        if self.eslkf is not None:
            law_next = ca.vertcat(law_next, self.eslkf(xs[self.n_law_state:], i, x_meas,
                                                       flags, p))
        if self.bounds is not None:
            law_next = ca.vertcat(self.bounds(law_next[:self.n_law_state], ns_next, p),
                                  law_next[self.n_law_state:])
        return i, law_next, ns_next, status

    @property
    def ip(self) -> np.ndarray:
        return np.array([c.value for c in self.int_constants], dtype=np.int64)


#: Inputs and outputs of the law's functions that are integers (int32 arrays in C).
INT_INPUTS = ("ns", "ip", "flags")
INT_OUTPUTS = ("ns", "ns_next", "status", "flags")


#: What each bound of :func:`state_bounds` limits.
BOUND_MEANING = ("the field of view", "the speed that crosses the field of view in one sample",
                 "the acceleration that reaches that speed in one sample",
                 "the acceleration's rate that reaches it in one sample")


def state_bounds(dev, x_lo: float, x_hi: float) -> tuple[float, float, float, float]:
    """Bounds [SI] of a position's distance from x_u, a speed, an acceleration and its rate.

    ``W = x_hi - x_lo`` the field of view (at most 2 m): ``W``, ``W/Ts``, ``W/Ts^2`` and
    ``W/Ts^3``. Nothing in the field of view moves faster than across it in one sample; the
    observers' states (velocity, acceleration, its rate; the ES-LKF's force as the mass times
    that acceleration) are held within them, so that they stay finite whatever the inputs and
    however long the camera is gone. A working instrument stays far below each
    (docs/firmware.md, "State bounds").
    """
    W, Ts = float(x_hi - x_lo), float(dev.Ts)
    return (W, W / Ts, W / Ts**2, W / Ts**3)


def run_count_max(run_min_n: float, factor: float, mean_max_n: float,
                  probe_n: float = 0.0) -> int:
    """The largest count of a run of identical readings: one past the longest threshold,
    ``run_min_n + factor * mean_max_n`` or the probe's ``probe_n`` [samples] (at most
    RUN_MAX/2 + 2)."""
    return int(math.ceil(max(run_min_n + factor * mean_max_n, probe_n))) + 1


def make_control_law(design: Design) -> ControlLaw:
    """Build the firmware functions of a design."""
    dev = design.device
    t = _Table()
    Ad = t.matrix("Ad", design.Ad_s, "discrete observer matrix on the scaled state")
    Bd = t.matrix("Bd", design.Bd_s,
                  "discrete observer input matrix, input [i, (x^m - x_u)/x_scale]")
    x_u = t.scalar("x_u", dev.x_u, "unstable equilibrium in the camera frame [m]")
    inv_x_scale = t.scalar("inv_x_scale", 1.0 / X_SCALE, "1/x_scale [1/m]")
    x_scale = t.scalar("x_scale", X_SCALE, "internal position unit [m]")
    # Constants of more than one operation are computed exactly and rounded once
    # (design/exact.py): the same bits on every machine, the correctly rounded value.
    kff_exact = lambda mp: mp.mpf(dev.K_m_c) / mp.mpf(dev.K_e) * mp.mpf(X_SCALE)  # noqa: E731
    kff = t.scalar("Kff_s", exact.scalar(kff_exact), "Kff*x_scale, feedforward [A per µm]")
    ki = t.scalar("K_i_s", dev.K_i * X_SCALE, "K_i*x_scale, integral gain [A/(µm s)]")
    i_max = t.scalar("i_max", dev.i_max, "coil current limit [A]")
    Ts = t.scalar("Ts", dev.Ts, "sample period [s]")

    # The estimates are linear in the scaled state; their coefficients come from the single
    # symbolic definitions of eq. (11) and of the force estimate in model.py.
    sym = model.symbols()
    zs_sym = ca.SX.sym("zs", 4)
    z_si = ca.diag(ca.DM(design.S)) @ zs_sym
    dI_expr = ca.jacobian(model.virtual_input(sym, z_si), zs_sym)
    dI = model.numeric(dI_expr, sym, dev)
    dF = model.numeric(ca.jacobian(model.force_estimate(sym, z_si), zs_sym), sym, dev)
    # Eq. (11)'s first coefficient, K_m_c x_scale / K_e, is the feedforward gain itself: sharing
    # the constant makes the init bumpless exactly (u = Kff dref - Kff zs0 = 0), not to rounding.
    if dI[0, 0] != exact.scalar(kff_exact):
        raise AssertionError(f"dI_hat/dzs0 = {dI[0, 0]!r} differs from Kff*x_scale")
    dI[0, 0] = 0.0
    cI = t.matrix("cI", dI, "virtual input estimate per scaled state [A]")
    cI[0, 0] = kff
    cF = t.matrix("cF", dF, "force estimate per scaled state [N]")

    # The field of view, narrowed to what the scaled state holds: (x - x_u)/x_scale stays
    # within 1e6 (and max_jump within the view's width), whatever the device file says.
    x_lo = max(dev.x_min, dev.x_u - VIEW_RADIUS)
    x_hi = min(dev.x_max, dev.x_u + VIEW_RADIUS)
    x_min = t.scalar("x_min", x_lo, "lower edge of the field of view [m]")
    x_max = t.scalar("x_max", x_hi, "upper edge of the field of view [m]")
    big_jump = t.scalar("reseed_jump_s", min(dev.reseed_jump, x_hi - x_lo) / X_SCALE,
                        "a used reading further than this from the prediction re-seeds the "
                        "observer [µm]")
    jump = t.scalar("max_jump_s", min(dev.max_jump, x_hi - x_lo) / X_SCALE,
                    "largest plausible |reading - prediction| and |reading - previous| [µm]")
    # |K_i q| <= i_max: the integrator alone never asks for more than the full current. With
    # K_i = 0 the integrator has no effect and is pinned at 0.
    qs_max = t.scalar("qs_max", exact.scalar(
        lambda mp: mp.mpf(dev.i_max) / (mp.mpf(dev.K_i) * mp.mpf(X_SCALE))) if dev.K_i > 0 else 0.0,
                      "integrator bound i_max/(K_i x_scale) [µm s]")
    # Bounded so that the longest threshold stays below RUN_MAX/2, whatever the device file
    # says: a run's count (up to run_max, one past it, below) stays exact in a float comparison.
    mean_max_n = min(dev.freeze_mean_max / dev.Ts, float(RUN_MAX))
    run_min_n = min(dev.freeze_min_run / dev.Ts, RUN_MAX / 4.0)
    factor = min(dev.freeze_factor, RUN_MAX / (4.0 * mean_max_n))
    run_min = t.scalar("freeze_min_n", run_min_n,
                       "shortest frozen run of identical readings [samples]")
    run_factor = t.scalar("freeze_factor", factor, "frozen run per mean interval between changes")
    mean_max = t.scalar("freeze_mean_max_n", mean_max_n, "largest mean interval counted [samples]")
    mean_start = t.scalar("freeze_mean_start_n", min(dev.freeze_mean_start / dev.Ts,
                                                     float(RUN_MAX)),
                          "mean interval between changes assumed at init [samples]")
    i_push = t.scalar("freeze_push_i", dev.freeze_force / dev.K_e,
                      "growth of the current over a run of identical readings judged frozen, "
                      "freeze_force/K_e [A]")
    alpha = t.scalar("freeze_alpha", 1.0 / dev.freeze_memory,
                     "weight of the newest interval in the running mean")
    z3_per_z1 = t.scalar("reseed_z3", exact.scalar(
        lambda mp: -kff_exact(mp) / model.numeric_exact(dI_expr, sym, dev)[0, 2])
        if dI[0, 2] else 0.0,
                         "change of zs2 per change of zs0 that keeps I_hat (bumpless re-seed)")

    def count(value):
        return int(min(max(int(value), 1), COUNT_MAX))

    n_dropout = t.integer("max_dropout_n", count(round(dev.max_dropout / dev.Ts)),
                          "samples without a used reading coasted through")
    n_reseed = t.integer("reseed_frames", count(dev.reseed_frames),
                         "consistent returning readings that re-seed the observer")
    n_reseed_1 = t.integer("reseed_frames_1", count(dev.reseed_frames) - 1,
                           "reseed_frames minus 1")
    n_coast_safe = t.integer("max_coast_n", count(round(dev.max_coast / dev.Ts)),
                             "samples without a used reading coasted on the prediction before "
                             "the safe state")
    n_latch = t.integer("latch_n", count(round(dev.max_dropout / dev.Ts))
                        + count(dev.reseed_frames),
                        "samples without a used reading that latch the fault while returning "
                        "readings are being confirmed: max_dropout_n + reseed_frames")
    n_bad_max = t.integer("max_rejected_1", count(dev.max_rejected) - 1,
                          "self-inconsistent readings in a row that latch the fault, minus 1")
    # A run is counted only up to one past the longest threshold: it is frozen from there on
    # whatever the mean, a run judged frozen by the current's growth jumps to it, and a frozen
    # run weighs no more than that in the mean once the reading changes.
    # The probe (below): a run this long, probed throughout, is judged frozen; none when the
    # probe is off (freeze_probe_speed 0).
    probe_n_value = (run_min_n + min(dev.freeze_probe_move / (dev.freeze_probe_speed * dev.Ts),
                                     RUN_MAX / 4.0)) if dev.freeze_probe_speed > 0 else 0.0
    probe_n = t.scalar("freeze_probe_n", probe_n_value if probe_n_value > 0 else float(RUN_MAX),
                       "run of identical readings, probed from freeze_min_run on, judged frozen: "
                       "freeze_min_run/Ts + freeze_probe_move/(freeze_probe_speed Ts) [samples]")
    n_run_max = run_count_max(run_min_n, factor, mean_max_n, probe_n_value)
    run_max = t.integer("run_max", n_run_max, "largest run of identical readings counted")
    mean_bound = t.scalar("run_mean_max", float(n_run_max),
                          "bound of the mean interval between changing readings: run_max "
                          "[samples]")
    run_max_1 = t.integer("run_max_1", n_run_max - 1,
                          "largest run of identical readings not judged frozen")
    quiet_n = t.scalar("freeze_quiet_n", min(dev.freeze_quiet_mean / dev.Ts, float(RUN_MAX)),
                       "mean interval between changes from which the camera is quiet "
                       "[samples]")
    ref_move = t.scalar("freeze_ref_move_s", dev.freeze_ref_move / X_SCALE,
                        "the law's reference moved this far (the probe aside) since the reading "
                        "last changed judges a run at least freeze_min_run long frozen [µm]")
    # Until the reading first changes after init the run starts this far below 0: an indenter
    # held exactly still from the start, seen by a noise-free camera, is not judged frozen.
    run_start = t.integer("run_start", -RUN_MAX, "run of identical readings at init")
    # The safe state (docs/firmware.md, "Safe state"): from the hold current to -i_retract in
    # n_ramp samples.
    n_ramp_value = count(round(dev.retract_ramp / dev.Ts))
    n_ramp = t.integer("retract_ramp_n", n_ramp_value, "samples of the safe state's ramp")
    inv_n_ramp = t.scalar("inv_retract_ramp_n", 1.0 / n_ramp_value,
                          "1/retract_ramp_n, the ramp's step")
    i_end = t.scalar("i_retract_end", -dev.i_retract,
                     "current at the end of the safe state's ramp, -i_retract [A]")
    beta_value = min(1.0, dev.Ts / dev.hold_tau)
    beta = t.scalar("hold_beta", beta_value,
                    "weight per sample of the newest current in the hold current, Ts/hold_tau")
    hold_n = t.scalar("hold_n", 1.0 / beta_value,
                      "samples after which the newest current is the whole hold current, "
                      "hold_tau/Ts")

    # Re-acquisition: the governed reference's largest step and its first-order rate.
    gov_step = t.scalar("reacquire_step_s", exact.scalar(
        lambda mp: mp.mpf(dev.reacquire_speed) * mp.mpf(dev.Ts) / X_SCALE),
        "largest step of the governed reference per sample, reacquire_speed*Ts [µm]")
    gov_rate = t.scalar("reacquire_rate", min(1.0, dev.Ts / dev.reacquire_tau),
                        "fraction of the way to the host's reference per sample, "
                        "Ts/reacquire_tau")
    gov_lead = t.scalar("reacquire_lead_s", exact.scalar(
        lambda mp: mp.mpf(dev.reacquire_lead) / X_SCALE),
        "while re-acquiring the governed reference stays within reacquire_lead of the "
        "estimate [µm]")
    # The acquisition window after virco_init: governing counts acquire_n + 1 down to 2.
    acquire_n1 = t.integer("acquire_n1", count(round(dev.acquire_time / dev.Ts)) + 1,
                           "governing at virco_init: the acquisition window's acquire_time/Ts "
                           "samples plus 1")
    probe_step = t.scalar("freeze_probe_step_s", exact.scalar(
        lambda mp: mp.mpf(dev.freeze_probe_speed) * mp.mpf(dev.Ts) / X_SCALE),
        "step away from the oocyte per sample of the probe of a long run of identical "
        "readings with no oocyte held back, freeze_probe_speed*Ts [µm]")
    # State bounds (docs/firmware.md, "State bounds"): positions within the field of view, a
    # speed that crosses it in one sample, an acceleration that reaches that speed in one.
    dx_lo = t.scalar("view_lo_s", exact.scalar(
        lambda mp: (mp.mpf(x_lo) - mp.mpf(dev.x_u)) / X_SCALE),
        "lower edge of the field of view, (x_min - x_u)/x_scale [µm]")
    dx_hi = t.scalar("view_hi_s", exact.scalar(
        lambda mp: (mp.mpf(x_hi) - mp.mpf(dev.x_u)) / X_SCALE),
        "upper edge of the field of view, (x_max - x_u)/x_scale [µm]")
    bounds = state_bounds(dev, x_lo, x_hi)
    view_w = t.scalar("view_width_s", exact.scalar(
        lambda mp: (mp.mpf(x_hi) - mp.mpf(x_lo)) / X_SCALE),
        "width of the field of view, the re-acquisition offset's bound [µm]")
    zs_hi = [dx_hi] + [t.scalar(f"zs_bound_{j}", exact.scalar(
        lambda mp, j=j: mp.mpf(bounds[j]) / mp.mpf(design.S[j])),
        f"bound of |zs{j}|: {BOUND_MEANING[j]}") for j in (1, 2, 3)]
    zs_lo = [dx_lo] + [-b for b in zs_hi[1:]]
    # The ES-LKF (design/eslkf.py) runs beside the GeLESO; its scaled state follows VIRCO's.
    eslkf = make_eslkf(dev)
    es_hi = eslkf_bounds(t, eslkf, bounds, dev.m, dx_hi)
    es_lo = [dx_lo] + [-b for b in es_hi[1:4]] + [dx_lo] * eslkf.latency
    free_s = t.scalar("free_s", -dev.F_free / eslkf.S[2],
                      "es3 below which the safe state ramps: a force of F_free on the oocyte")
    state_names = STATE_NAMES + eslkf_state_names(eslkf)
    n_v = len(STATE_NAMES)
    xs = ca.SX.sym("xs", len(state_names))
    zs, qs, dref_last, ys_last, run_mean, i_hold, i_change, gref, ref_change = (
        xs[:4], xs[4], xs[5], xs[6], xs[7], xs[8], xs[9], xs[10], xs[11])
    es = xs[n_v:]
    ns = ca.SX.sym("ns", len(INT_STATE_NAMES))
    n_same, n_coast, n_agree, n_bad, faulted, n_safe, governing, was_limited = (
        ns[k] for k in range(8))
    x_meas = ca.SX.sym("x_meas")
    x_ref = ca.SX.sym("x_ref")

    # Validation first. Every comparison with NaN is false, so NaN and +-inf fail the range
    # tests, and if_else selects (it never multiplies by 0), so a rejected value cannot leak.
    valid = ca.logic_and(x_meas >= x_min, x_meas <= x_max)
    dmeas = (x_meas - x_u) * inv_x_scale
    coasting = n_coast > 0
    # The law's demand comes first: it needs only the state held and the reference, and the
    # frozen-camera detector reads it.
    ref_ok = ca.logic_and(x_ref >= x_min, x_ref <= x_max)
    # Blind in the previous sample (or an impossible reference): hold the reference.
    dref = ca.if_else(ca.logic_and(ref_ok, ca.logic_not(coasting)),
                      (x_ref - x_u) * inv_x_scale, dref_last)
    # Re-acquisition (docs/firmware.md): after init, a returning reading or the safe state
    # the law follows the host's reference plus an offset that starts where the indenter is
    # and decays first-order (reacquire_tau), at most reacquire_speed fast: a moving host
    # reference is followed without lag, only the offset is removed gently.
    # Right after virco_init (governing 2) the offset is not known yet (init has no
    # reference): it starts here, at the estimate, which init set to the reading.
    gov = governing > 0
    # The acquisition window (docs/firmware.md, "Re-acquisition"): for acquire_time after
    # virco_init every fresh reading corrects the observer, however far from its prediction;
    # the first step anchors the offset.
    acquiring = governing > 1
    anchor = governing >= acquire_n1
    gbase = ca.if_else(anchor, zs[0] - dref, gref)
    r = ca.if_else(anchor, zs[0], ca.if_else(gov, dref + gref, dref))
    # Force limit: the reference capped so that the ES-LKF's force on the oocyte stays below
    # F_max (design/force_limit.py); dref_last keeps the reference asked for.
    dref_eff, dref_cap, limited = force_limit(t, dev, eslkf, zs[0], zs[1], float(design.S[1]),
                                              es, r, x_lo, was_limited > 0)
    I_hat = (cI @ zs)[0]
    u = kff * dref_eff + ki * qs - I_hat
    high = u > i_max
    low = u < -i_max
    clamped = ca.if_else(high, i_max, ca.if_else(low, -i_max, u))
    # Frozen camera: identical readings for far longer than the recent intervals between
    # changes (a live camera's noise or the indenter's motion changes the reading), or, once the
    # run is freeze_min_run long, while the law's current has grown by more than a still
    # indenter allows (the oocyte would have to push back that much harder; a creeping oocyte's
    # force only relaxes). A frozen run counts run_max from then on, so it stays frozen until
    # the reading changes, whatever the mean.
    same = ca.logic_and(valid, dmeas == ys_last)
    threshold = run_min + run_factor * ca.if_else(run_mean < mean_max, run_mean, mean_max)
    run = n_same + 1
    pushed = _all(run >= run_min, clamped - i_change > i_push)
    # By its length only for a noisy camera (a short mean interval makes a long run
    # improbable alive); for any camera once the law's reference has moved since the reading
    # last changed, the probe's steps aside (a live camera would have seen the indenter
    # follow), or once the probe has
    # moved the law's reference away from the oocyte for long enough with no oocyte held back
    # (below): a still indenter read by a quiet camera is not a frozen camera.
    moved = dref_cap - ref_change
    # ... both without the probe's steps and with them (with no oocyte held back, one per
    # sample of the run from freeze_min_run on): a host that approaches as fast as the probe
    # retracts leaves the law's reference, and a live indenter, still.
    free = es[2] > free_s
    moved_all = moved - probe_step * ca.if_else(_all(free, run > run_min), run - run_min, 0)
    ref_moved = _all(run >= run_min, ca.logic_or(moved > ref_move, -moved > ref_move),
                     ca.logic_or(moved_all > ref_move, -moved_all > ref_move))
    by_length = _all(run >= threshold, run_mean < quiet_n)
    probed = _all(run >= probe_n, free)
    # Once judged frozen (run_max), a run stays frozen until the reading changes.
    frozen = ca.logic_and(same, ca.logic_or(ca.logic_or(n_same >= run_max, by_length),
                                            ca.logic_or(ca.logic_or(ref_moved, probed),
                                                        pushed)))
    fresh = ca.logic_and(valid, ca.logic_not(frozen))
    step_from_last = dmeas - ys_last
    consistent = ca.logic_or(acquiring, _all(valid, step_from_last <= jump,
                                             -step_from_last <= jump))
    innovation = dmeas - zs[0]
    # A reading near the prediction corrects the observer; after coasting (the camera
    # returning) a near reading re-seeds it instead, bumplessly, as a confirmed far one does:
    # corrected through its gains the observer's virtual input would ring on the error the
    # coasting left.
    close = _all(fresh, innovation <= jump, -innovation <= jump)
    # Further than reseed_jump (within max_jump): re-seeded at once, as a returning reading.
    big = ca.logic_or(innovation > big_jump, -innovation > big_jump)
    near = ca.logic_and(fresh, ca.logic_or(acquiring, _all(close, ca.logic_not(coasting),
                                                           ca.logic_not(big))))
    # Counted up to reseed_frames (all the re-seed needs), compared in integers.
    n_agree_next = ca.if_else(fresh, ca.if_else(consistent, ca.if_else(
        n_agree >= n_reseed, n_reseed, n_agree + 1), 1), 0)
    confirmed = ca.if_else(consistent, n_agree >= n_reseed_1, n_reseed_1 <= 0)
    reseed = ca.logic_and(ca.logic_not(acquiring), ca.logic_or(
        _all(coasting, fresh, ca.logic_or(close, confirmed)), ca.logic_and(close, big)))
    use = ca.logic_or(near, reseed)
    # Latched beyond max_dropout without a used reading; while fresh readings are back and
    # being confirmed, up to reseed_frames later (a fault shorter than max_dropout never
    # latches for its confirmation frames).
    blind_too_long = ca.logic_and(ca.logic_not(use), ca.logic_or(
        ca.logic_and(n_coast >= n_dropout, ca.logic_not(fresh)), n_coast >= n_latch))
    fault = ca.logic_or(
        faulted > 0, ca.logic_or(blind_too_long,
                                 _all(valid, ca.logic_not(consistent), n_bad >= n_bad_max)))
    # A run that is not frozen counts up to run_max - 1: run_max marks a frozen run.
    n_same_next = ca.if_else(valid, ca.if_else(same, ca.if_else(
        frozen, run_max, ca.if_else(n_same >= run_max_1, run_max_1, n_same + 1)), 0), n_same)
    # Saturated before the increment, so that the sum cannot overflow even for an analysis
    # that does not know the count's invariant (n_coast <= latch_n + 1).
    n_coast_next = ca.if_else(use, 0, ca.if_else(n_coast > n_latch, n_latch, n_coast) + 1)
    n_bad_next = ca.if_else(valid, ca.if_else(consistent, 0, ca.if_else(
        n_bad >= n_bad_max, n_bad, n_bad + 1)), n_bad)
    changed = ca.logic_and(valid, ca.logic_not(same))
    run_mean_next = ca.if_else(_all(changed, n_same >= 0),
                               run_mean + alpha * (run - run_mean), run_mean)
    ys_next = ca.if_else(valid, dmeas, ys_last)

    # A frozen camera has misled the observer for a whole run of readings before it was
    # detected, so its prediction cannot be coasted on as after a dropout: while the readings
    # were frozen in the previous sample (the run still reaches the threshold), and until they
    # change, the controller is in the safe state, as it is once the fault has latched. There
    # the current ramps from the hold current (the average before the camera failed, which the
    # frozen run has not touched) to -i_retract, pulling the indenter away from the oocyte.
    # Blind beyond max_coast: the safe state too (the prediction of the unstable indenter
    # drifts; the fault latches at max_dropout only).
    off = ca.logic_or(ca.logic_or(fault, n_same >= run_max),
                      ca.logic_and(ca.logic_not(use), n_coast >= n_coast_safe))
    ramp = ca.if_else(n_safe >= n_ramp, n_ramp, n_safe) * inv_n_ramp
    # (Within +-i_max as a convex combination of two currents within it; clamped so that an
    # interval analysis sees it too.)
    i = ca.if_else(off, _clamp(i_hold + (i_end - i_hold) * ramp, -i_max, i_max), clamped)
    saturated = ca.logic_and(ca.logic_not(off), ca.logic_or(high, low))
    # The hold current learns from the samples whose reading changed (never from a frozen run),
    # each current weighted by the samples it stood for: an average over time, hold_tau.
    i_hold_next = ca.if_else(_all(changed, n_same >= 0, ca.logic_not(off)),
                             i_hold + beta * ca.if_else(run < hold_n, run, hold_n) * (i - i_hold),
                             i_hold)
    i_change_next = ca.if_else(changed, i, i_change)
    # With no oocyte held back (the ES-LKF's force on it below F_free) nothing can throw the
    # indenter out, while the unstable spring is quick: the ramp ends after its first sample.
    n_safe_next = ca.if_else(off, ca.if_else(ca.logic_or(es[2] > free_s, n_safe >= n_ramp),
                                             n_ramp, n_safe + 1), 0)
    e = dref_eff - zs[0]
    # The integrator holds in the safe state (no control action) and under conditional
    # integration.
    hold = ca.logic_or(off, ca.logic_and(saturated, e * u > 0))
    q_int = qs + Ts * e
    qs_next = ca.if_else(hold, qs, ca.if_else(q_int > qs_max, qs_max,
                                              ca.if_else(q_int < -qs_max, -qs_max, q_int)))
    # Without a near reading the observer coasts on its prediction, and its virtual input's
    # rate z4 is set to 0 (no reading, no evidence that the disturbance changes).
    zs_pred = Ad @ zs + Bd @ ca.vertcat(i, ca.if_else(near, dmeas, zs[0]))
    # Re-seed at the returning reading, keeping I_hat of eq. (11): the current does not jump.
    zs_next = ca.vertcat(ca.if_else(reseed, dmeas, zs_pred[0]), zs_pred[1],
                         ca.if_else(reseed, zs_pred[2] + z3_per_z1 * (dmeas - zs_pred[0]),
                                    zs_pred[2]), ca.if_else(near, zs_pred[3], 0))
    # The ES-LKF is its own function (eslkf), run after this one with the current applied:
    # corrected by a near reading, coasting otherwise; at a re-seed its positions (and delayed
    # positions) move to the reading, its velocity and force stay (bumpless, like the GeLESO's).
    # This step writes the law's states only.
    es_inputs, es_next = eslkf_step(t, eslkf, x_u, inv_x_scale)
    # The ES-LKF's states within their bounds in its own function (its values are live there).
    es_next = ca.vertcat(*(_clamp(es_next[j], es_lo[j], es_hi[j]) for j in range(eslkf.n)))
    # The governed reference: to the returning reading, to the estimate in the safe state
    # (the law takes over from where the indenter is), else on its way to the host's.
    step_g = gbase * gov_rate
    step_g = ca.if_else(step_g > gov_step, gov_step, ca.if_else(step_g < -gov_step, -gov_step,
                                                              step_g))
    arrived = ca.logic_and(gbase <= gov_step, -gbase <= gov_step)
    # The first used reading after the observer coasted (a re-seed, or a near reading after a
    # dropout or a frozen run) starts it at the reading: where the indenter really is.
    returned = reseed
    # The probe (docs/firmware.md, "The probe"): a run of identical readings at least
    # freeze_min_run long with no oocyte held back moves the law's reference, from where the
    # indenter is believed to be at the run's freeze_min_run-th sample, away from the oocyte,
    # slowly. A live camera sees the indenter follow (the run ends; the offset then decays as
    # a re-acquisition); a frozen one does not, and the run is judged frozen at
    # freeze_probe_n. Starting from the estimate, the law stops closing an error that a
    # frozen reading hides (its push would grow). Out of contact the unstable spring makes a
    # frozen camera's hidden drift grow, and a still indenter read by a quiet camera cannot
    # otherwise be told from it.
    probing = (_all(same, run >= run_min, ca.logic_not(off), free)
               if dev.freeze_probe_speed > 0 else ca.SX(0))
    probe_from = ca.if_else(ca.logic_or(run - 1 < run_min, ca.logic_not(gov)),
                            zs_next[0] - dref, gbase)
    gref_next = ca.if_else(returned, dmeas - dref, ca.if_else(off, zs_next[0] - dref, ca.if_else(
        probing, probe_from - probe_step, gbase - step_g)))
    governing_next = ca.if_else(_all(ca.logic_not(returned), ca.logic_not(off),
                                     ca.logic_not(probing)),
                                ca.if_else(governing > 2, governing - 1, ca.if_else(
                                    ca.logic_and(gov, ca.logic_not(arrived)), 1, 0)), 1)
    # The law's reference (after the force limit's cap) at the last change, moved along with
    # the probe's own steps: the reference's-move rule sees the host's moves and the
    # re-acquisition's, not the probe's (nor a capped host's).
    ref_change_next = ca.if_else(changed, dref_cap, ca.if_else(
        ca.logic_and(probing, ca.logic_not(returned)),
        ref_change + (gref_next - ca.if_else(gov, gbase, 0)), ref_change))
    running = ca.vertcat(zs_next, qs_next, dref, ys_next, run_mean_next, i_hold_next,
                         i_change_next, gref_next, ref_change_next)
    xs_next = running
    ns_next = ca.vertcat(n_same_next, n_coast_next, n_agree_next, n_bad_next,
                         ca.if_else(fault, 1, 0), n_safe_next, governing_next,
                         ca.if_else(limited, 1, 0))
    status = (ca.if_else(saturated, STATUS_SATURATED, 0)
              + ca.if_else(use, 0, STATUS_MEAS_REJECTED)
              + ca.if_else(ref_ok, 0, STATUS_REF_REJECTED)
              + ca.if_else(fault, STATUS_FAULT, 0)
              + ca.if_else(frozen, STATUS_FROZEN, 0)
              + ca.if_else(reseed, STATUS_RESEEDED, 0)
              + ca.if_else(ca.logic_and(limited, ca.logic_not(off)), STATUS_LIMITED, 0))

    F_eslkf = eslkf_force(t, eslkf, es)
    # The tables are complete only now: the force measurement adds its entries as it is built.
    p = t.vector()
    ip = t.int_vector()
    # For the ES-LKF's step: the reading used without a re-seed (1), a re-seed (-1). One
    # integer, not two (near and reseed never hold together): with two the Cortex-M4F step
    # needs 104 B of stack, over its budget.
    flags = ca.if_else(near, 1, ca.if_else(reseed, -1, 0))
    step = ca.Function("virco_core_step", [xs, ns, x_meas, x_ref, p, ip],
                       [i, ns_next, status, flags, xs_next],
                       ["xs", "ns", "x_meas", "x_ref", "p", "ip"],
                       ["i", "ns_next", "status", "flags", "xs_next"])
    eslkf_f = ca.Function("virco_core_eslkf", [*es_inputs, p], [es_next],
                          ["es", "i", "x_meas", "flags", "p"], ["es_next"])
    # Every real state within its bound (docs/firmware.md, "State bounds"), after the law and
    # the ES-LKF: finite whatever the inputs, for ever, and far beyond anything a working
    # instrument reaches. A function of its own, run last: the step's values are dead then.
    lo = list(zs_lo) + [None] * 3 + [-mean_bound, -i_max, None, -view_w, -view_w]
    hi = list(zs_hi) + [None] * 3 + [mean_bound, i_max, None, view_w, view_w]
    xb = ca.SX.sym("xs", n_v)
    nb = ca.SX.sym("ns", len(INT_STATE_NAMES))
    bounded = [xb[j] if lo[j] is None else _clamp(xb[j], lo[j], hi[j]) for j in range(n_v)]
    # While re-acquiring (governing, after the step) the governed reference stays within
    # reacquire_lead of the estimate: an indenter caught far beyond where re-acquisition began
    # (fast, after a latch) is brought back from where it stopped, at reacquire_speed.
    here = bounded[0] - xb[5]
    held = ca.if_else(nb[6] > 0, _clamp(xb[10], here - gov_lead, here + gov_lead), xb[10])
    bounded[10] = _clamp(held, lo[10], hi[10])
    bounds_f = ca.Function("virco_core_bounds", [xb, nb, p], [ca.vertcat(*bounded)],
                           ["xs", "ns", "p"], ["xs_bounded"])
    # An impossible first reading starts the controller faulted: the safe state until a new init.
    init_ok = ca.logic_and(x_meas >= x_min, x_meas <= x_max)
    start = ca.if_else(init_ok, dmeas, 0)
    xs_init = ca.vertcat(start, 0, 0, 0, 0, start, start, mean_start, 0, 0, 0, start,
                         start, 0, 0, 0, *([start] * eslkf.latency))
    ns_init = ca.vertcat(run_start, 0, 0, 0, ca.if_else(init_ok, 0, 1), 0, acquire_n1, 0)
    init = ca.Function("virco_core_init", [x_meas, p, ip],
                       [xs_init, ns_init,
                        ca.if_else(init_ok, 0, STATUS_MEAS_REJECTED + STATUS_FAULT)],
                       ["x_meas", "p", "ip"], ["xs", "ns", "status"])
    estimates = ca.Function("virco_core_estimates", [xs, p],
                            [I_hat, x_scale * zs[0] + x_u, (cF @ zs)[0],
                             F_eslkf],
                            ["xs", "p"], ["I_hat", "x_hat", "F_hat", "F_eslkf"])
    # What design.json records of each bound and the proof asserts (docs/firmware.md, "State
    # bounds"): the clamps above, and what each other state is made of.
    v = t.value
    clamped = "clamped at the end of every step: "
    out_lo, out_hi = (v(dx_lo) + (r - x_lo) / X_SCALE for r in rejected_readings(x_lo, x_hi))
    real_bounds = [
        (v(dx_lo), v(dx_hi), clamped + BOUND_MEANING[0]),
        *((-v(zs_hi[j]), v(zs_hi[j]), clamped + BOUND_MEANING[j]) for j in (1, 2, 3)),
        (-v(qs_max), v(qs_max), "the integrator's anti-windup: i_max/(K_i x_scale)"),
        (v(dx_lo), v(dx_hi), "a reference within the field of view, or the one held"),
        (out_lo, out_hi, "a reading the core was given, within x_min - W and x_max + W (W "
                         "the field of view's width; it keeps only those within the view)"),
        (-v(mean_bound), v(mean_bound), clamped + "the longest run counted, run_max"),
        (-v(i_max), v(i_max), clamped + "+-i_max"),
        (-v(i_max), v(i_max), "a current of the step, within +-i_max"),
        (-v(view_w), v(view_w), clamped + "the width of the field of view"),
        (-v(view_w), v(view_w), clamped + "the width of the field of view (a reference in "
                                          "it, moved by the probe's steps)"),
        (v(dx_lo), v(dx_hi), clamped + "the field of view"),
        *((-v(es_hi[j]), v(es_hi[j]), clamped + m) for j, m in (
            (1, BOUND_MEANING[1]), (2, "the mass times the acceleration bound"),
            (3, "the mass times the acceleration's rate bound"))),
        *((v(dx_lo), v(dx_hi), clamped + "the field of view"),) * eslkf.latency]
    int_bounds = [
        (v(run_start), v(run_max), "from run_start at init; saturated at run_max"),
        (0, v(n_latch) + 1, "saturated at latch_n before its increment"),
        (0, v(n_reseed), "saturated at reseed_frames"),
        (0, v(n_bad_max), "saturated at max_rejected - 1"),
        (0, 1, "a flag"),
        (0, v(n_ramp), "saturated at retract_ramp_n"),
        (0, v(acquire_n1), "from acquire_n1 at init, counted down"),
        (0, 1, "a flag")]
    every_bound = tuple(
        [StateBound(n.split(":")[0], float(lo_), float(hi_), why)
         for n, (lo_, hi_, why) in zip(state_names, real_bounds, strict=True)]
        + [StateBound(n.split(":")[0], float(lo_), float(hi_), why, integer=True)
           for n, (lo_, hi_, why) in zip(INT_STATE_NAMES, int_bounds, strict=True)])
    return ControlLaw(step=step, init=init, estimates=estimates, constants=tuple(t.constants),
                      state_names=state_names, status_bits=STATUS_BITS,
                      int_constants=tuple(t.int_constants), int_state_names=INT_STATE_NAMES,
                      eslkf=eslkf_f, n_law_state=n_v, bounds=bounds_f, view=(x_lo, x_hi),
                      state_bounds=every_bound)


def _clamp(x: ca.SX, lo: ca.SX, hi: ca.SX) -> ca.SX:
    return ca.if_else(x > hi, hi, ca.if_else(x < lo, lo, x))


def _all(*conditions: ca.SX) -> ca.SX:
    out = conditions[0]
    for c in conditions[1:]:
        out = ca.logic_and(out, c)
    return out
