"""Batch Monte Carlo of closed-loop trials: the generated controller and the realistic plant in C.

:func:`run_trials` runs a table of trials (numpy structured array :data:`TRIAL_DTYPE`, one row per
trial: the true plant, the oocyte, the camera) through ``harness/runners/c/virco_batch.c``, which is
compiled together with a generated firmware folder and steps ``virco_step`` against the plant of
:mod:`virco.harness.world.plant` (elastic: exact piecewise-linear; Hertz and viscoelastic: RK4 with
contact location) and the camera of :mod:`virco.harness.world.camera`. :func:`run_parallel` splits
the table over processes. Each trial depends only on its own row, so the results do not depend on
how the table is split. A trial may carry one camera fault (a freeze, a dropout, an offset
after it, a host that re-initialises a latched controller); the envelope runs
(``envelope=True``) add the figures of harness/experiments/envelope.py to each trial's.

:func:`draw_trials` makes the table of a certification sweep (``virco sweep``): trial ``k`` of
seed ``S`` is drawn from ``numpy.random.default_rng([S, k])`` alone, so any one trial can be
replayed without the others.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
from pathlib import Path

import numpy as np

from .firmware import HOST_FLAGS, WARNING_FLAGS, build_shared

__all__ = ["TRIAL_DTYPE", "RESULT_DTYPE", "MODELS", "FAULT_KINDS", "STATUS_BITS", "SUBSTEPS",
           "SWEEP_SUBSTEPS", "GRACE_TIME", "BatchLibrary", "run_trials", "run_parallel",
           "library_path", "run_scenario", "trial", "MAX_LATENCY"]

_C = Path(__file__).with_name("c")
#: Sources compiled with a generated folder (the trajectory harness and the batch).
SOURCES = (_C / "virco_harness.c", _C / "virco_batch.c")
#: RK4 substeps per sample for the Hertz and viscoelastic plants of a scenario run (h = Ts/2 =
#: 0.5 ms: the stiffest contact, 0.05 N/m on 8 mg, rings at ~80 rad/s, so h*omega = 0.04;
#: against the plant.py DOP853 integrator, trajectories agree to 1e-14 m).
SUBSTEPS = 2
#: RK4 substeps per sample of the Monte Carlo (:func:`run_trials`, :func:`run_parallel`,
#: ``virco sweep``): one, h*omega = 0.08, trajectories within 1e-13 m of DOP853 (the tests'
#: bound is 1e-12 m, the camera's noise 5e-8 m) at half the cost of the Hertz contact, where a
#: sweep spends most of its plant time.
SWEEP_SUBSTEPS = 1
#: Oocyte models, by the C code's number.
MODELS = ("elastic", "hertz", "viscoelastic")
#: Camera faults of a trial (``fault_kind``), by the C code's number: ``'freeze'`` delivers the
#: reading last delivered before it, ``'dropout'`` NaN (as harness/world/camera.py's Camera).
FAULT_KINDS = ("none", "freeze", "dropout")
#: Status bits ``1 << b`` by b, as the firmware's ABI numbers them (``bit_samples`` columns).
STATUS_BITS = ("SATURATED", "MEAS_REJECTED", "REF_REJECTED", "FAULT", "FROZEN", "RESEEDED",
               "LIMITED", "BIT7")
#: After a fault's end, the time in which a status bit is still the fault's doing, not a false
#: alarm [s] (virco_batch.c's GRACE_TIME).
GRACE_TIME = 0.5

#: One row per trial; the layout of ``virco_trial_t``.
TRIAL_DTYPE = np.dtype([
    ("m", "f8"), ("K_v", "f8"), ("K_m", "f8"), ("K_e", "f8"), ("x_u", "f8"),
    ("model", "i4"), ("latency", "i4"),
    ("k", "f8"), ("k1", "f8"), ("tau", "f8"), ("x_c", "f8"),
    ("noise_rms", "f8"), ("quantum", "f8"), ("x0", "f8"), ("seed", "u8"),
    ("v0", "f8"), ("u0", "f8"),
    # One camera fault (all 0: none): its kind (FAULT_KINDS), first sample and length
    # [samples]; every reading from its end on offset by fault_offset [m]; and whether the host
    # calls virco_init at the first sample from the fault's end on after a latched FAULT.
    ("fault_kind", "i4"), ("reinit_after_latch", "i4"),
    ("fault_start", "i8"), ("fault_length", "i8"), ("fault_offset", "f8"),
], align=True)
#: One row per trial; the layout of ``virco_trial_result_t``. The fields from ``envelope`` on
#: are computed by envelope runs (``envelope`` = 1: :meth:`BatchLibrary.run` or
#: :meth:`BatchLibrary.scenario` with ``envelope=True``, or a trial with a fault), else 0
#: (what :func:`run_trials` returns for the Monte Carlo is unchanged). ``x_true`` and the
#: force are the plant's before each sample, as a scenario records them:
#:
#: * ``past_reference``: max of ``x_true - x_ref`` from the fault's start [m];
#: * ``peak_force``: max of ``-F_Oo`` (the force on the oocyte) from the fault's start [N];
#: * ``forward_after_latch``: the largest ``x_true - x_true(latch)`` after the first sample
#:   with FAULT, up to the sample the host re-initialised at (0 without a latch) [m];
#: * ``detection``: samples from the fault's start to the first FROZEN or FAULT bit (-1: none);
#: * ``latched``, ``reinit``: the sample of the first FAULT bit, of the host's virco_init (-1);
#: * ``false_alarms``: OR of the status bits outside [fault start, fault end + GRACE_TIME]
#:   (every sample's when the trial has no fault);
#: * ``limited_switches``: samples with LIMITED after one without;
#: * ``accessors_finite``: the current and the four estimates finite at every sample;
#: * ``status_or``, ``bit_samples``: OR of every status; samples with bit ``1 << b``.
RESULT_DTYPE = np.dtype([
    ("rms_error", "f8"), ("max_error", "f8"), ("peak_current", "f8"),
    ("saturated", "i8"), ("rejected", "i8"), ("faulted", "i8"), ("finite", "i8"),
    ("envelope", "i8"), ("past_reference", "f8"), ("peak_force", "f8"),
    ("forward_after_latch", "f8"), ("detection", "i8"), ("latched", "i8"), ("reinit", "i8"),
    ("false_alarms", "i8"), ("limited_switches", "i8"), ("accessors_finite", "i8"),
    ("status_or", "i8"), ("bit_samples", "i8", (8,)),
], align=True)


def library_path(folder: str | Path) -> Path:
    """The shared library of a generated folder with the batch sources (built once, cached)."""
    return build_shared(folder, extra_sources=SOURCES, flags=HOST_FLAGS + WARNING_FLAGS)


class BatchLibrary:
    """The batch entry points of a library built by :func:`library_path`."""

    def __init__(self, library: str | Path):
        self._lib = lib = ctypes.CDLL(str(library))
        f8 = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
        trials = np.ctypeslib.ndpointer(TRIAL_DTYPE, flags="C_CONTIGUOUS")
        results = np.ctypeslib.ndpointer(RESULT_DTYPE, flags="C_CONTIGUOUS")
        lib.virco_batch_run.argtypes = [ctypes.c_size_t, trials, ctypes.c_size_t, f8,
                                        ctypes.c_double, ctypes.c_int, results]
        lib.virco_batch_run.restype = None
        lib.virco_batch_envelope.argtypes = lib.virco_batch_run.argtypes
        lib.virco_batch_envelope.restype = None
        lib.virco_batch_trace.argtypes = [trials, ctypes.c_size_t, f8, ctypes.c_double,
                                          ctypes.c_int, results, f8, f8]
        lib.virco_batch_trace.restype = None
        opt = _optional(np.float64)
        lib.virco_batch_scenario.argtypes = [
            trials, ctypes.c_size_t, f8, ctypes.c_double, ctypes.c_int, opt, opt,
            ctypes.c_double, ctypes.c_double, ctypes.c_size_t, results,
            f8, f8, f8, f8, f8, f8, f8, f8,
            np.ctypeslib.ndpointer(np.uint32, flags="C_CONTIGUOUS"),
            np.ctypeslib.ndpointer(np.uint8, flags="C_CONTIGUOUS"), f8, ctypes.c_int]
        lib.virco_batch_scenario.restype = ctypes.c_size_t

    def run(self, trials: np.ndarray, x_ref: np.ndarray, Ts: float,
            substeps: int = SUBSTEPS, envelope: bool = False) -> np.ndarray:
        """The figures of every trial (:data:`RESULT_DTYPE`); ``envelope``: the envelope's
        figures for every trial (else only for those with a camera fault)."""
        trials = np.ascontiguousarray(trials, dtype=TRIAL_DTYPE)
        x_ref = np.ascontiguousarray(x_ref, dtype=np.float64)
        out = np.zeros(trials.size, RESULT_DTYPE)
        if trials.size:
            run = self._lib.virco_batch_envelope if envelope else self._lib.virco_batch_run
            run(trials.size, trials, x_ref.size, x_ref, Ts, substeps, out)
        return out

    def trace(self, trial: np.ndarray, x_ref: np.ndarray, Ts: float,
              substeps: int = SUBSTEPS) -> dict:
        """One trial with its trajectory: ``x_true`` (before each sample), ``i``, figures."""
        trial = np.ascontiguousarray(np.atleast_1d(trial)[:1], dtype=TRIAL_DTYPE)
        x_ref = np.ascontiguousarray(x_ref, dtype=np.float64)
        out = np.zeros(1, RESULT_DTYPE)
        x_true, current = np.empty(x_ref.size), np.empty(x_ref.size)
        self._lib.virco_batch_trace(trial, x_ref.size, x_ref, Ts, substeps, out, x_true, current)
        return {"x_true": x_true, "i": current, "figures": out[0]}


    def scenario(self, trial: np.ndarray, x_ref: np.ndarray, Ts: float,
                 noise: np.ndarray | None = None, x_c: np.ndarray | None = None,
                 x_min: float = -np.inf, x_max: float = np.inf, chunk: int = 0,
                 substeps: int = SUBSTEPS, envelope: bool = False) -> dict:
        """One trial recorded as :func:`~virco.harness.experiments.closed_loop.run_closed_loop`
        records it.

        Parameters
        ----------
        noise : ndarray, optional
            The camera's standard normal draw of each exposure (its reading adds
            ``noise_rms * noise[k]``); default the trial's own generator.
        x_c : ndarray, optional
            The oocyte surface during each sample [m] (default fixed at the trial's ``x_c``).
        x_min, x_max, chunk : float, float, int
            The run ends after a chunk of ``chunk`` samples (0: never) that leaves the indenter
            outside [x_min, x_max]; the arrays then hold the samples run.
        envelope : bool
            Compute the envelope's figures (:data:`RESULT_DTYPE`; a trial with a camera fault
            has them anyway).

        Returns
        -------
        dict
            ``x_true``, ``x_meas``, ``x_ref``, ``i``, ``force_true``, ``force_estimate``,
            ``position_estimate``, ``virtual_input``, ``force_eslkf``, ``status``, ``in_contact``,
            ``figures``
            (:data:`RESULT_DTYPE`) and ``end``, the plant's final ``x``, ``v`` and ``u``.
        """
        trial = np.ascontiguousarray(np.atleast_1d(trial)[:1], dtype=TRIAL_DTYPE)
        x_ref = np.ascontiguousarray(x_ref, dtype=np.float64)
        n = x_ref.size
        for name, a in (("noise", noise), ("x_c", x_c)):
            if a is not None and np.shape(a) != (n,):
                raise ValueError(f"{name} must have one entry per sample ({n})")
        noise = None if noise is None else np.ascontiguousarray(noise, dtype=np.float64)
        x_c = None if x_c is None else np.ascontiguousarray(x_c, dtype=np.float64)
        out = np.zeros(1, RESULT_DTYPE)
        rec = {k: np.empty(n) for k in ("x_true", "x_meas", "i", "force_true", "force_estimate",
                                        "position_estimate", "virtual_input", "force_eslkf")}
        status, contact, end = np.empty(n, np.uint32), np.empty(n, np.uint8), np.empty(3)
        done = self._lib.virco_batch_scenario(
            trial, n, x_ref, Ts, substeps, noise, x_c, x_min, x_max, chunk, out,
            rec["x_true"], rec["x_meas"], rec["i"], rec["force_true"], rec["force_estimate"],
            rec["position_estimate"], rec["virtual_input"], rec["force_eslkf"], status, contact,
            end, int(bool(envelope)))
        rec = {k: v[:done] for k, v in rec.items()}
        rec.update(x_ref=x_ref[:done].copy(), status=status[:done],
                   in_contact=contact[:done].astype(bool), figures=out[0],
                   end={"x": end[0], "v": end[1], "u": end[2]})
        return rec


def _optional(dtype):
    """A ctypes argument type for an array of ``dtype`` or None (NULL)."""
    base = np.ctypeslib.ndpointer(dtype, flags="C_CONTIGUOUS")

    class Optional(base):
        @classmethod
        def from_param(cls, obj):
            return None if obj is None else base.from_param(obj)
    return Optional


def run_trials(folder: str | Path, trials: np.ndarray, x_ref: np.ndarray, Ts: float,
               substeps: int = SWEEP_SUBSTEPS, envelope: bool = False) -> np.ndarray:
    """Run the trials in this process with the controller of a generated folder."""
    return BatchLibrary(library_path(folder)).run(trials, x_ref, Ts, substeps, envelope)


# -- scenarios: one closed loop, recorded ------------------------------------------------------
#: Longest camera latency of the C camera [frames] (virco_batch.c's MAX_LATENCY).
MAX_LATENCY = 16
_LIBRARIES: dict = {}


def trial(plant: dict) -> np.ndarray | None:
    """The TRIAL_DTYPE row of a plant given as numbers, or None when the C does not model it.

    ``plant`` holds the fields of :data:`TRIAL_DTYPE` (SI units; ``model`` by its name in
    :data:`MODELS`, ``fault_kind`` by its number or its name in :data:`FAULT_KINDS`); missing
    ones are 0. The C models the three oocytes of :data:`MODELS`, an
    elastic contact with a usable equilibrium (``|K_m + k| >= 1e-6`` N/m), a viscoelastic one with
    ``tau > 0`` and a camera latency below :data:`MAX_LATENCY`.
    """
    plant = dict(plant)
    model = plant.pop("model")
    if model not in MODELS:
        return None
    row = np.zeros(1, TRIAL_DTYPE)
    row["model"] = MODELS.index(model)
    if isinstance(plant.get("fault_kind"), str):
        plant["fault_kind"] = FAULT_KINDS.index(plant["fault_kind"])
    for key, value in plant.items():
        row[key] = value
    if (model == "elastic" and abs(row["K_m"][0] + row["k"][0]) < 1e-6
            or model == "viscoelastic" and not row["tau"][0] > 0.0
            or not 0 <= row["latency"][0] < MAX_LATENCY):
        return None
    return row


def run_scenario(folder: str | Path, plant: dict, x_ref: np.ndarray, Ts: float,
                 noise: np.ndarray | None = None, x_c: np.ndarray | None = None,
                 x_min: float = -np.inf, x_max: float = np.inf, chunk: int = 0) -> dict | None:
    """One closed loop of a generated folder's controller on the C plant ``plant`` (see
    :func:`trial`), recorded (:meth:`BatchLibrary.scenario`); None when the C does not model
    that plant."""
    row = trial(plant)
    if row is None:
        return None
    folder = Path(folder)
    lib = _LIBRARIES.get(folder)
    if lib is None:
        lib = _LIBRARIES[folder] = BatchLibrary(library_path(folder))
    return lib.scenario(row, x_ref, Ts, noise=noise, x_c=x_c, x_min=x_min, x_max=x_max,
                        chunk=chunk)


# -- processes ---------------------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(library: str, x_ref: np.ndarray, Ts: float, substeps: int,
                 envelope: bool = False) -> None:
    _WORKER.update(lib=BatchLibrary(library), x_ref=x_ref, Ts=Ts, substeps=substeps,
                   envelope=envelope)


def _work(task):
    start, trials = task
    w = _WORKER
    return start, w["lib"].run(trials, w["x_ref"], w["Ts"], w["substeps"], w["envelope"])


def run_parallel(folder: str | Path, trials: np.ndarray, x_ref: np.ndarray, Ts: float,
                 jobs: int | None = None, chunk: int = 64, progress=None,
                 substeps: int = SWEEP_SUBSTEPS, envelope: bool = False) -> np.ndarray:
    """Run the trials split over ``jobs`` processes (default: every core).

    Parameters
    ----------
    progress : callable, optional
        ``progress(done, total)``, called as chunks of trials complete.
    envelope : bool
        Compute the envelope's figures of every trial (:meth:`BatchLibrary.run`).

    Returns
    -------
    ndarray of RESULT_DTYPE
        In the order of ``trials``, whatever ``jobs`` and ``chunk`` are.
    """
    trials = np.ascontiguousarray(trials, dtype=TRIAL_DTYPE)
    library = str(library_path(folder))  # built once, before the workers start
    jobs = max(1, min(jobs or os.cpu_count() or 1, max(1, trials.size)))
    out = np.zeros(trials.size, RESULT_DTYPE)
    tasks = [(s, trials[s:s + chunk]) for s in range(0, trials.size, chunk)]
    done = 0
    if jobs == 1:
        _init_worker(library, x_ref, Ts, substeps, envelope)
        results = map(_work, tasks)
        pool = None
    else:
        # fork: the workers start at once and inherit nothing they need but the arguments.
        ctx = multiprocessing.get_context("fork")
        pool = ctx.Pool(jobs, _init_worker, (library, x_ref, Ts, substeps, envelope))
        results = pool.imap_unordered(_work, tasks)
    try:
        for start, res in results:
            out[start:start + res.size] = res
            done += res.size
            if progress is not None:
                progress(done, trials.size)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return out
