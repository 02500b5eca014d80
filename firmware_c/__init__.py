"""The C that ships with virco beside the generated code (``virco.firmware_c``).

``pil/``: the bare-metal driver of the processor-in-the-loop image (startup, linker script,
semihosting main); ``misra/``: the MISRA C:2012 deviations and the cppcheck suppressions of the
generated firmware; ``hand/``: the hand-written controller, the benchmarks' baseline. They are
package data (``pyproject.toml``), found through :func:`path`, so ``virco build`` works from an
installed wheel as from a checkout. (The generated folders beside them are golden test files
of the checkout and are not installed.)
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

__all__ = ["path"]


def path(*parts: str) -> Path:
    """The file-system path of a file or folder shipped in this package, e.g.
    ``path("pil", "startup.c")``."""
    p = Path(str(files(__name__).joinpath(*parts)))
    if not p.exists():
        raise FileNotFoundError(f"{p}: not in the installed virco package (a broken install? "
                                f"reinstall virco)")
    return p
