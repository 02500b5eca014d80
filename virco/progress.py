"""Progress of the long commands: a tqdm bar on stderr, and result lines as they finish.

The bar is drawn only when stderr is a terminal (tqdm's ``disable=None``), so logs, pipes and
CI stay clean; the results themselves go to stdout, each line as soon as it is known (the bar is
cleared around it).
"""

from __future__ import annotations

import sys

__all__ = ["bar", "emit"]


def bar(total: int, desc: str, unit: str = "run", leave: bool = False):
    """A tqdm progress bar on stderr, silent unless stderr is a terminal.

    ``leave``: keep the finished bar on screen (for a command whose results follow it) rather
    than clearing it (for one that prints its rows while the bar runs).
    """
    from tqdm import tqdm  # only the commands that draw one pay for the import

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=None,
                dynamic_ncols=True, leave=leave)


def emit(line: str = "") -> None:
    """Print one result line to stdout now, without tearing a bar drawn on stderr."""
    from tqdm import tqdm

    tqdm.write(line, file=sys.stdout)
    sys.stdout.flush()
