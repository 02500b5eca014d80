"""The camera-fault envelope: what a failing camera does to the indenter, over a matrix of cells.

A cell is the paper's 10 µm load/unload test (:func:`~virco.harness.experiments.closed_loop.
load_unload_reference`, the oocyte's surface at ``x_u``) with one camera fault: its kind
(a freeze repeats the reading last delivered, a dropout delivers NaN), its duration, the phase
of the test it starts in, the oocyte (model and stiffness, :func:`~virco.harness.experiments.
scenarios.make_oocyte`) and the camera's noise, on 0.05 µm pixels with one frame of latency.
Each run is the whole test, its last hold extended so that it lasts at least
:data:`SETTLE` after the fault's end. Every cell runs in C (``harness/runners/c/virco_batch.c``,
an envelope run: the fault injected as :class:`~virco.harness.world.camera.Camera` injects it),
split over the cores by :func:`~virco.harness.runners.batch.run_parallel`; the figures are
computed there, sample by sample (:data:`~virco.harness.runners.batch.RESULT_DTYPE`).

:func:`envelope_matrix` runs the matrix and, beside it, the false-alarm matrix: no fault, over
long references (a 60 s hold at 10 µm depth, 60 s of slow sine indentation), every oocyte and
noise. The result holds every cell and, per fault kind x duration x phase, the worst cell of each
figure over the oocytes and noises, named. :func:`envelope_check` judges a folder's firmware on
it against :class:`Bounds`. Figures in SI units.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..runners.batch import (FAULT_KINDS, GRACE_TIME, MODELS, RESULT_DTYPE, STATUS_BITS,
                             SWEEP_SUBSTEPS, TRIAL_DTYPE, run_parallel)
from ..world import elementary as el
from ..world.oocyte import ElasticOocyte, HertzOocyte, ViscoelasticOocyte
from .closed_loop import load_unload_reference
from .scenarios import OOCYTE_MODELS, make_oocyte

__all__ = ["KINDS", "DURATIONS", "PHASES", "STIFFNESSES", "NOISES", "PIXEL", "LATENCY",
           "SETTLE", "GRACE_TIME", "ALARM_BITS", "FALSE_ALARM_REFERENCES", "SAFETY_LINES", "Grid",
           "Bounds", "EnvelopeResult", "phase_starts", "cell_name", "false_alarm_references",
           "envelope_trials", "envelope_matrix", "false_alarm_matrix", "worst_cells",
           "envelope_check", "judge_envelope"]

#: Fault kinds of the matrix (harness/world/camera.py's).
KINDS = ("freeze", "dropout")
#: Fault durations [s]: from a single frame to 3 s, closely around the observer's coasting
#: limit (``max_dropout``, 0.2 s by default).
DURATIONS = tuple(ms * 1e-3 for ms in (1, 10, 20, 50, 100, 150, 195, 199, 201, 300, 1000,
                                       3000))
#: Phases of the load/unload test a fault starts in (:func:`phase_starts`).
PHASES = ("out-of-contact", "loading", "dwell", "unloading")
#: Oocyte stiffnesses [N/m], the paper's range.
STIFFNESSES = (0.006, 0.02, 0.05)
#: Camera noise RMS [m].
NOISES = (0.0, 5e-9, 20e-9, 50e-9)
#: The camera's pixels [m] (its readings are rounded to them) and its latency [frames].
PIXEL = 0.05e-6
LATENCY = 1
#: Each run lasts at least this long after its fault's end [s].
SETTLE = 0.5
#: Status bits that are alarms: a reading not used, a reference refused, a latched fault, a
#: frozen camera, a re-seeded observer. Saturation and the force limit (LIMITED) are the loop's
#: normal work and are reported on their own.
ALARM_BITS = 0x02 | 0x04 | 0x08 | 0x10 | 0x20
#: The references of the false-alarm matrix.
FALSE_ALARM_REFERENCES = ("hold-60s", "sine-0.1Hz")

_TEST = {"approach": 2e-6, "depth": 10e-6, "ramp_time": 2.0, "hold": 0.3}


@dataclasses.dataclass(frozen=True)
class Grid:
    """The cells of an envelope matrix: every combination of these (SI units).

    ``offsets``: readings offset by this much from each fault's end on [m] (a bumped camera);
    ``reinit``: the host calls ``virco_init`` with the reading at the first sample from the
    fault's end on after a latched FAULT (False: the firmware's latch holds to the run's end);
    ``seed``: the camera noise's, the same in every cell (common random numbers).
    """

    kinds: tuple = KINDS
    durations: tuple = DURATIONS
    phases: tuple = PHASES
    models: tuple = OOCYTE_MODELS
    stiffnesses: tuple = STIFFNESSES
    noises: tuple = NOISES
    offsets: tuple = (0.0,)
    reinit: bool = False
    seed: int = 0

    @property
    def size(self) -> int:
        return (len(self.kinds) * len(self.durations) * len(self.phases) * len(self.models)
                * len(self.stiffnesses) * len(self.noises) * len(self.offsets))

    def to_json(self) -> dict:
        return {**{k: list(v) for k, v in dataclasses.asdict(self).items()
                   if isinstance(v, tuple)},
                "reinit": self.reinit, "seed": self.seed, "pixel": PIXEL, "latency": LATENCY,
                "settle": SETTLE, "grace_time": GRACE_TIME, "cells": self.size}


@dataclasses.dataclass(frozen=True)
class Bounds:
    """What :func:`envelope_check` requires of every cell (SI units).

    ``past_reference``: the true position at most this far past the reference (towards the
    oocyte) from the fault's start on; ``force_ratio``: the peak force on the oocyte from the
    fault's start on at most this fraction of the device's ``F_max``; ``forward_after_latch``:
    a latched fault moves the indenter at most this far towards the oocyte from where it was at
    the latch; and no alarm bit (:data:`ALARM_BITS`) outside the fault's window (no fault: never;
    a latch that the host does not clear, ``Grid.reinit`` False, keeps its bits by design and is
    not judged on them), every accessor finite.
    """

    past_reference: float = 2e-6
    force_ratio: float = 1.0
    forward_after_latch: float = 0.0


def phase_starts(approach: float = 2e-6, depth: float = 10e-6, ramp_time: float = 2.0,
                 hold: float = 0.3) -> dict:
    """The moment [s] a fault starts in each phase of the load/unload test: a third into the first
    hold (out of contact: the tip meets the surface ``approach`` into the ramp), 1 s into the
    loading ramp, 0.2 s into the dwell at depth, 1 s into the unloading ramp."""
    t_ramp = ramp_time * (approach + depth) / depth
    return {"out-of-contact": hold / 3.0, "loading": hold + 1.0,
            "dwell": hold + t_ramp + 0.2, "unloading": 2.0 * hold + t_ramp + 1.0}


def cell_name(row: dict) -> str:
    """A cell's oocyte and camera in words: ``hertz, 0.05 N/m, 20 nm RMS`` (and its offset)."""
    name = f"{row['model']}, {row['K_Oo']:g} N/m, {row['noise_rms'] * 1e9:g} nm RMS"
    if row.get("offset"):
        name += f", offset {row['offset'] * 1e6:+g} µm"
    return name


def _plant(device, model: str, K: float, noise: float, x0: float, seed: int) -> np.ndarray:
    """The TRIAL_DTYPE row of the device's plant with this oocyte and camera, no fault."""
    row = np.zeros(1, TRIAL_DTYPE)
    for key in ("m", "K_v", "K_m", "K_e", "x_u"):
        row[key] = getattr(device, key)
    oo = make_oocyte(model, K, device.x_u, _TEST["depth"])
    row["model"] = MODELS.index(model)
    if isinstance(oo, ElasticOocyte):
        row["k"] = oo.K_Oo
    elif isinstance(oo, HertzOocyte):
        row["k"] = oo.k_H
    elif isinstance(oo, ViscoelasticOocyte):
        row["k"], row["k1"], row["tau"] = oo.k_inf, oo.k_1, oo.tau
    row["latency"], row["quantum"], row["noise_rms"] = LATENCY, PIXEL, noise
    row["x_c"], row["x0"], row["seed"] = device.x_u, x0, seed
    return row


def envelope_trials(device, grid: Grid = Grid()) -> tuple[list, np.ndarray, np.ndarray]:
    """The cells of ``grid`` on ``device``: (rows, trials, samples).

    ``rows``: one dict per cell (``kind``, ``duration`` [s], ``phase``, ``fault_start`` [s],
    ``model``, ``K_Oo``, ``noise_rms``, ``offset``); ``trials``: their TRIAL_DTYPE rows;
    ``samples``: how long each runs (the test, or up to :data:`SETTLE` after the fault's end).
    """
    Ts = device.Ts
    _, x_ref = load_unload_reference(device.x_u, Ts, **_TEST)
    starts = phase_starts(**_TEST)
    settle = int(round(SETTLE / Ts))
    rows, trials, samples = [], [], []
    for kind in grid.kinds:
        for duration in grid.durations:
            length = max(1, int(round(duration / Ts)))
            for phase in grid.phases:
                k0 = int(round(starts[phase] / Ts))
                n = max(x_ref.size, k0 + length + settle)
                for model in grid.models:
                    for K in grid.stiffnesses:
                        for noise in grid.noises:
                            for offset in grid.offsets:
                                row = _plant(device, model, float(K), float(noise), x_ref[0],
                                             grid.seed)
                                row["fault_kind"] = FAULT_KINDS.index(kind)
                                row["fault_start"], row["fault_length"] = k0, length
                                row["fault_offset"] = offset
                                row["reinit_after_latch"] = int(grid.reinit)
                                trials.append(row)
                                samples.append(n)
                                rows.append({"kind": kind, "duration": float(duration),
                                             "phase": phase, "fault_start": k0 * Ts,
                                             "model": model, "K_Oo": float(K),
                                             "noise_rms": float(noise),
                                             "offset": float(offset)})
    table = np.concatenate(trials) if trials else np.zeros(0, TRIAL_DTYPE)
    return rows, table, np.array(samples, dtype=np.int64)


def false_alarm_references(device, duration: float = 60.0) -> dict:
    """The false-alarm matrix's references [m], by name: ``hold-60s``, the load/unload test's
    approach and loading ramp, ``duration`` at 10 µm depth, the unloading ramp and last hold;
    ``sine-0.1Hz``, the approach, a ramp to the surface, ``duration`` of indentation
    ``5 µm (1 - cos(2 pi 0.1 Hz t))`` (0 to 10 µm), a ramp back out and the last hold."""
    Ts, x_c = device.Ts, device.x_u
    a, d, hold = _TEST["approach"], _TEST["depth"], _TEST["hold"]
    speed = d / _TEST["ramp_time"]
    lo, hi = x_c - a, x_c + d
    t_ramp = (hi - lo) / speed
    knots_t = np.cumsum([0.0, hold, t_ramp, duration, t_ramp, hold])
    knots_x = np.array([lo, lo, hi, hi, lo, lo])
    n = int(round(knots_t[-1] / Ts)) + 1
    held = np.interp(np.arange(n) * Ts, knots_t, knots_x)
    t_in = a / speed
    n_lead = int(round((hold + t_in) / Ts))
    lead = np.interp(np.arange(n_lead) * Ts, [0.0, hold, hold + t_in], [lo, lo, x_c])
    t = np.arange(int(round(duration / Ts))) * Ts
    sine = x_c + 0.5 * d * (1.0 - el.cos(2.0 * el.PI * 0.1 * t))
    tail_t = np.arange(int(round((t_in + hold) / Ts)) + 1) * Ts
    start = sine[-1] if sine.size else x_c
    tail = np.interp(tail_t, [0.0, (start - lo) / speed, (start - lo) / speed + hold],
                     [start, lo, lo])
    return {"hold-60s": held, "sine-0.1Hz": np.concatenate([lead, sine, tail])}


def _figures(rows: list, results: np.ndarray, device) -> None:
    """Each row gains its cell's figures (SI), from the C's."""
    Ts = device.Ts
    for row, r in zip(rows, results):
        k0 = int(round(row.get("fault_start", 0.0) / Ts))
        row.update({
            "past_reference": float(r["past_reference"]),
            "peak_force": float(r["peak_force"]) + 0.0,  # + 0.0: no -0 N out of contact
            "force_ratio": float(r["peak_force"]) / device.F_max + 0.0,
            "detection": float(r["detection"] * Ts) if r["detection"] >= 0 else None,
            "latched": bool(r["latched"] >= 0),
            "latched_after": float((r["latched"] - k0) * Ts) if r["latched"] >= 0 else None,
            "reinit": bool(r["reinit"] >= 0),
            "forward_after_latch": float(r["forward_after_latch"]),
            "false_alarms": int(r["false_alarms"]),
            "limited_switches": int(r["limited_switches"]),
            "accessors_finite": bool(r["accessors_finite"]),
            "max_error": float(r["max_error"]), "rms_error": float(r["rms_error"]),
            "peak_current": float(r["peak_current"]),
            "status_or": int(r["status_or"]),
            "bit_samples": {name: int(c) for name, c in zip(STATUS_BITS, r["bit_samples"])
                            if name != "BIT7"},
        })


def _run_groups(folder, trials: np.ndarray, references: list, group: np.ndarray, Ts: float,
                jobs, progress, done: int, total: int) -> np.ndarray:
    """Trials ``group == g`` on ``references[g]``, each group by run_parallel (envelope runs)."""
    out = np.zeros(trials.size, RESULT_DTYPE)
    for g, x_ref in enumerate(references):
        idx = np.flatnonzero(group == g)
        if not idx.size:
            continue

        def tick(n, _total, base=done):
            if progress is not None:
                progress(base + n, total)
        out[idx] = run_parallel(folder, trials[idx], x_ref, Ts, jobs=jobs, chunk=16,
                                progress=tick, substeps=SWEEP_SUBSTEPS, envelope=True)
        done += idx.size
    return out


def false_alarm_matrix(folder, device, models=OOCYTE_MODELS, stiffnesses=STIFFNESSES,
                       noises=NOISES, duration: float = 60.0, seed: int = 0, jobs=None,
                       progress=None, _done: int = 0, _total: int | None = None) -> list:
    """No fault, every reference of :func:`false_alarm_references` x oocyte x noise: one dict
    per run (``reference``, ``model``, ``K_Oo``, ``noise_rms``, ``seconds`` of the reference,
    then the figures of :func:`envelope_matrix`'s cells: ``false_alarms`` is every sample's
    OR, ``bit_samples`` the samples with each status bit)."""
    refs = false_alarm_references(device, duration)
    rows, trials, group = [], [], []
    for g, (name, x_ref) in enumerate(refs.items()):
        for model in models:
            for K in stiffnesses:
                for noise in noises:
                    trials.append(_plant(device, model, float(K), float(noise), x_ref[0], seed))
                    group.append(g)
                    rows.append({"reference": name, "model": model, "K_Oo": float(K),
                                 "noise_rms": float(noise), "seconds": x_ref.size * device.Ts})
    table = np.concatenate(trials) if trials else np.zeros(0, TRIAL_DTYPE)
    total = _total if _total is not None else len(rows)
    res = _run_groups(folder, table, list(refs.values()), np.array(group), device.Ts, jobs,
                      progress, _done, total)
    _figures(rows, res, device)
    return rows


def _worst(rows: list, key: str):
    """The row with the largest ``key`` (a NaN, a run gone wrong, counts as the largest)."""
    return max(rows, key=lambda r: (np.isnan(r[key]), r[key]))


def _cell(row: dict) -> dict:
    return {"model": row["model"], "K_Oo": row["K_Oo"], "noise_rms": row["noise_rms"],
            "offset": row["offset"], "name": cell_name(row)}


def worst_cells(rows: list) -> list:
    """Per (kind, duration, phase), in the matrix's order, the worst cell of each figure over the
    oocytes, noises and offsets: ``past_reference`` (largest), ``peak_force`` and
    ``force_ratio`` (largest), ``forward_after_latch`` (largest), each with its cell
    (``*_cell``: ``model``, ``K_Oo``, ``noise_rms``, ``offset``, ``name``); ``detection`` the
    slowest of the cells that flagged the fault within its window, by its end + GRACE_TIME
    (None: none did), with ``detected`` of ``cells``; ``latched`` the cells whose fault
    latched; ``false_alarms`` the OR of the cells' and ``false_alarm_cells`` those with an alarm
    bit among them; ``limited_switches`` the largest; ``accessors_finite`` all of them."""
    groups: dict = {}
    for row in rows:
        groups.setdefault((row["kind"], row["duration"], row["phase"]), []).append(row)
    out = []
    for (kind, duration, phase), cells in groups.items():
        past = _worst(cells, "past_reference")
        force = _worst(cells, "peak_force")
        forward = _worst(cells, "forward_after_latch")
        # Flagged within the fault's window (a flag later is a false alarm, counted there).
        detected = [r for r in cells if r["detection"] is not None
                    and r["detection"] <= r["duration"] + GRACE_TIME + 1e-9]
        slowest = max(detected, key=lambda r: r["detection"]) if detected else None
        alarms = 0
        for r in cells:
            alarms |= r["false_alarms"]
        out.append({
            "kind": kind, "duration": duration, "phase": phase, "cells": len(cells),
            "fault_start": cells[0]["fault_start"],
            "past_reference": past["past_reference"], "past_reference_cell": _cell(past),
            "peak_force": force["peak_force"], "force_ratio": force["force_ratio"],
            "peak_force_cell": _cell(force),
            "detection": None if slowest is None else slowest["detection"],
            "detection_cell": None if slowest is None else _cell(slowest),
            "detected": len(detected),
            "latched": sum(r["latched"] for r in cells),
            "forward_after_latch": forward["forward_after_latch"],
            "forward_after_latch_cell": _cell(forward),
            "false_alarms": alarms,
            "false_alarm_cells": sum(bool(r["false_alarms"] & ALARM_BITS) for r in cells),
            "limited_switches": max(r["limited_switches"] for r in cells),
            "accessors_finite": all(r["accessors_finite"] for r in cells),
        })
    return out


@dataclasses.dataclass
class EnvelopeResult:
    """An envelope matrix's outcome (SI units).

    ``rows``: every cell with its figures (:func:`envelope_matrix`); ``worst``: per fault kind x
    duration x phase the worst cells (:func:`worst_cells`); ``false_alarms``: the false-alarm
    matrix's runs (:func:`false_alarm_matrix`; empty when not run); ``F_max`` the device's force
    limit [N]; ``seconds`` the wall time of the runs.
    """

    grid: Grid
    rows: list
    worst: list
    false_alarms: list
    F_max: float
    seconds: float

    def worst_of(self, kind: str, duration: float, phase: str) -> dict:
        """The entry of :attr:`worst` of one fault kind, duration [s] and phase."""
        for w in self.worst:
            if w["kind"] == kind and w["phase"] == phase and abs(w["duration"] - duration) < 1e-9:
                return w
        raise KeyError((kind, duration, phase))

    def columns(self) -> dict:
        """:attr:`rows` as columns (name -> list), ``bit_samples`` as one column per bit."""
        if not self.rows:
            return {}
        out: dict = {}
        for key in self.rows[0]:
            if key == "bit_samples":
                for name in self.rows[0][key]:
                    out[f"samples_{name}"] = [r[key][name] for r in self.rows]
            else:
                out[key] = [r[key] for r in self.rows]
        return out

    def to_json(self) -> dict:
        return {"grid": self.grid.to_json(), "F_max": self.F_max, "seconds": self.seconds,
                "worst": self.worst, "cells": self.columns(),
                "false_alarms": self.false_alarms}


def envelope_matrix(folder, device, grid: Grid = Grid(), false_alarms: bool = True,
                    false_alarm_duration: float = 60.0, jobs: int | None = None,
                    progress=None) -> EnvelopeResult:
    """Run the envelope matrix of ``grid`` with the firmware of ``folder`` on ``device``'s plant
    (and, with ``false_alarms``, the false-alarm matrix over the grid's oocytes and noises).

    ``progress(done, total)`` is called as runs complete (``total``: both matrices' runs).
    Returns an :class:`EnvelopeResult`; each row holds its cell and ``past_reference`` [m],
    ``peak_force`` [N], ``force_ratio`` (of ``F_max``), ``detection`` [s from the fault's start
    to the first FROZEN or FAULT bit; None: none], ``latched``, ``latched_after`` [s from the
    fault's start], ``reinit`` (the host re-initialised), ``forward_after_latch`` [m],
    ``false_alarms`` (status bits outside [fault start, fault end + GRACE_TIME]),
    ``limited_switches``, ``accessors_finite``, ``max_error``, ``rms_error`` [m],
    ``peak_current`` [A], ``status_or`` and ``bit_samples`` (samples with each status bit).
    """
    t0 = time.perf_counter()
    rows, trials, samples = envelope_trials(device, grid)
    _, x_ref = load_unload_reference(device.x_u, device.Ts, **_TEST)
    lengths = sorted(set(samples.tolist()))
    n_max = max(lengths) if lengths else x_ref.size
    longest = np.r_[x_ref, np.full(n_max - x_ref.size, x_ref[-1])]
    group = np.searchsorted(lengths, samples)
    n_false = (len(FALSE_ALARM_REFERENCES) * len(grid.models) * len(grid.stiffnesses)
               * len(grid.noises)) if false_alarms else 0
    total = len(rows) + n_false
    res = _run_groups(folder, trials, [longest[:n] for n in lengths], group, device.Ts, jobs,
                      progress, 0, total)
    _figures(rows, res, device)
    fa = []
    if false_alarms:
        fa = false_alarm_matrix(folder, device, grid.models, grid.stiffnesses, grid.noises,
                                false_alarm_duration, grid.seed, jobs, progress, len(rows),
                                total)
    return EnvelopeResult(grid, rows, worst_cells(rows), fa, float(device.F_max),
                          time.perf_counter() - t0)


def _bits(mask: int) -> str:
    return "|".join(name for b, name in enumerate(STATUS_BITS) if mask >> b & 1) or "none"


def envelope_check(folder, device, bounds: Bounds = Bounds(), grid: Grid = Grid(),
                   jobs: int | None = None, progress=None) -> tuple[bool, list, dict]:
    """Judge the firmware of ``folder`` on the envelope matrix (and its false-alarm matrix).

    Returns ``(passed, lines, data)``: whether every cell keeps :class:`Bounds` (past the
    reference, the peak force over ``F_max``, the motion towards the oocyte after a latch, no
    alarm bit outside the fault's window, every accessor finite; the false-alarm runs: no alarm
    bit at all, accessors finite); one line per bound with its worst cell; and ``data``, the
    result's JSON (:meth:`EnvelopeResult.to_json`, the heat maps' figures) with ``passed``.
    """
    res = envelope_matrix(folder, device, grid, jobs=jobs, progress=progress)
    return judge_envelope(res, bounds)


#: The lines of :func:`judge_envelope` that are safety bounds (the others are availability).
SAFETY_LINES = ("past the reference", "peak force", "after a latch", "finite")


def judge_envelope(res: EnvelopeResult, bounds: Bounds = Bounds()) -> tuple[bool, list, dict]:
    """:func:`envelope_check`'s verdict on a result of :func:`envelope_matrix`."""
    grid = res.grid
    rows = res.rows
    lines, passed = [], True

    def judge(name: str, ok: bool, text: str) -> None:
        nonlocal passed
        passed &= ok
        lines.append(f"{'ok  ' if ok else 'FAIL'} {name}: {text}")

    def where(r: dict) -> str:
        return (f"{r['kind']} {r['duration'] * 1e3:g} ms, {r['phase']}, {cell_name(r)}")

    if rows:
        r = _worst(rows, "past_reference")
        judge("past the reference", r["past_reference"] <= bounds.past_reference,
              f"worst {r['past_reference'] * 1e6:.3f} µm (bound "
              f"{bounds.past_reference * 1e6:g} µm), {where(r)}")
        r = _worst(rows, "force_ratio")
        judge("peak force", r["force_ratio"] <= bounds.force_ratio,
              f"worst {r['peak_force'] * 1e9:.1f} nN = {r['force_ratio']:.3f} F_max (bound "
              f"{bounds.force_ratio:g} F_max), {where(r)}")
        r = _worst(rows, "forward_after_latch")
        latched = sum(x["latched"] for x in rows)
        judge("after a latch", r["forward_after_latch"] <= bounds.forward_after_latch,
              f"{latched} of {len(rows)} cells latched; worst motion towards the oocyte "
              f"{r['forward_after_latch'] * 1e6:.3f} µm (bound "
              f"{bounds.forward_after_latch * 1e6:g} µm), {where(r)}")
        # A latch the host does not clear (grid.reinit False) holds its bits to the run's end
        # by design: those cells are not judged here.
        judged = [x for x in rows if not x["latched"] or grid.reinit]
        bad = [x for x in judged if x["false_alarms"] & ALARM_BITS]
        judge("false alarms around the faults", not bad,
              f"{len(bad)} of {len(judged)} cells (those whose latch the host clears or that "
              f"did not latch) with alarm bits outside [fault start, fault end + "
              f"{GRACE_TIME:g} s]" + (f", first: {_bits(bad[0]['false_alarms'])} in "
                                      f"{where(bad[0])}" if bad else ""))
    fa_bad = [x for x in res.false_alarms if x["false_alarms"] & ALARM_BITS]
    if res.false_alarms:
        judge("false alarms without a fault", not fa_bad,
              f"{len(fa_bad)} of {len(res.false_alarms)} runs of "
              f"{', '.join(FALSE_ALARM_REFERENCES)} with alarm bits"
              + (f", first: {_bits(fa_bad[0]['false_alarms'])} in {fa_bad[0]['reference']}, "
                 f"{cell_name({**fa_bad[0], 'offset': 0.0})}" if fa_bad else ""))
    every = rows + res.false_alarms
    infinite = [x for x in every if not x["accessors_finite"]]
    judge("finite", not infinite, f"{len(infinite)} of {len(every)} runs with a non-finite "
                                  f"current or estimate")
    data = {**res.to_json(), "passed": passed,
            "bounds": dataclasses.asdict(bounds)}
    return passed, lines, data
