"""The device file ``virco identify`` writes: the identified plant, its provenance in comments."""

from __future__ import annotations

from .device import Device
from .records import basename

__all__ = ["device_file_text"]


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
    head += [f"# warning: {w}" for w in ident.warnings]
    return "\n".join(head) + "\n\n" + dev.to_toml()
