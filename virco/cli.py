"""The ``virco`` command: one subcommand per module of :mod:`virco.commands`.

Errors the user can fix (a bad device file, a bad option, an output folder that must not be
replaced) print one line naming the parameter, the value and the rule, and exit with status 2
without writing anything.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__

#: Subcommand name -> module of virco.commands providing ``add_arguments(parser)`` and
#: ``run(args)``.
COMMANDS = {
    "generate": "generate",
    "cross": "cross",
    "simulate": "simulate",
    "sweep": "sweep",
    "tune": "tune",
    "identify": "identify",
    "build": "build",
    "verify": "verify",
    "prove": "prove",
    "device": "device",
    "keygen": "keygen",
}


#: Commands whose linear algebra is on small matrices (at most 13 x 13) and runs in threads of
#: its own (design/spectral.py): OpenBLAS's thread pool (numpy's) would only spin on the cores
#: those threads need (design/threads.py), so it is not started. A thread count the user's
#: environment sets is kept.
ONE_BLAS_THREAD = ("generate",)
#: Commands that draw a bar of their own (:func:`virco.progress.bar`); every other command shows
#: how long it has been working once that passes 2 s (:func:`virco.progress.working`).
OWN_BAR = ("simulate", "sweep", "tune", "build")
_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def _one_blas_thread() -> None:
    """One OpenBLAS thread, if numpy is not loaded yet (OpenBLAS reads it when it loads)."""
    if "numpy" not in sys.modules and not any(v in os.environ for v in _BLAS_THREADS):
        os.environ["OPENBLAS_NUM_THREADS"] = "1"


#: What ``virco --help`` says first (plain text: the module's docstring is the code's).
DESCRIPTION = ("virco: a device file of the EggSense indenter to checked firmware of its coil "
               "driver. One subcommand per step; virco COMMAND --help tells each.")


class UsageError(Exception):
    """An error in what the user asked for: printed without a traceback, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (``virco CMD: error: ...``), exit status 2."""

    def error(self, message: str):
        _print_error(f"{self.prog}: error: {message} (see {self.prog} --help)")
        sys.exit(2)


def _one_line(text: str) -> str:
    return " | ".join(line.strip() for line in str(text).splitlines() if line.strip())


def _print_error(line: str) -> None:
    # The user's paths may hold bytes no encoding of the terminal can show: escape them.
    text = _one_line(line) + "\n"
    stream = sys.stderr
    encoding = getattr(stream, "encoding", None) or "utf-8"
    try:
        stream.write(text.encode(encoding, "backslashreplace").decode(encoding, "replace"))
        stream.flush()
    except (OSError, ValueError):
        pass


def _check_finite(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """No float option may be NaN or infinite (``float()`` accepts 'nan', 'inf', '1e400')."""
    import math

    for action in parser._actions:
        value = getattr(args, action.dest, None)
        values = value if isinstance(value, list) else [value]
        for v in values:
            if isinstance(v, float) and not math.isfinite(v):
                name = "/".join(action.option_strings) or action.dest
                parser.error(f"argument {name}: {v!r} is not a finite number")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand; with ``only``, the other subcommands' modules are not
    imported (each pulls in its own dependencies: scipy.stats alone costs ~0.6 s of start-up)."""
    parser = _Parser(prog="virco", description=DESCRIPTION)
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
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def _outputs_of(args: argparse.Namespace) -> str:
    """The outputs a command was given, to name with an error of the disk that names no file (a
    full disk, a quota): ``--out b: ``."""
    given = [f"{option} {getattr(args, attr)}" for option, attr in (
        ("--out", "out"), ("--json", "json"), ("--csv", "csv"), ("--plot", "plot"))
        if isinstance(getattr(args, attr, None), str)]
    return f"{', '.join(given)}: cannot write: " if given else ""


def main(argv: list[str] | None = None) -> int:
    """Run one command; a user's error is one line on stderr and exit status 2, never a
    traceback."""
    words = sys.argv[1:] if argv is None else argv
    if words and words[0] in COMMANDS and words[0] not in OWN_BAR:
        from .progress import working

        with working(f"virco {words[0]}"):  # from here: the command's imports count
            return _main(argv, words)
    return _main(argv, words)


def _main(argv: list[str] | None, words: list[str]) -> int:
    if words and words[0] in ONE_BLAS_THREAD:
        _one_blas_thread()
    from .design.device import DeviceError
    from .outputs import OutputError

    parser = build_parser(words[0] if words and words[0] in COMMANDS else None)
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the subcommand's parser, as its other errors are
        getattr(args, "_parser", parser).error(f"unrecognized arguments: {' '.join(extra)}")
    _check_finite(args._parser, args)
    prefix = f"virco {args.command}: error:"
    try:
        return int(args._run(args) or 0)
    except (UsageError, DeviceError, OutputError, ValueError) as exc:
        _print_error(f"{prefix} {exc}")
    except BrokenPipeError:
        # The reader of stdout went away (e.g. `| head`): stop quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # a file the user named cannot be read or written
        where = f"{exc.filename}: " if exc.filename else _outputs_of(args)
        _print_error(f"{prefix} {where}{exc.strerror or exc}")
    except RecursionError:
        _print_error(f"{prefix} an input is nested too deeply to read")
    except KeyboardInterrupt:
        _print_error(f"virco {args.command}: interrupted; nothing written")
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
