"""virco: the toolchain that turns the VIRCO control design of EggSense into coil-driver firmware.

From Python (SI units; see :mod:`virco.api` and the README):

>>> import virco
>>> virco.load_device().w0
140.0

``load_device``, ``certify``, ``generate``, ``Firmware``, ``simulate``, ``identify``, ``Device``
and ``DeviceError`` are imported on first use, so that ``import virco`` stays cheap.
"""

__version__ = "0.1.0"

#: The public API, all from :mod:`virco.api`, imported on first access.
_API = ("load_device", "certify", "generate", "Firmware", "simulate", "identify",
        "firmware_device", "Device", "DeviceError", "Certification", "Simulation")

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(".api", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
