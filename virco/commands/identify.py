"""Identify an indenter's plant from recorded experiments and write its device file.

From a free response (CSV `t,x` in s and m, optional `i` in A: the current held meanwhile) and
the mass from the balance, fits K_v and K_m (and x_u unless given) by nonlinear least squares on
the exact solution of eq. (3); from a record of constant-current steps (CSV `t,x,i`), K_e by the
force balance under the held currents. Prints each value with its 95 % confidence interval and
writes a device file: the identified plant, every other section from --base (default: the
paper's Table I), and --serial as [device] serial (which `virco build` requires; a serial of the
base file is not carried over to another indenter). --json FILE writes the values, their
intervals and the fits' figures (SI units; keys in docs/results.md). Writes nothing on error.
The method: the module virco.design.identification.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
from pathlib import Path

from ..design.device import SERIAL_RULE
from ..design.identification import identify_files
from .aliases import hidden_alias, spelled
from .device_options import device_file
from .output_options import add_force_argument, claim_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--free-response", required=True, metavar="FREE.csv",
                        help="the free response: columns t [s], x [m] (and i [A], constant)")
    parser.add_argument("--mass", required=True, type=float, metavar="M",
                        help="indenter mass from the balance [kg]")
    parser.add_argument("--steps", metavar="STEPS.csv",
                        help="constant-current steps: columns t [s], x [m], i [A]; gives K_e "
                             "(without it K_e is the base device's)")
    parser.add_argument("--x-u", dest="x_u", type=float, metavar="X",
                        help="known unstable equilibrium [m] (default: fitted)")
    hidden_alias(parser, "--x_u", dest="x_u", type=float)
    parser.add_argument("--base", metavar="DEVICE.toml",
                        help="device file for the target, observer, controller, ... sections "
                             "(default: the paper's Table I)")
    parser.add_argument("--out", required=True, metavar="DEVICE.toml",
                        help="device file to write (an existing one only if virco wrote it, "
                             "or with --force)")
    parser.add_argument("--json", metavar="FILE",
                        help="also write the identification as JSON (SI units; keys in "
                             "docs/results.md)")
    parser.add_argument("--serial", metavar="SN",
                        help=f"the indenter's serial number, written as [device] serial "
                             f"({SERIAL_RULE}; virco build requires it)")
    add_force_argument(parser)


def _check_names(args: argparse.Namespace) -> None:
    """The records' and the base file's names go into the device file's comments: a name with
    a control, format or line-separator character (a newline would start a line of TOML of its
    own), or bytes that are not UTF-8, is refused before any work."""
    import unicodedata

    from ..cli import UsageError

    for option, attr in (("--free-response", "free_response"), ("--steps", "steps"),
                         ("--base", "base")):
        path = getattr(args, attr, None)
        if path is None:
            continue
        name = Path(path).name
        bad = next((ch for ch in name if unicodedata.category(ch) in ("Cc", "Cf", "Cs", "Zl",
                                                                      "Zp")), None)
        if bad is not None:
            what = "a byte that is not UTF-8" if unicodedata.category(bad) == "Cs" else \
                f"the character U+{ord(bad):04X}"
            raise UsageError(f"{option} {ascii(path)}: the file's name holds {what}, and the "
                             f"name is written into the device file's comments; rename the "
                             f"file")


def check_options(args: argparse.Namespace) -> None:
    """Mass and x_u as numbers the identification can use (shared with ``virco build``); the
    files' names as text the device file can hold."""
    from ..cli import UsageError

    _check_names(args)
    from ..design.device import DeviceError, check_value, field

    try:  # the device file's rule and plausible range for m, with its unit-slip hint
        check_value(field("m"), args.mass, f"--mass {args.mass!r}")
    except DeviceError as exc:
        raise UsageError(str(exc)) from None
    if args.x_u is not None and not math.isfinite(args.x_u):
        raise UsageError(f"{spelled(args, 'x_u', '--x-u')} {args.x_u!r}: must be a finite "
                         f"position [m]")


def identify_device(args: argparse.Namespace, name: str):
    """``identify_files`` of the options, with ``--serial`` as the device's serial (never the
    base file's): (identification, device, device file text, records)."""
    from ..cli import UsageError
    from ..design.device import DeviceError, default_device_path, load_device
    from ..design.device_file import device_file_text

    if args.base:  # a device file, or a bundled device's name
        args.base = str(device_file(args.base))
    try:  # serial=None drops a serial the base file may have: it is another indenter's
        base = load_device(args.base or default_device_path())
        base = dataclasses.replace(base, values=base.with_overrides(serial=args.serial).values)
    except DeviceError as exc:
        if "device.serial" not in str(exc):
            raise
        raise UsageError(f"--serial {args.serial!r}: must be {SERIAL_RULE}") from None
    import warnings

    import numpy as np

    # A record of absurd values (a column scaled by 1e300) overflows in the fits: numpy's
    # warnings would come before the one line that refuses the result.
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        ident, _, _, records = identify_files(args.free_response, args.mass, args.steps,
                                              args.x_u, args.base, name=name)
    device = ident.device(base, name)
    text = device_file_text(ident, base, records)
    return ident, device, text, records


def run(args: argparse.Namespace) -> int:
    from ..cli import UsageError

    check_options(args)
    out = Path(args.out)
    if out.suffix != ".toml":
        raise UsageError(f"--out {args.out}: a device file's name ends in .toml")
    try:
        out.stem.encode("utf-8")
    except UnicodeEncodeError:
        raise UsageError(f"--out {args.out}: the name is not UTF-8 text, and it names the "
                         f"device in its firmware") from None
    with contextlib.ExitStack() as stack:
        claims = claim_outputs(stack, args, {"--out": "out", "--json": "json"})
        ident, device, text, records = identify_device(args, out.stem)
        print(ident.format())
        claims["--out"].write(text)
        if args.json:
            from ..results import document, json_text
            claims["--json"].write(json_text(document(
                "identify", device_file=str(out),
                device={"name": device.name, **device.sections()},
                records={role: {"file": r.source, "sha256": r.sha256, "frames": r.n,
                                "Ts": r.Ts} for role, r in records.items()},
                identification=ident.to_json())))
    print(f"wrote {out}: device {device.name} (plant identified; other sections from "
          f"{Path(args.base).name if args.base else 'the default device'})")
    return 0
