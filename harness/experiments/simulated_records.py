"""Simulated identification records: what the instrument would record for ``virco identify``.

Both experiments run on the simulated indenter (:class:`~virco.harness.world.plant.Indenter`, the
device's values as the truth) seen through a :class:`~virco.harness.world.camera.Camera` (default:
the
paper's tracker, 0.05 µm RMS sub-pixel noise, readings rounded to the 0.5 µm pixel), with the
independent reference controller (:class:`~virco.harness.reference.ReferenceController`) holding
the indenter where the procedure needs it held. Records are raw camera data: a free response
runs past the firmware's field of view (the readings are not firmware input).

* :func:`free_response_record`: held at ``x_u + offset``, then the controller is switched off and
  the indenter runs away under zero current until it is ``edge`` from ``x_u`` (Fig. 2).
* :func:`steps_record`: held at ``x_u``; for each current of a list, the controller is switched
  off and the current held for ``held`` seconds, then the controller recatches the indenter
  (bumpless, at its reading) and brings it back to ``x_u`` along a ramp.
"""

from __future__ import annotations

import numpy as np

from ..world.camera import Camera
from ..world.plant import Indenter
from ..reference import ReferenceController

__all__ = ["free_response_record", "steps_record", "pixel_camera"]


def pixel_camera(seed: int, Ts: float = 1e-3) -> Camera:
    """The paper's tracker: 0.05 µm RMS noise, rounded to its 0.5 µm pixels, seeded."""
    return Camera(Ts=Ts, quantum="pixel", seed=seed)


#: Shortest run of identical readings the holding controller judges frozen [s]. A tracker that
#: rounds to 0.5 µm pixels shows a still indenter on one pixel for seconds, so its device file
#: sets the frozen-camera detector this long (docs/firmware.md, "Safety envelope").
PIXEL_FREEZE_MIN_RUN = 10.0


def _holding_controller(device) -> ReferenceController:
    return ReferenceController(device.with_overrides(
        freeze_min_run=max(device.freeze_min_run, PIXEL_FREEZE_MIN_RUN)))


def free_response_record(device, camera: Camera, offset: float = 200e-6, edge: float = 2e-3,
                         hold: float = 0.3, current: float = 0.0, max_time: float = 5.0):
    """A free response: ``(t, x, i)`` arrays [s, m, A] from the frame the controller lets go.

    Parameters
    ----------
    device : Device
        The true plant.
    camera : Camera
    offset : float
        Where the controller holds the indenter before the release, from ``x_u`` [m].
    edge : float
        The record ends when the indenter is this far from ``x_u`` [m] (the dish edge).
    hold : float
        Duration of the controlled hold before the release [s].
    current : float
        Current held during the free response [A] (0: the coils are off).
    max_time : float
        Longest free response [s].
    """
    Ts = device.Ts
    ctl = _holding_controller(device)
    x_hold = device.x_u + offset
    plant = Indenter(device, None, x0=x_hold)
    for k in range(int(round(hold / Ts))):
        xm = camera.measure(plant.x)
        if k == 0:
            ctl.init(xm)
        plant.step(ctl.step(xm, x_hold))
    x = []
    while abs(plant.x - device.x_u) < edge and len(x) * Ts < max_time:
        x.append(camera.measure(plant.x))
        plant.step(current)
    t = np.arange(len(x)) * Ts
    return t, np.array(x), np.full(len(x), float(current))


def steps_record(device, camera: Camera, currents=(0.05, -0.05, 0.1, -0.1), held: float = 0.2,
                 hold: float = 0.3, back: float = 0.3):
    """Constant-current steps with controlled recatches: ``(t, x, i)`` arrays [s, m, A].

    ``i`` is the current held from each frame to the next: the controller's output while it
    holds, the step's current while it is off.
    """
    Ts = device.Ts
    ctl = _holding_controller(device)
    plant = Indenter(device, None, x0=device.x_u)
    x, i = [], []
    n_hold, n_held, n_back = (int(round(v / Ts)) for v in (hold, held, back))

    def frame(xm, cur):
        x.append(xm)
        i.append(cur)
        plant.step(cur)

    def controlled(ref):
        for k, r in enumerate(ref):
            xm = camera.measure(plant.x)
            if k == 0:
                ctl.init(xm)  # bumpless: the first current holds the indenter where it is
            frame(xm, ctl.step(xm, r))

    controlled(np.full(n_hold, device.x_u))
    for cur in currents:
        for _ in range(n_held):
            frame(camera.measure(plant.x), float(cur))
        start = plant.x  # the ramp back starts where the indenter has run to
        controlled(np.concatenate([np.linspace(start, device.x_u, n_back),
                                   np.full(n_hold, device.x_u)]))
    return np.arange(len(x)) * Ts, np.array(x), np.array(i)
