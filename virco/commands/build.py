"""Build a device's firmware with every check, a design report and a manifest.

`virco build --device devices/SN.toml --out DIR`, or, to identify the device first,
`virco build --free-response FREE.csv --mass M --serial SN [--steps STEPS.csv] [--x-u X]
[--base B.toml] --out DIR`. The device must have a serial number ([device] serial in its file,
or --serial when identifying). Stages: identify or load the device; the robust-stability
certificate (refuses an unsafe design: exit 2); generate the double and float folders; build
them on the host and run them through ctypes; closed-loop load-unload checks against the
independent reference; AddressSanitizer and UndefinedBehaviorSanitizer in closed loop and on
fuzz inputs; cppcheck's MISRA C:2012 addon against the recorded deviations; cross build the
float folder for the Cortex-M4F; processor-in-the-loop on QEMU; the design report
(DIR/report/report.md) and DIR/manifest.json (hashes, versions, git commit, certificate, the
checks' numbers).

Verdict: any failed check, and any check that could not run (a tool missing), exits 1 naming
it, with nothing written. With --allow-skip a check that could not run is recorded as skipped
with its reason and the build is written with the result "incomplete": not for flashing
(virco verify refuses it). "passed" means every check ran and passed. The same inputs give the
same bytes, manifest included. --sign KEY signs manifest.json with an Ed25519 key (virco
keygen makes one; the signature is DIR/manifest.json.sig). Before flashing, `virco verify DIR`
(with --trust KEY.pub for a signed build).
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
import time
from pathlib import Path

from ..build import CHECKS, BuildFailed, build
from ..design.device import SERIAL_RULE, load_device
from ..design.device_file import recorded_identification
from ..outputs import check_folder
from ..progress import bar, emit
from .aliases import hidden_alias, spelled
from .device_options import device_file
from .identify import check_options, identify_device
from .output_options import add_force_argument, claim_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", metavar="FILE",
                        help="the device file to build (excludes --free-response)")
    parser.add_argument("--free-response", metavar="FREE.csv",
                        help="identify the device first from this free response (t, x[, i])")
    parser.add_argument("--mass", type=float, metavar="M",
                        help="with --free-response: the mass from the balance [kg]")
    parser.add_argument("--steps", metavar="STEPS.csv",
                        help="with --free-response: constant-current steps (t, x, i) for K_e")
    parser.add_argument("--x-u", dest="x_u", type=float, metavar="X",
                        help="with --free-response: known unstable equilibrium [m]")
    hidden_alias(parser, "--x_u", dest="x_u", type=float)
    parser.add_argument("--base", metavar="DEVICE.toml",
                        help="with --free-response: device file for the non-plant sections "
                             "(default: the paper's Table I)")
    parser.add_argument("--name",
                        help="with --free-response: name of the identified device and of its "
                             "device file in the build (default: the serial number, as "
                             "virco identify --out SN.toml names it)")
    parser.add_argument("--serial", metavar="SN",
                        help=f"with --free-response: the indenter's serial number ({SERIAL_RULE})"
                             f"; a --device file holds it as [device] serial")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder; replaced only if it holds exactly the files an "
                             "earlier virco run wrote there (docs/outputs.md)")
    parser.add_argument("--sign", metavar="KEY",
                        help="sign manifest.json with this Ed25519 private key (virco keygen "
                             "makes one); virco verify --trust KEY.pub then checks it")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the result and every check (status, time, numbers) "
                             "as JSON (SI units; keys in docs/results.md); not part of the build")
    add_force_argument(parser)
    parser.add_argument("--allow-skip", action="store_true",
                        help="write the build even if a check could not run (a tool missing): "
                             "its result is then 'incomplete', not for flashing (default: such "
                             "a check fails the build)")


def run(args: argparse.Namespace) -> int:
    with contextlib.ExitStack() as stack:
        # --json is checked and locked before the work, as the output folder is.
        args.json_claim = claim_outputs(stack, args, {"--json": "json"}).get("--json")
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from ..cli import UsageError

    start = time.perf_counter()
    # The output folder and the options first: never a refusal after the work.
    check_folder(args.out, "--out")
    sign_key = None
    if args.sign is not None:
        from ..signing import load_private_key
        sign_key = load_private_key(args.sign, "--sign")
    if args.name is not None and not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,99}",
                                                  args.name):
        raise UsageError(f"--name {args.name!r}: a device name is 1-100 letters, digits, '_', "
                         f"'.' or '-', starting with a letter or digit (it names the device "
                         f"file of the build)")
    identify_only = ("--mass", args.mass), ("--steps", args.steps), \
        (spelled(args, "x_u", "--x-u"), args.x_u), ("--base", args.base), ("--serial", args.serial)
    if (args.device is None) == (args.free_response is None):
        raise UsageError("give either --device FILE or --free-response FREE.csv --mass M")
    if args.device is not None:
        given = [name for name, value in identify_only if value is not None]
        if given:
            raise UsageError(f"{', '.join(given)}: only with --free-response (identify first), "
                             f"not with --device")
        args.device = str(device_file(args.device))  # a path, or a bundled device's name
        try:  # the name goes into the manifest (JSON, UTF-8) and names the build's copy
            Path(args.device).name.encode("utf-8")
        except UnicodeEncodeError:
            raise UsageError(f"--device {ascii(args.device)}: the file's name is not UTF-8 "
                             f"text, and it names the device and its copy in the build; "
                             f"rename the file") from None
        device = load_device(args.device)
        if device.serial is None:
            raise UsageError(f"{args.device}: missing key device.serial, which virco build "
                             f"requires (the indenter's serial number, {SERIAL_RULE}): add "
                             f"[device] serial = \"...\" to the file")
        text = Path(args.device).read_text(encoding="utf-8")
        records = None
        try:  # a file virco identify wrote records its intervals: the box check runs on them
            ident = recorded_identification(text, device)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        name = Path(args.device).name
    else:
        if args.mass is None:
            raise UsageError("--free-response needs --mass M (the balance's mass [kg])")
        if args.serial is None:
            raise UsageError(f"--free-response needs --serial SN (the indenter's serial number, "
                             f"{SERIAL_RULE})")
        check_options(args)
        ident, device, text, records = identify_device(args, args.name or args.serial)
        print(ident.format())
        name = f"{device.name}.toml"
    # Each check's line as it finishes, with its time; a bar on stderr in a terminal.
    progress = bar(len(CHECKS) - (ident is None), "virco build", unit="check", tick=True)

    def log(line: str) -> None:
        emit("  " + line)
        progress.update(1)

    try:
        result = build(device, text, name, args.out, allow_skip=args.allow_skip,
                       identification=ident, records=records, log=log,
                       sign_key=sign_key)
    except BuildFailed as exc:
        progress.close()
        print(f"virco build: {exc}", file=sys.stderr)
        return 1
    from ..signing import fingerprint
    progress.close()
    files = result.manifest["files"]
    verdict = result.manifest["result"]
    print(f"wrote {args.out}: {len(files)} files (device {device.name}, serial {device.serial}; "
          f"flash float/), report/report.md, manifest.json"
          f"{' signed by ' + fingerprint(sign_key.public_key()) if sign_key else ''}; "
          f"result {verdict}; "
          f"{time.perf_counter() - start:.1f} s")
    if verdict != "passed":
        skipped = ", ".join(result.manifest["skipped"])
        print(f"virco build: INCOMPLETE (--allow-skip): {skipped} could not run; this build is "
              f"not for flashing", file=sys.stderr)
    if args.json_claim is not None:
        from ..results import document, json_text

        m = result.manifest
        args.json_claim.write(json_text(document(
            "build", folder=args.out, device=m["device"], result=verdict, skipped=m["skipped"],
            files=sorted(files), seconds=time.perf_counter() - start,
            checks={c.name: {"status": c.status, "seconds": c.seconds, "reason": c.reason,
                             "measured": c.measured} for c in result.checks})))
    return 0
