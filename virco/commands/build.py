"""Build a device's firmware with every check, a design report and a manifest.

`virco build --device devices/SN.toml --out DIR`, or, to identify the device first,
`virco build --free-response FREE.csv --mass M [--steps STEPS.csv] [--x_u X] [--base B.toml]
--out DIR`. Stages: identify or load the device; the robust-stability certificate (refuses an
unsafe design: exit 2); generate the double and float folders; build them on the host and run
them through ctypes; cross build the float folder for the Cortex-M4F; closed-loop load-unload
checks against the independent reference; processor-in-the-loop on QEMU; the design report
(DIR/report/report.md) and DIR/manifest.json (hashes, versions, git commit, certificate, the
checks' numbers). A check whose tool is missing is recorded as skipped with the reason;
--require-all makes that a failure. Any failed check: exit 1, naming it, nothing written.
The same inputs give the same bytes, manifest included.
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path

from ..build import BuildFailed, build
from ..design.device import load_device
from ..outputs import check_folder
from .identify import check_options


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", metavar="FILE",
                        help="the device file to build (excludes --free-response)")
    parser.add_argument("--free-response", metavar="FREE.csv",
                        help="identify the device first from this free response (t, x[, i])")
    parser.add_argument("--mass", type=float, metavar="M",
                        help="with --free-response: the mass from the balance [kg]")
    parser.add_argument("--steps", metavar="STEPS.csv",
                        help="with --free-response: constant-current steps (t, x, i) for K_e")
    parser.add_argument("--x_u", type=float, metavar="X",
                        help="with --free-response: known unstable equilibrium [m]")
    parser.add_argument("--base", metavar="DEVICE.toml",
                        help="with --free-response: device file for the non-plant sections "
                             "(default: the paper's Table I)")
    parser.add_argument("--name", default="identified",
                        help="with --free-response: name of the identified device "
                             "(default: identified)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder; replaced only if it holds exactly the files an "
                             "earlier virco run wrote there (docs/outputs.md)")
    parser.add_argument("--require-all", action="store_true",
                        help="a check skipped for a missing tool fails the build")


def run(args: argparse.Namespace) -> int:
    from ..cli import UsageError

    start = time.perf_counter()
    # The output folder and the options first: never a refusal after the work.
    check_folder(args.out, "--out")
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}", args.name):
        raise UsageError(f"--name {args.name!r}: a device name is 1-100 letters, digits, '_', "
                         f"'.' or '-', starting with a letter or digit (it names the device "
                         f"file of the build)")
    identify_only = ("--mass", args.mass), ("--steps", args.steps), ("--x_u", args.x_u), \
        ("--base", args.base)
    if (args.device is None) == (args.free_response is None):
        raise UsageError("give either --device FILE or --free-response FREE.csv --mass M")
    if args.device is not None:
        given = [name for name, value in identify_only if value is not None]
        if given:
            raise UsageError(f"{', '.join(given)}: only with --free-response (identify first), "
                             f"not with --device")
        device = load_device(args.device)
        text = Path(args.device).read_text(encoding="utf-8")
        ident = records = None
        name = Path(args.device).name
    else:
        from ..design.identification import identify_files
        if args.mass is None:
            raise UsageError("--free-response needs --mass M (the balance's mass [kg])")
        check_options(args)
        ident, device, text, records = identify_files(args.free_response, args.mass,
                                                      args.steps, args.x_u, args.base,
                                                      name=args.name)
        print(ident.format())
        name = f"{device.name}.toml"
    try:
        result = build(device, text, name, args.out, require_all=args.require_all,
                       identification=ident, records=records, log=lambda s: print("  " + s))
    except BuildFailed as exc:
        print(f"virco build: {exc}", file=sys.stderr)
        return 1
    files = result.manifest["files"]
    print(f"wrote {args.out}: {len(files)} files (device {device.name}; flash float/), "
          f"report/report.md, manifest.json; {time.perf_counter() - start:.1f} s")
    return 0
