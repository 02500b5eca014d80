"""List the device files bundled with virco, or export one to edit.

`virco device list` names them (each is also accepted by name wherever a command takes
--device FILE, e.g. `--device eggsense_table1`); `virco device export NAME FILE.toml` writes
one's text to FILE.toml (an existing file only if virco wrote it, or with --force), to start a
new device from.
"""

from __future__ import annotations

import argparse
import contextlib

from .device_options import bundled_devices
from .output_options import add_force_argument, claim_outputs


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    sub.add_parser("list", help="name the bundled device files", description="Name the "
                   "device files bundled with virco, with the file each is read from.")
    export = sub.add_parser("export", help="write a bundled device file to FILE",
                            description="Write the bundled device file NAME to FILE "
                                        "(a .toml file), to edit into a new device.")
    export.add_argument("name", metavar="NAME", help="a bundled device (virco device list)")
    export.add_argument("file", metavar="FILE.toml", help="the file to write")
    add_force_argument(export)
    # The subparsers' errors are named as the command's own.
    for p in (export,):
        p.error = parser.error  # type: ignore[method-assign]


def run(args: argparse.Namespace) -> int:
    from ..cli import UsageError

    devices = bundled_devices()
    if args.action == "list":
        for name, path in devices.items():
            print(f"{name}  ({path})")
        return 0
    if args.name not in devices:
        raise UsageError(f"NAME {args.name!r}: no bundled device of that name; bundled: "
                         f"{', '.join(devices)}")
    if not args.file.endswith(".toml"):
        raise UsageError(f"FILE {args.file}: a device file's name ends in .toml")
    text = devices[args.name].read_text(encoding="utf-8")
    with contextlib.ExitStack() as stack:
        args.out = args.file
        claims = claim_outputs(stack, args, {"FILE": "out"})
        claims["FILE"].write(text)
    print(f"wrote {args.file}: the bundled device {args.name} (edit it, then "
          f"--device {args.file})")
    return 0
