"""The ``virco`` command: one subcommand per module of :mod:`virco.commands`.

Errors the user can fix (a bad device file, a bad option, an output folder that must not be
replaced) print one line naming the parameter, the value and the rule, and exit with status 2
without writing anything.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__

#: Subcommand name -> module of virco.commands providing ``add_arguments(parser)`` and ``run(args)``.
COMMANDS = {
    "generate": "generate",
    "cross": "cross",
    "simulate": "simulate",
    "sweep": "sweep",
    "tune": "tune",
    "identify": "identify",
    "build": "build",
    "verify": "verify",
}


class UsageError(Exception):
    """An error in what the user asked for: printed without a traceback, exit status 2."""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand; with ``only``, the other subcommands' modules are not
    imported (each pulls in its own dependencies: scipy.stats alone costs ~0.6 s of start-up)."""
    parser = argparse.ArgumentParser(prog="virco", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"virco {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name)
            continue
        module = importlib.import_module(f".commands.{module_name}", __package__)
        doc = (module.__doc__ or "").strip().splitlines()
        p = sub.add_parser(name, help=doc[0] if doc else None,
                           description=module.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .design.device import DeviceError

    words = sys.argv[1:] if argv is None else argv
    parser = build_parser(words[0] if words and words[0] in COMMANDS else None)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (UsageError, DeviceError, FileExistsError, ValueError) as exc:
        print(f"virco {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
