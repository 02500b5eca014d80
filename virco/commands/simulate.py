"""Run the paper's experiments on the generated firmware and print their figures.

The firmware is generated for the device (or taken from --firmware DIR), built with the system
C compiler and loaded with ctypes, and run against the simulated indenter. --firmware DIR
simulates that firmware's own device (plant and tuning, from DIR/design.json); --device FILE or
--set on a plant key (m, K_v, K_m, K_e, x_u) beside it makes a plant-mismatch study: the firmware
as generated, on the plant of FILE, and the output says so. Scenarios:

  load-unload        Fig. 5 (default): 2 µm before an oocyte, loaded 10 µm over 2 s, unloaded
                     back out of contact; one row per stiffness
  free-response      Fig. 2: the controller holds the free indenter, is switched off, and the
                     unstable free response runs away; its divergence rate is fitted
  force-indentation  Fig. 6: force estimate against indentation, loading and unloading, with
                     linear and Hertz stiffness fits
  contact-loss       the oocyte is withdrawn mid-test and brought back
  stiffness-sweep    load-unload over a grid of stiffnesses and the three oocyte models
  camera-faults      not the paper's: load-unload with the camera dropping out and freezing;
                     the firmware coasts, re-acquires or enters its safe state
  camera-envelope    not the paper's: the camera-fault envelope, a matrix of freezes and
                     dropouts (1 ms to 3 s) in every phase of load-unload, every oocyte model,
                     stiffness and camera noise, and 60 s runs without a fault for false alarms
                     (the module virco.commands.camera_envelope)

force-indentation and stiffness-sweep report both force estimates against the plant's true
force: the GeLESO's (F RMS) and the ES-LKF's (the extended-state Kalman filter of the force),
the latter raw, unaveraged.

--controller pid runs the Section III PID baseline (a simulation-only, uncertified law);
--controller both runs VIRCO and the PID and plots them together. --json FILE writes the
figures (SI units; keys in docs/results.md). Exits 1 if the indenter is lost in any run.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import json
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from ..codegen.config import CoreConfig, FirmwareConfig
from ..codegen.generate import device_of, generate
from ..codegen.numbers import REAL_TYPES
from ..design.device import Device
from ..harness.world.camera import Camera
from ..harness.runners.firmware import BuildError, Firmware
from ..harness.experiments.scenarios import OOCYTE_MODELS, SCENARIOS, load_unload_test
from ..progress import bar, emit
from .device_options import _parse_override, add_device_arguments, device_file, device_from_args
from .camera_envelope import SCENARIO as ENVELOPE
from .output_options import add_force_argument, claim_outputs, write_claimed

#: Stiffnesses of the load-unload table when --stiffness is not given [N/m].
DEFAULT_STIFFNESSES = (0.006, 0.02, 0.05)
#: Stiffnesses of the stiffness sweep when --stiffness is not given [N/m].
SWEEP_STIFFNESSES = (0.006, 0.01, 0.02, 0.035, 0.05)
#: The stiffness of every other scenario when --stiffness is not given [N/m].
SINGLE_STIFFNESS = 0.02
#: Each hold's duration when --hold is not given [s]: the paper's tests, and free-response's
#: hold of the free indenter before the controller is switched off.
DEFAULT_HOLD = 0.3
FREE_RESPONSE_HOLD = 0.5


def _listed(values) -> str:
    return ", ".join(f"{v:g}" for v in values)
CONTROLLERS = ("virco", "pid", "both")
_NAMES = {"virco": "VIRCO", "pid": "PID"}


def _float_list(text: str) -> list[float]:
    """``0.006,0.02`` -> [0.006, 0.02]; argparse names the option beside the message."""
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers [N/m], "
                                         f"comma-separated") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_device_arguments(parser)
    parser.add_argument("--scenario", choices=(*SCENARIOS, ENVELOPE), default="load-unload",
                        help="experiment to run (default: load-unload)")
    parser.add_argument("--controller", choices=CONTROLLERS, default="virco",
                        help="control law: virco (default), pid (the Section III baseline) or "
                             "both")
    parser.add_argument("--firmware", metavar="DIR",
                        help="an already generated folder to run (default: generate one for "
                             "the device into a temporary folder); its design.json says which "
                             "law it is")
    parser.add_argument("--real", choices=REAL_TYPES, default="double",
                        help="real type of the firmware generated when --firmware is not given")
    parser.add_argument("--stiffness", type=_float_list, action="extend", metavar="K[,K...]",
                        help="oocyte stiffnesses K_Oo [N/m], comma-separated or repeated "
                             f"(default {_listed(DEFAULT_STIFFNESSES)} for load-unload, "
                             f"{_listed(SWEEP_STIFFNESSES)} for stiffness-sweep, "
                             f"{SINGLE_STIFFNESS:g} otherwise)")
    parser.add_argument("--model", choices=OOCYTE_MODELS, action="append",
                        help="oocyte model (repeatable for stiffness-sweep, default all three; "
                             "default elastic for load-unload and contact-loss, viscoelastic "
                             "for force-indentation)")
    parser.add_argument("--start-depth", type=float, metavar="D",
                        help="the PID's protocol: start and end resting D [m] inside the "
                             "oocyte instead of 2 µm before it (load-unload, "
                             "force-indentation, stiffness-sweep)")
    parser.add_argument("--hold", type=float, metavar="T",
                        help=f"duration of each hold [s] (default {DEFAULT_HOLD:g}; for "
                             "free-response, how long the controller holds the free indenter, "
                             f"default {FREE_RESPONSE_HOLD:g})")
    parser.add_argument("--noise", type=float, default=0.05e-6, metavar="RMS",
                        help="camera tracking noise RMS [m] (default %(default)g; 0 for an "
                             "ideal camera)")
    parser.add_argument("--latency", type=int, default=0, metavar="N",
                        help="camera latency in frames (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0,
                        help="camera noise seed (default %(default)s)")
    parser.add_argument("--plot", metavar="FILE.png",
                        help="write the scenario's figure (needs matplotlib)")
    parser.add_argument("--csv", metavar="FILE",
                        help="write the trajectories (or, for stiffness-sweep, the table) as CSV")
    parser.add_argument("--json", metavar="FILE",
                        help="write the figures of every run as JSON (SI units; keys in "
                             "docs/results.md)")
    add_force_argument(parser)


#: The keys of the simulated plant: the truth the firmware meets. A firmware's other keys (its
#: tuning, thresholds, certificate) are fixed when it is generated.
PLANT_KEYS = ("m", "K_v", "K_m", "K_e", "x_u")
_OWN = "the firmware's own device"


@dataclasses.dataclass(frozen=True)
class Setup:
    """What is simulated: the plant's device and, with --firmware, the firmware's own."""

    device: Device                 # the device of the simulated plant (the firmware's tuning)
    firmware_device: Device | None  # the firmware's own device (None: generated here)
    differences: dict              # "section.key" -> (firmware's, plant's), plant keys only
    plant_source: str

    @property
    def mismatch(self) -> bool:
        return bool(self.differences)

    def banner(self, folder: str) -> str:
        fw = self.firmware_device
        assert fw is not None, "a banner is only made for a --firmware folder"
        own = (f"firmware {folder}: designed for device {fw.name} (w0 = {fw.w0!r} rad/s, "
               f"from {Path(folder) / 'design.json'})")
        if not self.mismatch:
            if self.plant_source != _OWN:
                return (own + f"; simulated on the plant of {self.plant_source}, identical to "
                        f"the firmware's own (no mismatch)")
            return own + "; simulated on its own plant"
        diffs = ", ".join(f"{k} = {b!r} (firmware: {a!r})"
                          for k, (a, b) in self.differences.items())
        return (f"PLANT-MISMATCH STUDY: {own}; simulated on the plant of {self.plant_source}: "
                f"{diffs}")

    def to_json(self, folder: str | None) -> dict:
        return {"firmware_folder": folder,
                "firmware_device": None if self.firmware_device is None
                else self.firmware_device.name,
                "plant_device": self.device.name, "plant_source": self.plant_source,
                "mismatch": self.mismatch,
                "differences": {k: {"firmware": a, "plant": b}
                                for k, (a, b) in self.differences.items()}}


def setup(args: argparse.Namespace, firmware_device=None) -> Setup:
    """The simulated device: the options' (a firmware is generated for it), or with --firmware
    the firmware's own, its plant replaced by --device's and --set's (a plant-mismatch study).

    Raises
    ------
    UsageError
        --w0 or --set of a key other than the plant's that differs from the firmware's: a
        generated firmware's tuning cannot change at simulation time.
    """
    from ..cli import UsageError
    from ..design.device import field, load_device

    if firmware_device is None:
        return Setup(device_from_args(args), None, {}, "the options")
    fw = firmware_device
    overrides = dict(_parse_override(t) for t in args.set)
    if args.w0 is not None:
        overrides["w0"] = args.w0
    for key, value in overrides.items():
        f = field(key)
        if key not in PLANT_KEYS and value != fw.values[f.name]:
            option = "--w0" if key == "w0" else f"--set {key}"
            raise UsageError(
                f"{option} {value!r}: the firmware in {args.firmware} was generated with "
                f"{f.name} = {fw.values[f.name]!r}; a generated firmware's {f.section} cannot "
                f"change at simulation time (regenerate it with virco generate, or give only "
                f"plant keys, {', '.join(PLANT_KEYS)}, for a plant-mismatch study)")
    base = load_device(device_file(args.device)) if args.device else fw  # a file or a name
    plant = {k: overrides.get(k, base.values[field(k).name]) for k in PLANT_KEYS}
    device = fw.with_overrides(**plant)
    sources = ([f"--device {args.device}"] if args.device else []) + \
        [f"--set {k}" for k in overrides if k in PLANT_KEYS]
    name = base.name if args.device else fw.name
    device = dataclasses.replace(device, name=name)
    diffs = {field(k).name: (fw.values[field(k).name], device.values[field(k).name])
             for k in PLANT_KEYS if device.values[field(k).name] != fw.values[field(k).name]}
    if diffs:
        device = dataclasses.replace(device, name=f"{name} (mismatched plant)")
    return Setup(device, fw, diffs, " and ".join(sources) or _OWN)


def _firmware(args, device, workdir: str, controller: str, loaded=None) -> Firmware:
    if args.firmware:
        return loaded
    config = FirmwareConfig(core=CoreConfig(real=args.real), controller=controller)
    generate(device, f"{workdir}/{controller}", config)
    return Firmware(f"{workdir}/{controller}")


def _camera(args, device) -> Camera:
    return Camera(Ts=device.Ts, noise_rms=args.noise, latency=args.latency, seed=args.seed)


#: Limits of the options: beyond them a run means nothing physical, or does not fit in memory.
MAX_NOISE = 100e-6       # camera noise RMS [m]: a tenth of the field of view
MAX_LATENCY = 100        # camera latency [frames]
MAX_STIFFNESS = 1.0      # oocyte stiffness [N/m]: 20x the stiffest oocyte the paper measures
MAX_HOLD = 60.0          # each hold [s]: a minute of 1 kHz frames per hold
MAX_SEED = 2**63 - 1


def _check(args) -> None:
    if not 0 <= args.noise <= MAX_NOISE:
        raise ValueError(f"--noise {args.noise!r}: camera noise RMS must be in "
                         f"[0, {MAX_NOISE:g}] m (5e-08 is the paper's tracker)")
    if not 0 <= args.latency <= MAX_LATENCY:
        raise ValueError(f"--latency {args.latency!r}: must be a whole number of frames in "
                         f"[0, {MAX_LATENCY}]")
    if not 0 <= args.seed <= MAX_SEED:
        raise ValueError(f"--seed {args.seed!r}: must be a whole number in [0, 2**63 - 1]")
    for k in args.stiffness or ():
        if not 0 <= k <= MAX_STIFFNESS:
            raise ValueError(f"--stiffness {k!r}: K_Oo must be in [0, {MAX_STIFFNESS:g}] N/m "
                             f"(the paper's oocytes: 0.006-0.05 N/m)")
    if args.firmware:
        folder = Path(args.firmware)
        if not folder.is_dir():
            raise ValueError(f"--firmware {folder}: no such folder")
        for name in ("design.json", "virco.c", "virco.h"):
            if not (folder / name).is_file():
                raise ValueError(f"--firmware {folder}: not a folder written by virco generate "
                                 f"(no {name})")
        try:
            design = json.loads((folder / "design.json").read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError):
            design = None
        if not isinstance(design, dict) or design.get("real") not in REAL_TYPES:
            raise ValueError(f"--firmware {folder}: {folder / 'design.json'} is not a design "
                             f"record virco wrote")
    if args.firmware and args.controller == "both":
        raise ValueError("--firmware runs one controller: it cannot be combined with "
                         "--controller both")
    if args.start_depth is not None and not 0 <= args.start_depth < 10e-6:
        raise ValueError(f"--start-depth {args.start_depth!r}: must be in [0, 1e-05) m")
    if args.hold is not None and not 0 < args.hold <= MAX_HOLD:
        raise ValueError(f"--hold {args.hold!r}: must be in (0, {MAX_HOLD:g}] s")
    if args.start_depth is not None and args.scenario in ("free-response", "contact-loss"):
        raise ValueError(f"--start-depth does not apply to --scenario {args.scenario}")


def _load_unload_table(args, device, fw, label: str, name: str, progress) -> tuple[dict, bool]:
    stiffnesses = args.stiffness or list(DEFAULT_STIFFNESSES)
    model = (args.model or ["elastic"])[0]
    protocol = ("" if args.start_depth is None
                else f", in contact from {args.start_depth * 1e6:g} µm")
    models = "" if model == "elastic" else f", {model} oocyte"
    emit(f"load-unload on {name} firmware ({fw.real}), device {device.name}, "
         # w0 tunes VIRCO's observer; the PID baseline has none
         + (f"w0 = {device.w0!r} rad/s, " if fw.design.get("controller", "virco") == "virco"
            else "")
         + f"camera noise {args.noise * 1e6:g} µm RMS, "
         f"latency {args.latency} frame(s){models}{protocol}")
    emit(f"{'K_Oo [N/m]':>11} {'RMS err [µm]':>13} {'max err [µm]':>13} "
         f"{'peak i [A]':>11} {'i noise [mA]':>13} {'max |F| [nN]':>13} "
         f"{'preload [nN]':>13} {'resid [µm]':>11}  lost")
    results, lost = {}, False
    for k in stiffnesses:
        # With the defaults (elastic, no start depth) this is load_unload, the paper's Fig. 5,
        # figure for figure; it adds the preload and residual indentation.
        res = load_unload_test(fw, device, model, k, _camera(args, device),
                               start_depth=args.start_depth, **_hold(args))
        f = res.figures
        results[f"{label}, K_Oo = {k:g} N/m"] = res
        lost |= f["lost"]
        progress.update()
        emit(f"{k:>11.4g} {f['rms_error'] * 1e6:>13.4f} {f['max_error'] * 1e6:>13.4f} "
             f"{f['peak_current']:>11.4f} {f['current_noise'] * 1e3:>13.3f} "
             f"{f['max_force'] * 1e9:>13.1f} {f['preload'] * 1e9:>13.2f} "
             f"{f['residual_indentation'] * 1e6:>11.3f}  {'LOST' if f['lost'] else 'no'}")
    return results, lost


def _sweep_grid(args) -> tuple[list[float], list[str]]:
    return args.stiffness or list(SWEEP_STIFFNESSES), args.model or list(OOCYTE_MODELS)


def _sweep_table(args, device, fw, label: str, progress) -> tuple[dict, bool]:
    stiffnesses, models = _sweep_grid(args)
    emit(f"stiffness-sweep on {label} firmware ({fw.real}), device {device.name}, camera "
         f"noise {args.noise * 1e6:g} µm RMS, latency {args.latency} frame(s)")
    emit(f"{'model':>12} {'K_Oo [N/m]':>11} {'RMS err [µm]':>13} {'max err [µm]':>13} "
         f"{'preload [nN]':>13} {'resid [µm]':>11} {'peak i [A]':>11} {'i noise [mA]':>13} "
         f"{'max |F| [nN]':>13} {'F RMS [nN]':>11} {'ES-LKF [nN]':>12}  lost")

    def row(f):  # printed as each run finishes
        progress.update()
        emit(f"{f['model']:>12} {f['K_Oo']:>11.4g} {f['rms_error'] * 1e6:>13.4f} "
             f"{f['max_error'] * 1e6:>13.4f} {f['preload'] * 1e9:>13.2f} "
             f"{f['residual_indentation'] * 1e6:>11.3f} {f['peak_current']:>11.4f} "
             f"{f['current_noise'] * 1e3:>13.3f} {f['max_force'] * 1e9:>13.1f} "
             f"{f['force_error_rms'] * 1e9:>11.2f} {f['eslkf_error_rms'] * 1e9:>12.2f}  "
             f"{'LOST' if f['lost'] else 'no'}")
    sweep = cast(Callable[..., Any], SCENARIOS["stiffness-sweep"])
    res = sweep(fw, device, stiffnesses, models, _camera(args, device),
                                       on_row=row, start_depth=args.start_depth, **_hold(args))
    return {label: res}, res.figures["lost"]


def _single(args, device, fw, label: str, progress) -> tuple[dict, bool]:
    camera = _camera(args, device)
    K = (args.stiffness or [SINGLE_STIFFNESS])[0]
    options = {}
    if args.scenario != "free-response":
        default_model = "viscoelastic" if args.scenario == "force-indentation" else "elastic"
        options = {"model": (args.model or [default_model])[0], "K_Oo": K}
    if args.start_depth is not None:
        options["start_depth"] = args.start_depth
    options.update(_hold(args))
    scenario = cast(Callable[..., Any], SCENARIOS[args.scenario])  # each has its own options
    res = scenario(fw, device, camera=camera, **options)
    progress.update()
    emit(f"{args.scenario} on {label} firmware ({fw.real}), device {device.name}, camera "
         f"noise {args.noise * 1e6:g} µm RMS, latency {args.latency} frame(s)")
    emit(res.format())
    return {label: res}, bool(res.figures.get("lost", False))


def _hold(args) -> dict:
    return {} if args.hold is None else {"hold": args.hold}


def _write_csv(path: str, results: dict, sweep: bool) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        out = csv.writer(fh)
        if sweep:
            rows = [(label, f) for label, res in results.items() for f in res.rows]
            keys = list(rows[0][1])
            out.writerow(["run", *keys])
            for label, f in rows:
                out.writerow([label, *(f[k] for k in keys)])
            return
        columns: list[str] | None = None
        for label, res in results.items():
            tr = res.trace
            if columns is None:
                columns = [k for k in tr if getattr(tr[k], "ndim", 0) == 1]
                out.writerow(["run", *columns])
            for row in zip(*(tr[k] for k in columns)):
                out.writerow([label, *(int(v) if v.dtype.kind in "biu" else repr(float(v))
                                       for v in row)])


def _figures_json(results: dict) -> list:
    runs = []
    for label, res in results.items():
        runs.append({"label": label, "scenario": res.name, "figures": res.figures,
                     **({"rows": res.rows} if res.rows else {})})
    return runs


def run(args: argparse.Namespace) -> int:
    _check(args)  # options and output paths first: never a refusal after the simulation
    with contextlib.ExitStack() as stack:
        outputs = claim_outputs(stack, args, {"--csv": "csv", "--plot": "plot",
                                              "--json": "json"}, plots=("--plot",))
        return _run(args, outputs)


def _run(args: argparse.Namespace, outputs: dict) -> int:
    loaded = None
    if args.firmware:
        try:
            loaded = Firmware(args.firmware)
        except BuildError as exc:
            raise ValueError(f"--firmware {args.firmware}: {exc.summary()}") from None
        what = setup(args, device_of(loaded.design, str(loaded.folder / "design.json")))
        if what.plant_source != _OWN:  # the own device is named in every table's header
            print(what.banner(args.firmware))
    else:
        what = setup(args)
    device = what.device
    if args.scenario == ENVELOPE:  # a matrix of runs, printed and written by its own module
        from .camera_envelope import run_envelope
        return run_envelope(args, outputs, what, loaded, _firmware)
    controllers = ["virco", "pid"] if args.controller == "both" else [args.controller]
    results, lost = {}, False
    # The bar counts the firmware of each controller (generated and built) and every run.
    runs = {"load-unload": len(args.stiffness or DEFAULT_STIFFNESSES),
            "stiffness-sweep": len(_sweep_grid(args)[0]) * len(_sweep_grid(args)[1])}
    total = len(controllers) * (1 + runs.get(args.scenario, 1))
    with tempfile.TemporaryDirectory(prefix="virco-simulate-") as workdir, \
            bar(total, f"simulate {args.scenario}") as progress:
        for n, controller in enumerate(controllers):
            fw = _firmware(args, device, workdir, controller, loaded)
            progress.update()
            law = fw.design.get("controller", "virco")
            label = _NAMES.get(law, law)
            if n:
                emit()
            if args.scenario == "load-unload":
                name = fw.folder.name if args.firmware else "generated"
                if args.controller == "both":
                    name = f"{label} {name}"
                res, l = _load_unload_table(args, device, fw, label, name, progress)
            elif args.scenario == "stiffness-sweep":
                res, l = _sweep_table(args, device, fw, label, progress)
            else:
                res, l = _single(args, device, fw, label, progress)
            results.update(res)
            lost |= l
    if args.csv:
        write_claimed(outputs["--csv"], lambda path: _write_csv(
            path, results, args.scenario == "stiffness-sweep"))
    if args.plot:
        from ..harness.experiments.plots import PLOTS
        write_claimed(outputs["--plot"], lambda path: PLOTS[args.scenario](results, device, path))
    if args.json:
        from ..results import document, json_text
        outputs["--json"].write(json_text(document(
            "simulate", scenario=args.scenario,
            controllers=[_NAMES.get(c, c) for c in controllers],
            device={"name": device.name, **device.sections()},
            setup=what.to_json(args.firmware),
            camera={"noise_rms": args.noise, "latency": args.latency, "seed": args.seed},
            runs=_figures_json(results), lost=lost)))
    return 1 if lost else 0
