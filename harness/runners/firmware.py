"""Build a generated firmware folder with the system C compiler and drive it through ctypes.

:class:`Firmware` mirrors the C ABI one method per function, with the same methods as
:class:`virco.harness.reference.ReferenceController`, so the closed loop can run either.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["BuildError", "build_shared", "Firmware", "HOST_FLAGS", "WARNING_FLAGS"]

_HARNESS_C = Path(__file__).with_name("c") / "virco_harness.c"

#: The build docs/firmware.md promises works: ``cc -std=c99 -O2 -shared -fPIC DIR/*.c -lm``,
#: with products and sums never fused into one rounding (``-ffp-contract=off``: a compiler for
#: a processor with FMA, as on every 64-bit ARM, fuses them by default), so that a simulation
#: gives the same bits on every machine.
HOST_FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-shared", "-fPIC")
#: Warnings the generated code must be clean under, as errors.
WARNING_FLAGS = ("-Wall", "-Wextra", "-Werror", "-pedantic")


class BuildError(RuntimeError):
    """The C compiler rejected the generated code; the message holds its diagnostics (the
    command, then everything the compiler wrote)."""

    def summary(self) -> str:
        """One line: the compiler's first error (file, line, column and what), or its first
        line of output when it names none."""
        lines = str(self).splitlines()[1:]
        first = next((line for line in lines if re.search(r":\d+(:\d+)?: (fatal )?error: ",
                                                          line)), None)
        if first is None:
            first = next((line for line in lines if line.strip()), "no diagnostics")
            return f"the C compiler failed: {first.strip()}"
        more = sum(1 for line in lines if re.search(r": (fatal )?error: ", line)) - 1
        return (f"does not compile: {first.strip()}"
                + (f" (and {more} more error{'s' if more > 1 else ''})" if more > 0 else ""))


#: The fresh private cache of this process, when the usual one cannot be trusted.
_fallback: Path | None = None


def _private(path: Path) -> bool:
    """Whether ``path`` is a folder of this user alone: not a link, owned by this user, no
    permission for the group or others (what is in it then came from this user's processes)."""
    try:
        st = os.lstat(path)
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o077


def _cache_dir() -> Path:
    """The folder of compiled libraries: ``$VIRCO_BUILD_CACHE``, or one per user in the
    temporary folder (``virco-build-cache-UID``), made with mode 0700.

    The folder is used only if it is this user's alone (:func:`_private`): a folder another user
    made at that name, or one others may write in, could hold a library planted to be loaded.
    Then this process makes a fresh private folder of its own instead (removed at exit), and
    never loads from the other.
    """
    global _fallback
    base = os.environ.get("VIRCO_BUILD_CACHE")
    path = Path(base) if base else Path(tempfile.gettempdir()) / f"virco-build-cache-{os.getuid()}"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    except OSError:
        pass  # not ours to make: the fallback below
    if _private(path):
        return path
    if _fallback is None or not _private(_fallback):
        _fallback = Path(tempfile.mkdtemp(prefix="virco-build-cache-"))  # mode 0700
        atexit.register(shutil.rmtree, _fallback, True)
    return _fallback


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cached(lib: Path) -> bool:
    """A cached library is used only as this user's regular file whose bytes have the hash
    recorded beside it when it was compiled (a truncated or replaced file is compiled anew)."""
    record = lib.with_name(lib.name + ".sha256")
    try:
        st = os.lstat(lib)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o022:
            return False
        return record.read_text(encoding="ascii").strip() == _sha256(lib)
    except (OSError, UnicodeDecodeError):
        return False


def build_shared(folder: str | Path, extra_sources: tuple[Path, ...] = (_HARNESS_C,),
                 flags: tuple[str, ...] = HOST_FLAGS + WARNING_FLAGS,
                 compiler: str | None = None) -> Path:
    """Compile ``folder/*.c`` (plus ``extra_sources``) into a shared library, cached by content.

    Returns the path of the library. The cache key covers every source byte, the flags and the
    compiler, so a stale library is never loaded; the cache is this user's alone
    (:func:`_cache_dir`), and a library in it is used only if its bytes have the hash recorded
    when it was compiled.
    """
    folder = Path(folder)
    compiler = compiler or os.environ.get("CC", "cc")
    sources = sorted(folder.glob("*.c")) + list(extra_sources)
    if not any(p.parent == folder for p in sources):
        raise BuildError(f"{folder}: no .c files to build")
    key = hashlib.sha256()
    for part in [compiler, *flags]:
        key.update(part.encode() + b"\0")
    # The headers of the folder and of the extra sources' folders (virco_elementary.h).
    headers = sorted({h for d in {folder, *(p.parent for p in extra_sources)}
                      for h in Path(d).glob("*.h")})
    for path in sources + headers:
        key.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    lib = _cache_dir() / f"virco-{key.hexdigest()[:24]}.so"
    if _cached(lib):
        return lib
    tmp = lib.with_suffix(f".{os.getpid()}.tmp")
    cmd = [compiler, *flags, "-I", str(folder), *map(str, sources), "-o", str(tmp), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)}\n{proc.stderr}")
    record = lib.with_name(f"{lib.name}.sha256.{os.getpid()}.tmp")
    record.write_text(_sha256(tmp) + "\n", encoding="ascii")
    os.replace(tmp, lib)
    os.replace(record, lib.with_name(lib.name + ".sha256"))
    return lib


class Firmware:
    """A generated controller loaded with ctypes.

    Parameters
    ----------
    folder : path
        A folder written by ``virco generate``.
    library : path, optional
        An already built library of that folder (default: :func:`build_shared`).
    """

    def __init__(self, folder: str | Path, library: str | Path | None = None):
        self.folder = Path(folder)
        self.design = json.loads((self.folder / "design.json").read_text())
        self.real = self.design["real"]
        real = ctypes.c_double if self.real == "double" else ctypes.c_float
        self._np_real = np.float64 if self.real == "double" else np.float32
        self.library = Path(library) if library else build_shared(self.folder)
        lib = ctypes.CDLL(str(self.library))
        self._lib = lib

        state = ctypes.c_void_p
        lib.virco_size.argtypes = []
        lib.virco_size.restype = ctypes.c_size_t
        lib.virco_init.argtypes = [state, real]
        lib.virco_init.restype = None
        lib.virco_step.argtypes = [state, real, real]
        lib.virco_step.restype = real
        for name in ("virco_virtual_input", "virco_position_estimate", "virco_force_estimate",
                     "virco_force_eslkf"):
            getattr(lib, name).argtypes = [state]
            getattr(lib, name).restype = real
        lib.virco_status.argtypes = [state]
        lib.virco_status.restype = ctypes.c_uint32
        rp = np.ctypeslib.ndpointer(self._np_real, flags="C_CONTIGUOUS")
        up = np.ctypeslib.ndpointer(np.uint32, flags="C_CONTIGUOUS")
        lib.virco_harness_run.argtypes = [state, ctypes.c_size_t, rp, rp, rp, rp, rp, rp, rp, up]
        lib.virco_harness_run.restype = None

        self._state = ctypes.create_string_buffer(lib.virco_size())
        self._ptr = ctypes.cast(self._state, ctypes.c_void_p)
        # struct virco { virco_real_t xs[n]; int32_t ns[m]; uint32_t status; } (ns only when
        # the law has an integer state; plus padding for double).
        self._n_xs = len(self.design["state"])
        self._n_ns = len(self.design.get("int_state", []))
        self._ns_offset = self._n_xs * np.dtype(self._np_real).itemsize

    def __repr__(self) -> str:
        dev = self.design.get("device", {})
        w0 = dev.get("observer", {}).get("w0")
        return (f"Firmware({str(self.folder)!r}: {self.design.get('controller', 'virco')}, "
                f"{self.real}, device {dev.get('name')!r}, w0 = {w0!r} rad/s)")

    def state(self) -> np.ndarray:
        """The internal (scaled) state vector ``xs``: for white-box tests only."""
        raw = np.frombuffer(self._state, dtype=self._np_real, count=self._n_xs)
        return raw.astype(np.float64)

    def set_state(self, xs) -> None:
        """Overwrite the internal state vector (white-box tests: start from any state)."""
        view = np.frombuffer(self._state, dtype=self._np_real, count=self._n_xs)
        view[:] = np.asarray(xs, dtype=self._np_real)

    def int_state(self) -> np.ndarray:
        """The integer state vector ``ns`` (counts and flags): for white-box tests only."""
        return np.frombuffer(self._state, dtype=np.int32, count=self._n_ns,
                             offset=self._ns_offset).astype(np.int64)

    def set_int_state(self, ns) -> None:
        """Overwrite the integer state vector (white-box tests)."""
        view = np.frombuffer(self._state, dtype=np.int32, count=self._n_ns,
                             offset=self._ns_offset)
        view[:] = np.asarray(ns, dtype=np.int32)

    def size(self) -> int:
        return int(self._lib.virco_size())

    def init(self, x_meas: float) -> None:
        self._lib.virco_init(self._ptr, x_meas)

    def step(self, x_meas: float, x_ref: float) -> float:
        return float(self._lib.virco_step(self._ptr, x_meas, x_ref))

    def virtual_input(self) -> float:
        return float(self._lib.virco_virtual_input(self._ptr))

    def position_estimate(self) -> float:
        return float(self._lib.virco_position_estimate(self._ptr))

    def force_estimate(self) -> float:
        return float(self._lib.virco_force_estimate(self._ptr))

    def force_eslkf(self) -> float:
        return float(self._lib.virco_force_eslkf(self._ptr))

    def status(self) -> int:
        return int(self._lib.virco_status(self._ptr))

    def run_compiled(self, plant: dict, x_ref, Ts: float, noise=None, x_c=None,
                     x_min: float = -np.inf, x_max: float = np.inf, chunk: int = 0):
        """This controller's closed loop on the C plant, in one call (``harness/runners/batch.py``).

        ``plant``: the true indenter, oocyte and camera as numbers (:func:`batch.trial`);
        ``noise``, ``x_c``, ``x_min``, ``x_max``, ``chunk`` as for
        :meth:`batch.BatchLibrary.scenario`. The run has its own controller state: this object's
        is not stepped. Returns None when the C does not model the plant, or when this object
        loads another build of its folder than the default one (a sanitizer build, say): the
        compiled loop would not run the code this object runs.
        """
        from . import batch  # batch builds on this module

        if self.library != build_shared(self.folder):
            return None
        return batch.run_scenario(self.folder, plant, x_ref, Ts, noise, x_c, x_min, x_max, chunk)

    def run(self, x_meas, x_ref) -> dict[str, np.ndarray]:
        """Step a whole open-loop trajectory in one C call (after the caller's :meth:`init`).

        Entry k of each estimate is the accessor's value right after step k.
        """
        xm = np.ascontiguousarray(x_meas, dtype=self._np_real)
        xr = np.ascontiguousarray(x_ref, dtype=self._np_real)
        if xm.shape != xr.shape or xm.ndim != 1:
            raise ValueError("x_meas and x_ref must be 1-D arrays of the same length")
        n = xm.size
        out = {k: np.empty(n, self._np_real)
               for k in ("i", "virtual_input", "position_estimate", "force_estimate",
                         "force_eslkf")}
        status = np.empty(n, np.uint32)
        self._lib.virco_harness_run(self._ptr, n, xm, xr, out["i"], out["virtual_input"],
                                    out["position_estimate"], out["force_estimate"],
                                    out["force_eslkf"], status)
        out = {k: v.astype(np.float64) for k, v in out.items()}
        out["status"] = status
        return out
