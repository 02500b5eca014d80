"""The device file ``virco identify`` writes: the identified plant, its provenance in comments.

Each key is preceded by its meaning and unit (``SCHEMA``'s, whole). The header records the
identification in two forms: for a person, each value with its 95 % interval; for
``virco build``, one ``# identified {...}`` line per value (JSON: value, standard deviation,
half-width, unit, source), which :func:`recorded_identification` reads back, so that a build of
the file checks the intervals against the certificate's box as a build from the records does.
"""

from __future__ import annotations

import dataclasses
import json
import textwrap

from .device import SCHEMA, Device
from .estimate import Estimate
from .records import basename

__all__ = ["IDENTIFIED", "RecordedIdentification", "device_file_text", "device_toml",
           "recorded_identification"]

#: Prefix of the header lines that record the identification for ``virco build``.
IDENTIFIED = "# identified "
#: The plant keys an identification sets, in its order.
_PLANT = ("m", "K_v", "K_m", "K_e", "x_u")


def device_toml(device: Device, width: int = 100) -> str:
    """The device as TOML, each key below its meaning and unit as a comment (exact round trip:
    the values as ``repr`` writes them)."""
    lines: list[str] = []
    section = None
    for f in SCHEMA:
        value = device.values[f.name]
        if value is None:  # an optional key without a default (device.serial)
            continue
        if f.section != section:
            lines += ([""] if lines else []) + [f"[{f.section}]"]
            section = f.section
        lines += textwrap.wrap(f"{f.meaning} [{f.unit}]", width, initial_indent="# ",
                               subsequent_indent="# ", break_on_hyphens=False)
        text = f'"{value}"' if isinstance(value, str) else repr(value)
        lines.append(f"{f.key} = {text}")
    return "\n".join(lines) + "\n"


def device_file_text(ident, base: Device, records: dict) -> str:
    """The identified device as a TOML device file, its provenance in comments.

    ``records`` maps a role (``"free response"``, ``"steps"``) to its :class:`Record`. The text
    is deterministic: file names without folders, no date.
    """
    dev = ident.device(base)
    head = ["# EggSense indenter identified by `virco identify` (SI units, eq. (3) of the paper)."]
    head += [f"# {role}: {basename(r.source)} (sha256 {r.sha256})" for role, r in records.items()]
    head += [f"# Sections other than the plant's from: {basename(base.source)}.",
             "# 95 % confidence intervals (linearised least squares):"]
    head += [f"#   {e.format()}" for e in ident.estimates]
    head += ["# Camera noise seen in the free response (set [force] sigma_camera to use it):",
             f"#   {ident.sigma_camera.format()}"]
    head += [f"# warning: {w}" for w in ident.warnings]
    head += ["# The identification as virco build reads it back (do not edit; a plant value",
             "# changed below no longer matches it, and the build refuses the file):"]
    head += [IDENTIFIED + json.dumps({"name": e.name, "value": e.value, "std": e.std,
                                      "half_width": e.half_width, "unit": e.unit,
                                      "source": e.source}, allow_nan=False)
             for e in ident.estimates]
    return "\n".join(head) + "\n\n" + device_toml(dev)


@dataclasses.dataclass(frozen=True)
class RecordedIdentification:
    """The identification a device file's header records (:func:`recorded_identification`):
    the plant's estimates, without the fits' residuals, which stay with the records."""

    m: Estimate
    K_v: Estimate
    K_m: Estimate
    K_e: Estimate
    x_u: Estimate
    source: str

    @property
    def estimates(self) -> tuple[Estimate, ...]:
        return (self.m, self.K_v, self.K_m, self.K_e, self.x_u)

    def to_json(self) -> dict:
        out: dict = {e.name: e.to_json() for e in self.estimates}
        out["recorded_in"] = self.source
        return out


def recorded_identification(text: str, device: Device) -> RecordedIdentification | None:
    """The identification recorded in a device file's header, or None if it records none.

    Raises
    ------
    ValueError
        A recorded line is not what :func:`device_file_text` writes, or a plant value of the
        file is not the identified one (the intervals would not be this value's).
    """
    found: dict[str, Estimate] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.startswith(IDENTIFIED):
            continue
        where = f"{device.source}, line {number}"
        try:
            row = json.loads(line[len(IDENTIFIED):])
            e = Estimate(name=str(row["name"]), value=float(row["value"]), std=float(row["std"]),
                         half_width=float(row["half_width"]), unit=str(row["unit"]),
                         source=str(row["source"]))
        except (ValueError, KeyError, TypeError):
            raise ValueError(f"{where}: not an identification line as virco identify writes "
                             f"it ({IDENTIFIED.strip()} {{\"name\": ..., \"value\": ...}})"
                             ) from None
        if e.name not in _PLANT or e.name in found:
            raise ValueError(f"{where}: identified {e.name!r}: expected each of "
                             f"{', '.join(_PLANT)} once")
        if e.value != device.values[f"plant.{e.name}"]:
            raise ValueError(f"{where}: plant.{e.name} = {device.values[f'plant.{e.name}']!r} "
                             f"in the file, but the identification recorded above it found "
                             f"{e.value!r}: its interval is not this value's (identify again, "
                             f"or remove the '{IDENTIFIED.strip()}' lines)")
        found[e.name] = e
    if not found:
        return None
    missing = [p for p in _PLANT if p not in found]
    if missing:
        raise ValueError(f"{device.source}: the recorded identification lacks "
                         f"{', '.join(missing)} (expected each of {', '.join(_PLANT)})")
    return RecordedIdentification(**{p: found[p] for p in _PLANT}, source=device.source)
