"""Recorded identification experiments: CSV files of camera readings and coil currents.

A record is a CSV file with a header line naming its columns, then one line per camera frame:

* ``t`` [s]: time of the frame (strictly increasing, uniformly spaced),
* ``x`` [m]: the camera's reading of the indenter position at ``t`` (raw tracker output, in the
  camera frame R; it may run outside the firmware's field of view: a record is not firmware
  input),
* ``i`` [A]: the coil current held from this frame to the next (what the firmware or the driver
  commanded at this frame), where the experiment needs it.

Lines starting with ``#`` (instrument metadata) and blank lines are ignored. Columns other than
these are refused, so that a misnamed column (``I``, ``x_m``) cannot be silently dropped.

:func:`read_record` checks every rule and raises :class:`RecordError` naming the file, the line or
column and the rule broken.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np

__all__ = ["RecordError", "Record", "COLUMNS", "UNIFORM_TOLERANCE", "read_record",
           "record_from_arrays", "write_record", "basename"]

#: The columns a record may hold, with their units.
COLUMNS = {"t": "s", "x": "m", "i": "A"}

#: Largest relative deviation of one sampling interval from the median interval. Frame times
#: written with 6+ significant digits round by far less; a dropped or doubled frame (an interval
#: of 2 or 0.5 periods) breaks it by orders of magnitude.
UNIFORM_TOLERANCE = 1e-3


class RecordError(ValueError):
    """A record breaks a rule; the message names the file, where, and the rule."""


@dataclasses.dataclass(frozen=True)
class Record:
    """A validated record.

    Attributes
    ----------
    source : str
        File name (for messages).
    t, x : ndarray (N,)
        Frame times [s] and camera readings [m].
    i : ndarray (N,) or None
        Held coil current [A], when the record has the column.
    lines : ndarray of int (N,)
        File line of each sample (1 is the header line), for messages.
    sha256 : str
        SHA-256 of the file's bytes (traceability of a build to its records).
    """

    source: str
    t: np.ndarray
    x: np.ndarray
    i: np.ndarray | None
    lines: np.ndarray
    sha256: str

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def Ts(self) -> float:
        """Sampling period [s]: the mean interval."""
        return float((self.t[-1] - self.t[0]) / (self.t.size - 1))

    def where(self, k: int) -> str:
        """``'line 57 (t = 0.055 s)'``: where sample k is in the file."""
        return f"line {int(self.lines[k])} (t = {self.t[k]:.9g} s)"


def read_record(path: str | Path, required: tuple[str, ...] = ("t", "x"),
                min_samples: int = 2) -> Record:
    """Read and validate a record.

    Parameters
    ----------
    path : path
        The CSV file.
    required : tuple of str
        Columns the experiment needs (``t`` and ``x`` always).
    min_samples : int
        Fewest samples the experiment can use.

    Raises
    ------
    RecordError
        The file cannot be read; a column is missing or unknown; a value is not a finite
        number; time is not strictly increasing or not uniform; too few samples.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecordError(f"{path}: cannot read record: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise RecordError(f"{path}: not a text (UTF-8) CSV file") from None
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), start=1)
            if row and not row[0].lstrip().startswith("#") and any(c.strip() for c in row)]
    if not rows:
        raise RecordError(f"{path}: empty record: expected a header line naming the columns "
                          f"({', '.join(required)}) and one line per camera frame")
    header_line, header = rows[0]
    names = [c.strip() for c in header]
    for name in names:
        if name not in COLUMNS:
            raise RecordError(f"{path}: line {header_line}: unknown column {name!r}; a record "
                              f"holds only {', '.join(f'{c} [{u}]' for c, u in COLUMNS.items())}")
    if len(set(names)) != len(names):
        raise RecordError(f"{path}: line {header_line}: a column is named twice: {names}")
    for name in ("t", "x", *required):
        if name not in names:
            raise RecordError(f"{path}: missing column {name!r} [{COLUMNS[name]}] (header line "
                              f"{header_line} has {', '.join(names)}); this record needs "
                              f"{', '.join(dict.fromkeys(('t', 'x', *required)))}")
    values = {name: [] for name in names}
    lines = []
    for n, row in rows[1:]:
        if len(row) != len(names):
            raise RecordError(f"{path}: line {n}: {len(row)} values, the header has "
                              f"{len(names)} columns ({', '.join(names)})")
        for name, cell in zip(names, row):
            try:
                v = float(cell)
            except ValueError:
                raise RecordError(f"{path}: line {n}, column {name}: {cell.strip()!r} is not a "
                                  f"number [{COLUMNS[name]}]") from None
            if not math.isfinite(v):
                raise RecordError(f"{path}: line {n}, column {name}: {cell.strip()} breaks the "
                                  f"rule: every value must be a finite number [{COLUMNS[name]}]")
            values[name].append(v)
        lines.append(n)
    arrays = {k: np.array(v, dtype=float) for k, v in values.items()}
    return _validated(str(path), arrays["t"], arrays["x"], arrays.get("i"),
                      np.array(lines, dtype=int), hashlib.sha256(data).hexdigest(), min_samples)


def record_from_arrays(t, x, i=None, source: str = "<memory>", min_samples: int = 2) -> Record:
    """A record from arrays, validated by the same rules (line k + 2 for sample k)."""
    t = np.asarray(t, dtype=float).ravel()
    x = np.asarray(x, dtype=float).ravel()
    i = None if i is None else np.asarray(i, dtype=float).ravel()
    for name, a in (("x", x), ("i", i)):
        if a is not None and a.size != t.size:
            raise RecordError(f"{source}: column {name} has {a.size} values, column t {t.size}")
    for name, a in (("t", t), ("x", x), ("i", i)):
        if a is not None and not np.all(np.isfinite(a)):
            k = int(np.argmin(np.isfinite(a)))
            raise RecordError(f"{source}: line {k + 2}, column {name}: {a[k]} breaks the rule: "
                              f"every value must be a finite number [{COLUMNS[name]}]")
    return _validated(source, t, x, i, np.arange(t.size) + 2, "", min_samples)


def _validated(source, t, x, i, lines, sha, min_samples) -> Record:
    n = t.size
    if n < max(min_samples, 2):
        raise RecordError(f"{source}: too short: {n} frames, this experiment needs at least "
                          f"{max(min_samples, 2)}")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        k = int(np.argmax(dt <= 0.0)) + 1
        raise RecordError(f"{source}: line {lines[k]}, column t: t = {t[k]!r} s after "
                          f"{t[k - 1]!r} s at line {lines[k - 1]} breaks the rule: time must be "
                          f"strictly increasing")
    step = float(np.median(dt))
    dev = np.abs(dt - step) / step
    if np.any(dev > UNIFORM_TOLERANCE):
        k = int(np.argmax(dev > UNIFORM_TOLERANCE)) + 1
        raise RecordError(f"{source}: line {lines[k]}, column t: interval {dt[k - 1]!r} s from "
                          f"line {lines[k - 1]} breaks the rule: frames must be uniformly spaced "
                          f"(within {UNIFORM_TOLERANCE:g} of the median interval {step!r} s; "
                          f"a dropped frame?)")
    return Record(source=source, t=t, x=x, i=i, lines=lines, sha256=sha)


def write_record(path: str | Path, t, x, i=None) -> Path:
    """Write a record as the instrument would (``repr`` of each value: exact round trip)."""
    path = Path(path)
    cols = [("t", t), ("x", x)] + ([("i", i)] if i is not None else [])
    arrays = [np.asarray(a, dtype=float).ravel() for _, a in cols]
    lines = [",".join(name for name, _ in cols)]
    lines += [",".join(repr(float(a[k])) for a in arrays) for k in range(arrays[0].size)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def basename(path: str) -> str:
    """The file name of a record's source, without its folders (for deterministic provenance)."""
    return path.replace("\\", "/").rsplit("/", 1)[-1]
