"""Monte Carlo certification: N load/unload trials of the generated firmware on a varied plant.

Each trial runs the paper's 10 µm load/unload test (as `virco simulate`) on an indenter and an
oocyte drawn at random, in C with every core (the module virco.harness.runners.batch):

  oocyte model     elastic, Hertz or viscoelastic (standard linear solid), equally likely
  stiffness        0.006-0.05 N/m (the paper's range): K_Oo; Hertz: F/d at 10 µm;
                   viscoelastic: instantaneous k_inf + k_1, split evenly
  relaxation time  0.1-1 s (viscoelastic)
  camera noise     0-0.1 µm RMS (up to a fifth of the 0.5 µm pixel), Gaussian, white
  camera latency   0 to the certificate's latency_max frames
  m, K_v, K_m, K_e each within the certificate's box, device value x (1 +- uncertainty)

all uniform. The firmware is generated for the nominal device. Trial k of seed S depends on
(S, k) alone, so the results are the same whatever --jobs is, and `--trial k` replays one trial.
Prints the distribution of RMS and maximum tracking error, the worst trial with the command that
replays it, and steps per second; a progress bar goes to stderr. Exits 1 if any trial lost the
indenter (a tracking error beyond 20 µm). --json FILE writes the distribution, the worst trial
and every trial's draws and figures as columns (SI units; keys in docs/results.md).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from ..codegen.config import CoreConfig, FirmwareConfig
from ..codegen.generate import generate
from ..codegen.numbers import REAL_TYPES
from ..harness.experiments import monte_carlo
from ..harness.runners import batch
from ..harness.experiments.scenarios import LOST_DISTANCE
from ..progress import bar
from .device_options import add_device_arguments, device_from_args, override_words
from .output_options import add_force_argument

PERCENTILES = (0, 50, 95, 99, 100)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_device_arguments(parser)
    parser.add_argument("--runs", type=int, default=1000, metavar="N",
                        help="number of trials (default 1000)")
    parser.add_argument("--jobs", type=int, default=None, metavar="J",
                        help="worker processes (default: one per core)")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="seed (default 0)")
    parser.add_argument("--trial", type=int, default=None, metavar="K",
                        help="replay trial K of the seed alone and print it")
    parser.add_argument("--real", choices=REAL_TYPES, default="double",
                        help="real type of the generated firmware (default double)")
    parser.add_argument("--json", metavar="FILE",
                        help="write the results as JSON (SI units; keys in docs/results.md)")
    add_force_argument(parser)


def describe(row, device) -> str:
    """One trial's draws, in words."""
    model = batch.MODELS[int(row["model"])]
    if model == "elastic":
        stiffness = row["k"]
    elif model == "hertz":
        stiffness = row["k"] * np.sqrt(10e-6)
    else:
        stiffness = row["k"] + row["k1"]
    parts = [f"{model}, stiffness {stiffness:.4g} N/m"]
    if model == "viscoelastic":
        parts.append(f"tau {row['tau']:.3g} s")
    parts.append(f"camera noise {row['noise_rms'] * 1e6:.3g} µm RMS, latency {row['latency']}")
    parts.append(", ".join(f"{k} x{row[k] / getattr(device, k):.3f}"
                           for k in ("m", "K_v", "K_m", "K_e")))
    return "; ".join(parts)


def lost(results: np.ndarray) -> np.ndarray:
    return (results["max_error"] > LOST_DISTANCE) | (results["finite"] == 0)


def _table(results: np.ndarray, models: np.ndarray) -> list[str]:
    head = "".join(f"{'p' + str(p) if 0 < p < 100 else ('min' if p == 0 else 'max'):>9}"
                   for p in PERCENTILES)
    lines = [f"  {'[µm]':<32}{head}"]
    groups = [("all", np.ones(models.size, bool))] + [
        (name, models == k) for k, name in enumerate(batch.MODELS)]
    for name, sel in groups:
        if not sel.any():
            continue
        for key in ("rms_error", "max_error"):
            q = np.percentile(results[key][sel], PERCENTILES) * 1e6
            label = f"{key.replace('_error', '')} error, {name} ({sel.sum()})"
            lines.append(f"  {label:<32}" + "".join(f"{v:>9.4f}" for v in q))
    return lines


#: Limits of the options (beyond them a sweep does not fit in memory or a seed in numpy).
MAX_RUNS = 1_000_000
MAX_JOBS = 1024
MAX_SEED = 2**63 - 1


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.runs <= MAX_RUNS:
        raise ValueError(f"--runs {args.runs!r}: must be a whole number in [1, {MAX_RUNS}]")
    if args.jobs is not None and not 1 <= args.jobs <= MAX_JOBS:
        raise ValueError(f"--jobs {args.jobs!r}: must be a whole number in [1, {MAX_JOBS}]")
    if args.trial is not None and not 0 <= args.trial <= MAX_SEED:
        raise ValueError(f"--trial {args.trial!r}: must be a whole number in [0, 2**63 - 1]")
    if not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed {args.seed!r}: must be a whole number in [0, 2**63 - 1]")
    device = device_from_args(args)
    if args.json:  # checked before the sweep; written by the claim-checking writer after it
        from ..results import check_json_path
        check_json_path(args.json, force=args.force)
    x_ref = monte_carlo.reference(device)
    with tempfile.TemporaryDirectory(prefix="virco-sweep-") as work:
        folder = f"{work}/firmware"
        generate(device, folder, FirmwareConfig(CoreConfig(real=args.real)))
        if args.trial is not None:
            row = monte_carlo.draw_trials(device, 1, args.seed, first=args.trial)
            f = batch.run_trials(folder, row, x_ref, device.Ts)[0]
            print(f"trial {args.trial} of seed {args.seed}: {describe(row[0], device)}")
            print(f"  RMS error {f['rms_error'] * 1e6:.4f} µm, max error "
                  f"{f['max_error'] * 1e6:.4f} µm, peak current {f['peak_current']:.4f} A, "
                  f"saturated {f['saturated']}, rejected {f['rejected']} samples"
                  f"{', LOST' if lost(np.array([f]))[0] else ''}")
            if args.json:
                _write_json(args.json, _document(args, device, row, np.array([f]),
                                                 first=args.trial), force=args.force)
            return 1 if lost(np.array([f]))[0] else 0
        trials = monte_carlo.draw_trials(device, args.runs, args.seed)
        jobs = args.jobs or os.cpu_count() or 1
        start = time.perf_counter()
        with bar(args.runs, "sweep", unit="trial", leave=True) as progress:
            results = batch.run_parallel(folder, trials, x_ref, device.Ts, jobs=jobs,
                                         progress=lambda d, t: progress.update(d - progress.n))
        seconds = time.perf_counter() - start
    steps = args.runs * x_ref.size
    u = device.uncertainty
    print(f"sweep: {args.runs} load/unload trials, seed {args.seed}, device {device.name}, "
          f"{args.real} firmware")
    print(f"  stiffness 0.006-0.05 N/m, {'/'.join(batch.MODELS)}, camera noise 0-0.1 µm RMS, "
          f"latency 0-{int(device.latency_max)} frames, m, K_v, K_m, K_e x(1 +- {u:g})")
    for line in _table(results, trials["model"]):
        print(line)
    bad = lost(results)
    print(f"  lost: {int(bad.sum())} of {args.runs}; saturated in "
          f"{int(np.count_nonzero(results['saturated']))} trials")
    worst = int(np.argmax(np.where(np.isfinite(results["max_error"]),
                                   results["max_error"], np.inf)))
    replay = " ".join(["virco", "sweep", *override_words(args), "--seed", str(args.seed),
                       "--trial", str(worst)] + (["--real", args.real] if args.real != "double"
                                                 else []))
    print(f"  worst trial {worst}: max error {results['max_error'][worst] * 1e6:.4f} µm, RMS "
          f"{results['rms_error'][worst] * 1e6:.4f} µm ({describe(trials[worst], device)})")
    print(f"  replay it: {replay}")
    print(f"  {steps / 1e6:.2f} M closed-loop steps in {seconds:.2f} s: "
          f"{steps / seconds / 1e6:.2f} M steps/s ({jobs} jobs)")
    if args.json:
        _write_json(args.json, _document(args, device, trials, results, worst=worst,
                                         replay=replay), force=args.force)
    return 1 if bad.any() else 0


def _columns(table: np.ndarray) -> dict:
    return {name: table[name].tolist() for name in table.dtype.names or ()}


def _document(args, device, trials, results, first: int = 0, worst=None, replay=None) -> dict:
    """The --json document: the setting, the distribution by model, lost trials, the worst
    trial, and every trial's draws (``trials``) and figures (``results``) as columns."""
    from ..results import document

    models = trials["model"]
    groups = [("all", np.ones(models.size, bool))] + [(name, models == k)
                                                      for k, name in enumerate(batch.MODELS)]
    dist = {name: {key: dict(zip((f"p{p}" for p in PERCENTILES),
                                 np.percentile(results[key][sel], PERCENTILES).tolist()))
                   for key in ("rms_error", "max_error")} | {"trials": int(sel.sum())}
            for name, sel in groups if sel.any()}
    bad = lost(results)
    out = {"device": {"name": device.name, **device.sections()}, "real": args.real,
           "seed": args.seed, "runs": int(trials.size), "first_trial": first,
           "models": list(batch.MODELS), "lost_distance": LOST_DISTANCE,
           "distribution": dist, "lost": int(bad.sum()),
           "lost_trials": (np.flatnonzero(bad) + first).tolist(),
           "saturated_trials": int(np.count_nonzero(results["saturated"])),
           "trials": _columns(trials), "results": _columns(results)}
    if worst is not None:
        out["worst"] = {"trial": worst + first, "max_error": results["max_error"][worst],
                        "rms_error": results["rms_error"][worst], "replay": replay,
                        "draws": describe(trials[worst], device)}
    return document("sweep", **out)


def _write_json(path, doc: dict, force: bool = False) -> None:
    """The one place where sweep writes its --json file."""
    from ..results import write_json
    write_json(path, doc, force=force)
