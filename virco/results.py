"""Machine-readable results: the ``--json FILE`` of ``simulate``, ``tune``, ``sweep``, ``identify``.

Every document is a JSON object with ``"virco"`` (the tool version), ``"command"`` and
``"units": "SI"``: every number is in SI units (m, s, A, N, N/m, kg, rad/s), named by the paper's
symbols; counts are integers and flags booleans. The keys of each command are listed in
``docs/results.md``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from . import __version__

__all__ = ["document", "plain", "json_text", "check_json_path", "write_json"]


def plain(obj):
    """A JSON tree of Python scalars: numpy scalars and arrays unwrapped, non-finite numbers as
    ``None`` (JSON has no NaN or infinity), tuples as lists, dataclass-like objects refused."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    if obj is None or isinstance(obj, str):
        return obj
    raise TypeError(f"not a JSON value: {obj!r}")


def document(command: str, **body) -> dict:
    """``{"virco": version, "command": command, "units": "SI", **body}``, made plain."""
    return plain({"virco": __version__, "command": command, "units": "SI", **body})


def json_text(doc: dict) -> str:
    """The text of a ``--json`` file: indented, no NaN or infinity."""
    return json.dumps(doc, indent=2, allow_nan=False) + "\n"


def check_json_path(path: str | os.PathLike, option: str = "--json",
                    force: bool = False) -> Path:
    """Refuse, before any work, a ``--json`` path virco must not or cannot write (the rules of
    :mod:`virco.outputs`: its folder missing, a folder or a link there, a file virco did not
    write unless ``force``). Returns it as a Path."""
    from .outputs import check_file

    return check_file(os.fspath(path), option, force)


def write_json(path: str | os.PathLike, doc: dict, option: str = "--json",
               force: bool = False) -> Path:
    """Write ``doc`` to ``path`` atomically, replacing only a file virco wrote (or ``force``);
    see :func:`virco.outputs.write_file`."""
    from .outputs import write_file

    return write_file(os.fspath(path), json_text(doc), option, force)
