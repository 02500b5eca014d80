"""Make the example records of ``examples/``: a simulated indenter, serial SN0042, recorded as
the factory would (``python examples/make_records.py`` from a checkout rewrites them).

The "true" plant of SN0042 is :data:`TRUTH` (the paper's Table I with other magnets, coils and
mass); ``virco identify`` on the two records should find it within its 95 % intervals. The
records are raw camera data of the simulated indenter
(:mod:`virco.harness.experiments.simulated_records`): the paper's tracker (0.5 µm pixels,
0.05 µm RMS sub-pixel noise), seeded, so the files are the same on every run.
"""

from __future__ import annotations

from pathlib import Path

from virco.design.device import default_device_path, load_device
from virco.design.records import write_record
from virco.harness.experiments.simulated_records import (free_response_record,
                                                         pixel_camera, steps_record)

#: The simulated indenter's true plant [SI]: mass from the balance, and what identify must find.
TRUTH = {"m": 8.1e-6, "K_v": 7.6e-5, "K_m": -1.02e-3, "K_e": 3.61e-7, "x_u": 12.5e-6}

HERE = Path(__file__).resolve().parent


def main(folder: Path = HERE) -> None:
    """Write ``SN0042_free.csv`` and ``SN0042_steps.csv`` into ``folder``."""
    device = load_device(default_device_path()).with_overrides(**TRUTH)
    t, x, _ = free_response_record(device, pixel_camera(seed=42))
    write_record(folder / "SN0042_free.csv", t, x)
    write_record(folder / "SN0042_steps.csv", *steps_record(device, pixel_camera(seed=1042),
                                                            currents=(0.1, -0.1)))


if __name__ == "__main__":
    main()
