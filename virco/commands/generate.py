"""Generate the firmware folder (virco.h, virco.c, design.json) for a device.

The folder builds with `cc -std=c99 -O2 -shared -fPIC DIR/*.c -lm` and nothing else. The same
device and options give byte-identical files. Nothing is written if any check fails.
--json FILE also writes what it printed for scripts: the folder, its files and its design.json
(SI units; keys in docs/results.md).
"""

from __future__ import annotations

import argparse
import contextlib
import shlex

from ..codegen.config import CoreConfig, FirmwareConfig
from ..codegen.generate import LAWS, render
from ..codegen.numbers import REAL_TYPES
from ..outputs import claim_folder
from .device_options import add_device_arguments, device_from_args, override_words
from .output_options import add_force_argument, claim_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_device_arguments(parser)
    parser.add_argument("--real", choices=REAL_TYPES, default="double",
                        help="C type of the controller's arithmetic (default: double)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder; replaced only if it holds exactly the files an "
                             "earlier virco run wrote there (docs/outputs.md)")
    parser.add_argument("--controller", choices=tuple(LAWS), default="virco",
                        help="control law (default: virco, the product; pid is the paper's "
                             "Section III baseline, for simulation only, not certified)")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the folder's files and design figures as JSON (SI "
                             "units; keys in docs/results.md)")
    add_force_argument(parser)


def run(args: argparse.Namespace) -> int:
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    # The outputs are checked and locked before the work.
    outputs = claim_outputs(stack, args, {"--json": "json"})
    with claim_folder(args.out, "--out") as claim:
        device = device_from_args(args)
        config = FirmwareConfig(core=CoreConfig(real=args.real), controller=args.controller)
        words = ["virco", "generate", *override_words(args)]
        if args.real != "double":
            words += ["--real", args.real]
        if args.controller != "virco":
            words += ["--controller", args.controller]
        # Shell-quoted: the command in the headers can be pasted as it is.
        folder = render(device, config, command=shlex.join(words + ["--out", "DIR"]))
        claim.write(folder.files)
    if args.json:
        from ..results import document, json_text

        outputs["--json"].write(json_text(document(
            "generate", folder=args.out, files=sorted(folder.files), controller=args.controller,
            real=args.real, certified=folder.assurance is not None,
            device={"name": device.name, **device.sections()}, design=folder.design_json)))
    if folder.assurance is None:  # an uncertified baseline
        from ..design.pid import pid_design

        pid = pid_design(device)
        print(f"wrote {args.out}: {', '.join(sorted(folder.files))} (device {device.name}, "
              f"{args.controller} baseline, {args.real}; Kp = {pid.Kp:.6g} A/m, "
              f"Ki = {pid.Ki:.6g} A/(m*s), Kd = {pid.Kd:.6g} A*s/m, Tf = {pid.Tf:.6g} s, "
              f"designed at K_Oo = {pid.K_Oo_nominal:g} N/m)")
        print("  NOT FOR FLASHING: not certified, a baseline for simulation only")
        return 0
    design = folder.design
    poles = ", ".join(f"{abs(p):.4f}" for p in design.observer_poles_d)
    print(f"wrote {args.out}: {', '.join(sorted(folder.files))} "
          f"(device {device.name}, w0 = {device.w0!r} rad/s, {device.gains} gains, "
          f"{device.method}, {args.real}; discrete observer |z| = {poles})")
    for line in folder.assurance.summary():
        print("  " + line)
    return 0
