"""virco from Python: the toolchain's steps as functions returning small data objects.

Everything here is reached as ``virco.NAME`` and imported on first use (``import virco`` alone
loads none of numpy, scipy or CasADi). Units are SI throughout, named by the paper's symbols.

* ``load_device(path=None)``: a device file (default: the paper's Table I) -> :class:`Device`
* ``certify(device)``: what ``virco generate`` proves, as data -> :class:`Certification`
* ``generate(device, out=None)``: render (and with ``out`` write) the firmware folder
* ``Firmware(folder)``: a generated folder, built with the host C compiler, run via ctypes
* ``firmware_device(fw)``: the device a firmware was generated for (its ``design.json``)
* ``simulate(target, scenario)``: one of the paper's experiments -> :class:`Simulation`
* ``identify(free, mass, ...)``: the plant from recorded experiments -> ``Identification``
"""

from __future__ import annotations

import dataclasses
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

from .codegen.config import CoreConfig, FirmwareConfig
from .design.device import Device, DeviceError, default_device_path
from .design.device import load_device as _load_device_file
from .harness.runners.firmware import Firmware

__all__ = ["Device", "DeviceError", "Firmware", "Certification", "Simulation", "load_device",
           "certify", "generate", "simulate", "identify", "firmware_device"]


def load_device(path: str | Path | None = None) -> Device:
    """Read and validate a device file; ``None`` is the default device (the paper's Table I).

    Raises
    ------
    DeviceError
        Naming the file, the key, the value and the rule or plausible range broken.
    """
    return _load_device_file(default_device_path() if path is None else path)


@dataclasses.dataclass(frozen=True)
class Certification:
    """What ``virco generate`` proves before it writes, for one device.

    ``passed`` when both the robust-stability certificate and the hold check pass; ``reason``
    is the one-line refusal otherwise. ``certificate`` and ``hold`` hold the full results
    (:class:`virco.design.certificate.Certificate`, :class:`virco.design.hold.HoldResult`;
    ``hold`` is None when the certificate already refused).
    """

    passed: bool
    worst_spectral_radius: float
    bound: float
    reason: str
    certificate: Any
    hold: Any  # HoldResult, or None when the certificate refused

    def __repr__(self) -> str:
        rho = f"worst spectral radius {self.worst_spectral_radius:.6f} (bound {self.bound:.6f})"
        if self.passed:
            return f"Certification(passed: {rho}; {self.hold.summary().split(';')[0]})"
        return f"Certification(refused: {self.reason})"


def certify(device: Device) -> Certification:
    """Run the certificate and the hold check on a device; never raises for a refusal."""
    from .design.control_law import make_control_law
    from .design.certificate import CertificateError, certify as _certify
    from .design.hold import hold_check
    from .design.synthesis import make_design

    design = make_design(device)
    cert = _certify(design)
    hold = None
    reason = "" if cert.passed else str(CertificateError(cert))
    if cert.passed:
        hold = hold_check(design, make_control_law(design))
        reason = hold.refusal()
    return Certification(passed=hold is not None and hold.passed,  # hold: when cert passed
                         worst_spectral_radius=cert.worst_rho, bound=cert.bound, reason=reason,
                         certificate=cert, hold=hold)


def generate(device: Device | None = None, out: str | Path | None = None, real: str = "double",
             controller: str = "virco"):
    """The firmware folder of a device (default: Table I), rendered in memory, and written to
    ``out`` when given (replacing only an earlier virco output there).

    Returns
    -------
    GeneratedFolder
        ``files`` (name -> text), ``design_json``, ``assurance``; ``folder`` is ``out``.

    Raises
    ------
    CertificateError, HoldError
        The design is refused (nothing is written).
    """
    from .codegen.generate import render, write_folder

    device = load_device() if device is None else device
    folder = render(device, FirmwareConfig(core=CoreConfig(real=real), controller=controller),
                    command="virco.generate(...)")
    if out is not None:
        write_folder(folder, out)
    return folder


@dataclasses.dataclass(frozen=True)
class Simulation:
    """One scenario run: its figures (SI units) and, for the stiffness-sweep, one row per run.

    ``trace`` holds the trajectories (dict of arrays: ``t``, ``x_true``, ``x_ref``, ``i``, ...);
    ``firmware`` the folder run, ``device`` the device simulated.
    """

    scenario: str
    figures: dict
    rows: list
    firmware: str
    device: Device
    trace: dict

    @property
    def lost(self) -> bool:
        return bool(self.figures.get("lost", False))

    def __repr__(self) -> str:
        f = self.figures
        parts = [f"{k} = {f[k] * 1e6:.4f} µm" for k in ("rms_error", "max_error") if k in f]
        if "peak_current" in f:
            parts.append(f"peak current {f['peak_current']:.4f} A")
        parts.append("LOST" if self.lost else "held")
        return f"Simulation({self.scenario!r} on {self.firmware}: {', '.join(parts)})"


def simulate(target, scenario: str = "load-unload", *, device: Device | None = None,
             noise: float = 0.05e-6, latency: int = 0, seed: int = 0, **options) -> Simulation:
    """Run one of the paper's experiments (``virco simulate``) on a firmware.

    Parameters
    ----------
    target : Firmware, path, GeneratedFolder or Device
        A loaded firmware, a generated folder, or a device to generate one for (in a
        temporary folder).
    scenario : str
        ``load-unload`` (default), ``free-response``, ``force-indentation``, ``contact-loss``
        or ``stiffness-sweep``.
    device : Device, optional
        The simulated plant; default the firmware's own device (from its ``design.json``).
        Another device is a plant-mismatch study.
    noise, latency, seed
        The camera: tracking noise RMS [m], latency [frames], noise seed.
    **options
        The scenario's own (``K_Oo``, ``model``, ``hold``, ``stiffnesses``, ...; see
        :mod:`virco.harness.experiments.scenarios`).
    """
    from .codegen.generate import GeneratedFolder
    from .harness.world.camera import Camera
    from .harness.experiments.scenarios import SCENARIOS

    if scenario not in SCENARIOS:
        raise ValueError(f"scenario {scenario!r}: must be one of {', '.join(SCENARIOS)}")
    if isinstance(target, (Device, GeneratedFolder)):
        with tempfile.TemporaryDirectory(prefix="virco-api-") as work:
            out = Path(work) / "firmware"
            if isinstance(target, Device):
                generate(target, out)
            else:
                from .codegen.generate import write_folder
                write_folder(target, out)
            fw = Firmware(out)
    else:
        fw = target if isinstance(target, Firmware) else Firmware(target)
    dev = firmware_device(fw) if device is None else device
    camera = Camera(Ts=dev.Ts, noise_rms=noise, latency=latency, seed=seed)
    run = cast(Callable[..., Any], SCENARIOS[scenario])  # each scenario has its own options
    res = run(fw, dev, camera=camera, **options)
    return Simulation(scenario=scenario, figures=dict(res.figures), rows=list(res.rows),
                      firmware=fw.folder.name, device=dev, trace=res.trace)


def firmware_device(firmware) -> Device:
    """The device a firmware (a :class:`Firmware` or a generated folder's path) was generated
    for, from its ``design.json``: plant, tuning, thresholds, certificate."""
    import json

    from .codegen.generate import device_of

    if isinstance(firmware, Firmware):
        return device_of(firmware.design, str(firmware.folder / "design.json"))
    path = Path(firmware) / "design.json"
    return device_of(json.loads(path.read_text(encoding="utf-8")), str(path))


def identify(free_response, mass: float, steps=None, x_u: float | None = None,
             base: str | Path | None = None, name: str = "identified"):
    """Identify the plant from record files (``virco identify``).

    Returns
    -------
    (Identification, Device)
        The values with their 95 % intervals, and the device (``base``'s other sections).
    """
    from .design.device import check_value, field
    from .design.identification import identify_files

    check_value(field("m"), float(mass), "mass")
    ident, device, _, _ = identify_files(free_response, mass, steps, x_u, base, name=name)
    return ident, device
