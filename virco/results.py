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

__all__ = ["document", "plain", "check_json_path", "write_json"]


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


def check_json_path(path: str | os.PathLike, option: str = "--json") -> Path:
    """Refuse, before any work, a ``--json`` path that cannot be written: its folder missing, or
    the path a folder. Returns it as a Path."""
    from .cli import UsageError

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option} {p}: is a folder; give a file name")
    if not p.parent.is_dir():
        raise UsageError(f"{option} {p}: folder {p.parent} does not exist")
    return p


def write_json(path: str | os.PathLike, doc: dict) -> Path:
    """Write ``doc`` to ``path`` atomically (a temporary sibling, then a rename)."""
    from .commands.identify import write_text

    path = Path(path)
    write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    return path
