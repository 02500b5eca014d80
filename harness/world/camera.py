"""Sensor and actuator models around the controller: the tracking camera and the coil driver.

Both are seeded and deterministic, and both are ideal with their defaults switched off, so a
test can add one imperfection at a time. The camera's noise is :class:`~.elementary.Gaussian`,
the coil's lag :func:`~.elementary.exp`: the same bits on every machine.
"""

from __future__ import annotations

import collections
import math

from . import elementary as el
from .elementary import Gaussian

__all__ = ["Camera", "CoilDriver", "FAULT_KINDS"]

#: Camera link failures :class:`Camera` can inject.
FAULT_KINDS = ("freeze", "dropout")


class Camera:
    """Microscope camera with pattern tracking, one reading per frame.

    Parameters
    ----------
    Ts : float
        Frame period [s] (the paper: 1 ms).
    pixel : float
        Pixel pitch in the object plane [m] (the paper: 0.5 um/pixel).
    noise_rms : float
        RMS of the sub-pixel tracking noise [m], white and Gaussian (default 0.05 um,
        a tenth of a pixel).
    quantum : None, 'pixel' or float
        Reading resolution: None (continuous sub-pixel estimate), 'pixel' (rounded to the
        pixel grid) or a step [m] (e.g. pixel/10 for a tracker with a finite sub-pixel grid).
        Applied after the noise, as a tracker would.
    latency : int
        Whole frames between exposure and the reading being available (default 0).
    seed : int or None
        Seed of the numpy Generator of the noise.
    faults : sequence of (kind, start, duration), optional
        Failures of the camera link, by frame time ``k*Ts`` [s]: ``'freeze'`` repeats the last
        reading delivered before ``start`` (a hung driver resending its last frame) and
        ``'dropout'`` delivers no reading (NaN, what the host passes to ``virco_step`` when no
        frame arrived), for frames with ``start <= k*Ts < start + duration``.

    Notes
    -----
    With latency L the reading returned at frame k is the exposure of frame k - L; the first
    L frames repeat the first exposure (the camera has nothing older).
    """

    def __init__(self, Ts: float = 1e-3, pixel: float = 0.5e-6, noise_rms: float = 0.05e-6,
                 quantum=None, latency: int = 0, seed: int | None = 0, faults=()):
        if Ts <= 0.0 or pixel <= 0.0 or noise_rms < 0.0:
            raise ValueError("Ts and pixel must be > 0 and noise_rms >= 0")
        if int(latency) != latency or latency < 0:
            raise ValueError(f"latency must be a whole number of frames >= 0, got {latency!r}")
        self.Ts, self.pixel, self.noise_rms = float(Ts), float(pixel), float(noise_rms)
        if quantum == "pixel":
            quantum = self.pixel
        if quantum is not None and not quantum > 0.0:
            raise ValueError(f"quantum must be None, 'pixel' or > 0, got {quantum!r}")
        self.quantum = None if quantum is None else float(quantum)
        self.latency = int(latency)
        self.seed = seed
        self.faults = tuple((str(kind), float(start), float(duration))
                            for kind, start, duration in faults)
        for kind, _, duration in self.faults:
            if kind not in FAULT_KINDS or not duration > 0.0:
                raise ValueError(f"camera fault ({kind!r}, ..., {duration!r}): kind must be one "
                                 f"of {', '.join(FAULT_KINDS)} and duration > 0")
        self.reset()

    @classmethod
    def ideal(cls, Ts: float = 1e-3) -> Camera:
        """No noise, no quantisation, no latency: reads the true position."""
        return cls(Ts=Ts, noise_rms=0.0, quantum=None, latency=0)

    def reset(self, seed: int | None = None) -> None:
        """Forget past frames and restart the noise sequence (from ``seed`` if given)."""
        if seed is not None:
            self.seed = seed
        self.noise = Gaussian(self.seed)
        self._frames: collections.deque = collections.deque(maxlen=self.latency + 1)
        self._k = 0
        self._last = math.nan

    def expose(self, x_true: float) -> float:
        """The tracked position of one exposure, without latency [m]."""
        x = float(x_true)
        if self.noise_rms > 0.0:
            x += self.noise_rms * self.noise.draw()
        if self.quantum is not None:
            x = self.quantum * math.floor(x / self.quantum + 0.5)
        return x

    def measure(self, x_true: float) -> float:
        """Take frame k of the true position x_true [m]; return the reading available now."""
        self._frames.append(self.expose(x_true))
        reading = self._frames[0]
        t = self._k * self.Ts
        self._k += 1
        for kind, start, duration in self.faults:
            if start <= t < start + duration:
                reading = self._last if kind == "freeze" else math.nan
                break
        self._last = reading
        return reading


class CoilDriver:
    """Current amplifier between the controller output and the coils.

    Parameters
    ----------
    i_max : float or None
        Output current limit [A] (None: unlimited; the firmware clamps anyway).
    dac_step : float or None
        DAC resolution [A] (commands are rounded to multiples of it); see also ``dac_bits``.
    dac_bits : int or None
        Alternative to ``dac_step``: a bipolar DAC spanning [-i_max, i_max] with 2**bits codes.
    tau : float
        First-order current lag time constant [s] (0: the coil current follows instantly).
    substeps : int
        With a lag, each sample is split into this many segments, each at the exact mean of the
        exponential over the segment (so the impulse of the coil force per segment is exact).
    i0 : float
        Initial coil current [A].
    """

    def __init__(self, i_max: float | None = None, dac_step: float | None = None,
                 dac_bits: int | None = None, tau: float = 0.0, substeps: int = 10,
                 i0: float = 0.0):
        if dac_bits is not None:
            if i_max is None or dac_step is not None:
                raise ValueError("dac_bits needs i_max and excludes dac_step")
            dac_step = 2.0 * i_max / (2 ** int(dac_bits) - 1)
        if dac_step is not None and not dac_step > 0.0:
            raise ValueError("dac_step must be > 0")
        if tau < 0.0 or substeps < 1:
            raise ValueError("tau must be >= 0 and substeps >= 1")
        self.i_max = None if i_max is None else float(i_max)
        self.dac_step = None if dac_step is None else float(dac_step)
        self.tau = float(tau)
        self.substeps = int(substeps)
        self.current = float(i0)
        self._decays: dict[float, list[float]] = {}

    def command(self, i_cmd: float) -> float:
        """The current the amplifier aims at for a command i_cmd [A] (limit, then DAC)."""
        i = float(i_cmd)
        if self.i_max is not None:
            i = min(max(i, -self.i_max), self.i_max)
        if self.dac_step is not None:
            i = self.dac_step * math.floor(i / self.dac_step + 0.5)
        return i

    def segments(self, i_cmd: float, dt: float) -> list[tuple[float, float]]:
        """Piecewise-constant coil current over one sample: list of (duration [s], current [A])."""
        target = self.command(i_cmd)
        if self.tau == 0.0:
            self.current = target
            return [(dt, target)]
        out = []
        h = dt / self.substeps
        i0 = self.current
        decay = self._decay(dt)
        for j in range(self.substeps):
            a, b = decay[j], decay[j + 1]
            out.append((h, target + (i0 - target) * self.tau * (a - b) / h))
        self.current = target + (i0 - target) * el.exp(-dt / self.tau)
        return out

    def _decay(self, dt: float) -> list[float]:
        """``exp(-j h/tau)``, ``j = 0 .. substeps``, ``h = dt/substeps`` (computed once per
        ``dt``)."""
        cached = self._decays.get(dt)
        if cached is None:
            h = dt / self.substeps
            cached = [el.exp(-j * h / self.tau) for j in range(self.substeps + 1)]
            if len(self._decays) < 8:
                self._decays[dt] = cached
        return cached
