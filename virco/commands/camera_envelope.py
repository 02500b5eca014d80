"""``virco simulate --scenario camera-envelope``: the camera-fault envelope of a firmware.

The matrix of :mod:`virco.harness.experiments.envelope` (fault kinds x durations x phases of the
load/unload test x oocyte models x stiffnesses x camera noises, each cell one closed loop in C)
and its false-alarm matrix, on the firmware's own device (or the plant of --device/--set, a
plant-mismatch study). Prints one line per fault kind x duration x phase: the worst true position
past the reference, the worst peak force over ``F_max``, the slowest detection (FROZEN or FAULT)
and whether the fault latched, over the oocytes and noises, with the cell of the worst
past-reference; then the false alarms without a fault. --json writes every cell
(docs/results.md), --plot the heat maps, --csv the cells. --model and --stiffness narrow the
oocytes, --seed is the camera noise's; the matrix has its own camera (0.05 µm pixels, one frame
of latency, 0-50 nm RMS), so --noise and --latency do not apply. Exits 0: the table is the result
(harness/experiments/envelope.py's envelope_check judges it).
"""

from __future__ import annotations

import argparse
import csv
import os
import tempfile

__all__ = ["SCENARIO", "run_envelope"]

#: The scenario's name on the command line.
SCENARIO = "camera-envelope"


def _refuse(args: argparse.Namespace) -> None:
    if args.controller == "both":
        raise ValueError(f"--scenario {SCENARIO} runs one controller: not --controller both")
    for option, value in (("--start-depth", args.start_depth), ("--hold", args.hold)):
        if value is not None:
            raise ValueError(f"{option} does not apply to --scenario {SCENARIO} (its runs are "
                             f"the load/unload test with the camera failing)")


def _status(mask: int) -> str:
    from ..harness.runners.batch import STATUS_BITS

    return "|".join(n for b, n in enumerate(STATUS_BITS) if mask >> b & 1) or "none"


def _line(w: dict) -> str:
    det = w["detection"]
    if det is None:
        detected = "-"
    else:
        detected = f"{det * 1e3:.0f}"
        if w["detected"] < w["cells"]:
            detected += f" ({w['detected']}/{w['cells']})"
    latched = f"{w['latched']}/{w['cells']}" if w["latched"] else "no"
    return (f"{w['kind']:<8} {w['duration'] * 1e3:>6g} ms  {w['phase']:<15}"
            f"{w['past_reference'] * 1e6:>12.3f} {w['force_ratio']:>9.3f} {detected:>14}"
            f" {latched:>8}  {w['past_reference_cell']['name']}")


def _false_alarm_lines(rows: list) -> list:
    from ..harness.experiments.envelope import ALARM_BITS, cell_name

    out = []
    for ref in dict.fromkeys(r["reference"] for r in rows):
        runs = [r for r in rows if r["reference"] == ref]
        bad = [r for r in runs if r["false_alarms"] & ALARM_BITS]
        mask = 0
        for r in runs:
            mask |= r["false_alarms"]
        text = f"  {ref} ({runs[0]['seconds']:.1f} s): {len(bad)} of {len(runs)} runs flagged"
        if bad:
            worst = max(bad, key=lambda r: r["bit_samples"]["MEAS_REJECTED"])
            text += (f" ({_status(mask)}); most: {cell_name({**worst, 'offset': 0.0})}, "
                     f"{worst['bit_samples']['FROZEN']} samples FROZEN, "
                     f"{worst['bit_samples']['MEAS_REJECTED']} not used")
        elif mask:
            text += f" (only {_status(mask)})"
        out.append(text)
    return out


def _write_csv(path: str, rows: list) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        keys = [k for k in rows[0] if k != "bit_samples"]
        bits = list(rows[0]["bit_samples"])
        out.writerow(keys + [f"samples_{b}" for b in bits])
        for r in rows:
            out.writerow([("" if r[k] is None else r[k]) for k in keys]
                         + [r["bit_samples"][b] for b in bits])


def run_envelope(args: argparse.Namespace, outputs: dict, what, loaded, make_firmware) -> int:
    """The scenario on the firmware of --firmware (``loaded``), or on one generated for the
    options by ``make_firmware(args, device, workdir, controller, None)``; ``what`` is
    :func:`virco.commands.simulate.setup`'s."""
    _refuse(args)
    from ..harness.experiments import envelope
    from ..progress import bar, emit
    from .output_options import write_claimed

    device = what.device
    grid = envelope.Grid(models=tuple(args.model or envelope.Grid.models),
                         stiffnesses=tuple(args.stiffness or envelope.Grid.stiffnesses),
                         seed=args.seed)
    n_false = (len(envelope.FALSE_ALARM_REFERENCES) * len(grid.models) * len(grid.stiffnesses)
               * len(grid.noises))
    with tempfile.TemporaryDirectory(prefix="virco-simulate-") as workdir:
        fw = loaded if loaded is not None else make_firmware(args, device, workdir,
                                                             args.controller, None)
        label = {"virco": "VIRCO", "pid": "PID"}.get(fw.design.get("controller", "virco"),
                                                     fw.design.get("controller", "virco"))
        name = fw.folder.name if args.firmware else "generated"
        with bar(grid.size + n_false, f"simulate {SCENARIO}", leave=True) as progress:
            def tick(done, _total):
                progress.update(done - progress.n)
            res = envelope.envelope_matrix(fw.folder, device, grid, progress=tick)
    emit(f"{SCENARIO} on {name} firmware ({fw.real}, {label}), device {device.name}: "
         f"{grid.size} cells ({', '.join(grid.kinds)} x {len(grid.durations)} durations x "
         f"{len(grid.phases)} phases x {', '.join(grid.models)} x "
         f"{', '.join(f'{k:g}' for k in grid.stiffnesses)} N/m x "
         f"{', '.join(f'{n * 1e9:g}' for n in grid.noises)} nm RMS); camera "
         f"{envelope.PIXEL * 1e6:g} µm pixels, {envelope.LATENCY} frame of latency; "
         f"F_max = {device.F_max * 1e9:g} nN")
    emit(f"worst over the oocytes and noises of each fault kind x duration x phase, from the "
         f"fault's start to the run's end ({envelope.SETTLE:g} s after the fault at least):")
    emit(f"{'kind':<8} {'duration':>9}  {'phase':<15}{'past ref [µm]':>12} {'F/F_max':>9} "
         f"{'detected [ms]':>14} {'latched':>8}  worst past-reference cell")
    for w in res.worst:
        emit(_line(w))
    emit(f"false alarms without a fault ({n_false} runs; alarm bits: FROZEN, FAULT, "
         f"MEAS_REJECTED, REF_REJECTED, RESEEDED):")
    for text in _false_alarm_lines(res.false_alarms):
        emit(text)
    emit(f"{grid.size + n_false} runs in {res.seconds:.1f} s on {os.cpu_count()} cores")
    if args.csv:
        write_claimed(outputs["--csv"], lambda path: _write_csv(path, res.rows))
    if args.plot:
        from ..harness.experiments.plots import plot_camera_envelope
        write_claimed(outputs["--plot"],
                      lambda path: plot_camera_envelope(res, device, path))
    if args.json:
        from ..results import document, json_text
        outputs["--json"].write(json_text(document(
            "simulate", scenario=SCENARIO, controllers=[label],
            device={"name": device.name, **device.sections()},
            setup=what.to_json(args.firmware),
            camera={"pixel": envelope.PIXEL, "latency": envelope.LATENCY,
                    "noise_rms": list(grid.noises), "seed": grid.seed},
            envelope=res.to_json())))
    return 0
