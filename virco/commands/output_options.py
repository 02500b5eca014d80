"""Options that name files a command writes (``--csv``, ``--plot``, ``--json``, ``identify
--out``) and ``--force``: checked and claimed before the work (:mod:`virco.outputs`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
from pathlib import Path

from ..outputs import FileClaim, OutputError, claim_file

__all__ = ["PLOT_SUFFIXES", "add_force_argument", "claim_outputs", "write_claimed"]

#: File types ``--plot`` writes (matplotlib's backends that need nothing else).
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def add_force_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--force", action="store_true",
                        help="replace an existing file given to an output option even if "
                             "virco did not write it (never a folder; docs/outputs.md)")


def _check_plot(path: str, option: str) -> None:
    suffix = Path(path).suffix.lower()
    if suffix not in PLOT_SUFFIXES:
        raise OutputError(f"{option} {path}: the name must end in {', '.join(PLOT_SUFFIXES)} "
                          f"(the figure's file type)")
    if importlib.util.find_spec("matplotlib") is None:
        raise OutputError(f"{option} {path}: drawing needs matplotlib, which is not installed "
                          f"(pip install matplotlib)")


def claim_outputs(stack: contextlib.ExitStack, args: argparse.Namespace,
                  options: dict[str, str], plots: tuple[str, ...] = ()) -> dict[str, FileClaim]:
    """Check and lock every given output file before the work starts.

    Parameters
    ----------
    stack : ExitStack
        Holds the claims (and their locks) until the command ends.
    args : Namespace
        The parsed options; ``args.force`` if the command has ``--force``.
    options : dict
        Option (as the user types it, e.g. ``"--csv"``) -> attribute of ``args``.
    plots : tuple of str
        Which of those options are figures (their suffix and matplotlib are checked too).

    Returns
    -------
    dict
        Option -> :class:`~virco.outputs.FileClaim`, for the options given.

    Raises
    ------
    OutputError
        A path breaks a rule of :mod:`virco.outputs`, two options name the same file, or a
        figure cannot be drawn.
    """
    given = {opt: getattr(args, attr) for opt, attr in options.items()
             if getattr(args, attr, None) is not None}
    seen: dict[str, str] = {}
    for opt, path in given.items():
        key = os.path.normcase(os.path.abspath(path)) if path else path
        if key in seen:
            raise OutputError(f"{opt} {path}: the same file as {seen[key]}; give each output "
                              f"its own file")
        seen[key] = opt
        if opt in plots:
            _check_plot(path, opt)
    force = bool(getattr(args, "force", False))
    return {opt: stack.enter_context(claim_file(path, opt, force)) for opt, path in given.items()}


def write_claimed(claim: FileClaim, write) -> None:
    """``write(path)`` makes the file at a temporary path (same suffix); then it takes the
    output's place."""
    tmp = claim.temporary()
    write(str(tmp))
    claim.commit(tmp)
