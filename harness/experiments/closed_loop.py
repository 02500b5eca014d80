"""Closed loop of a controller (reference or generated C) with the simulated instrument.

Sample k at t_k = k*Ts: the camera reads the plant, the controller computes i_k, the driver
turns it into a coil current held while the plant advances Ts.
"""

from __future__ import annotations

import numpy as np

from ..world.camera import Camera, CoilDriver

__all__ = ["run_closed_loop", "load_unload_reference"]


def load_unload_reference(x_c: float, Ts: float, approach: float = 2e-6, depth: float = 10e-6,
                          ramp_time: float = 2.0, hold: float = 0.3):
    """The paper's loading/unloading test profile (Fig. 5).

    Hold at ``x_c - approach``; ramp at constant speed ``depth/ramp_time`` to ``x_c + depth``
    (so the ramp lasts ``ramp_time*(approach + depth)/depth``); hold; ramp back out at the same
    speed to ``x_c - approach``; hold.

    Parameters
    ----------
    x_c : float
        Oocyte surface position [m].
    Ts : float
        Sample period [s].
    approach, depth : float
        Start clearance before the surface and indentation depth [m].
    ramp_time : float
        Time to cover ``depth`` at the ramp speed [s].
    hold : float
        Duration of each of the three holds [s].

    Returns
    -------
    t : ndarray
        Sample times k*Ts [s].
    x_ref : ndarray
        Reference positions [m].
    """
    speed = depth / ramp_time
    lo, hi = x_c - approach, x_c + depth
    t_ramp = (hi - lo) / speed
    knots_t = np.cumsum([0.0, hold, t_ramp, hold, t_ramp, hold])
    knots_x = np.array([lo, lo, hi, hi, lo, lo])
    n = int(round(knots_t[-1] / Ts)) + 1
    t = np.arange(n) * Ts
    return t, np.interp(t, knots_t, knots_x)


def run_closed_loop(controller, plant, x_ref, camera: Camera | None = None,
                    driver: CoilDriver | None = None, Ts: float | None = None,
                    on_sample=None, init: bool = True) -> dict:
    """Run a controller against a plant for ``len(x_ref)`` samples.

    Parameters
    ----------
    controller : object
        Methods ``init(x_meas)``, ``step(x_meas, x_ref) -> current``, ``force_estimate()``,
        ``position_estimate()``, ``virtual_input()``, ``status()``: the
        :class:`~virco.harness.reference.ReferenceController` or a ctypes wrapper of the C.
        It is initialised here with the first measurement.
    plant : Indenter
        Advanced in place.
    x_ref : array_like (N,)
        Reference of each sample [m].
    camera : Camera, optional
        Default: ideal (reads the true position).
    driver : CoilDriver, optional
        Default: the coil current is the controller output, held over the sample.
    Ts : float, optional
        Sample period; default the camera's, else the plant's.
    on_sample : callable, optional
        ``on_sample(k, t_k, plant)`` is called before sample k is taken, e.g. to move the
        oocyte surface (``plant.oocyte.x_c = ...``) to model withdrawal and contact loss.
    init : bool
        Initialise the controller with the first measurement (default). False continues a
        controller already running (e.g. a second leg of a scenario).

    Returns
    -------
    dict of ndarray (N,)
        ``t``, ``x_true``, ``force_true`` and ``in_contact`` at t_k (before step k);
        ``x_meas`` the reading used at sample k; ``x_ref``; ``i`` the controller output;
        ``i_coil`` the mean coil current over the sample; ``force_estimate``,
        ``position_estimate``, ``virtual_input``, ``status`` as the accessors return them right
        after step k, i.e. the observer's prediction for t_{k+1}; ``force_eslkf`` likewise
        when the controller has the ES-LKF (a ``force_eslkf()`` accessor).
    """
    x_ref = np.asarray(x_ref, dtype=float).ravel()
    if camera is None:
        camera = Camera.ideal(plant.Ts if Ts is None else Ts)
    if Ts is None:
        Ts = camera.Ts
    n = x_ref.size
    keys = ("t", "x_true", "x_meas", "x_ref", "i", "i_coil", "force_true", "force_estimate",
            "position_estimate", "virtual_input")
    eslkf = getattr(controller, "force_eslkf", None)
    if eslkf is not None:
        keys += ("force_eslkf",)
    out = {k: np.empty(n) for k in keys}
    out["status"] = np.empty(n, dtype=np.uint32)
    out["in_contact"] = np.empty(n, dtype=bool)
    out["x_ref"][:] = x_ref
    t0 = plant.t
    for k in range(n):
        if on_sample is not None:
            on_sample(k, t0 + k * Ts, plant)
        x_true = plant.x
        x_meas = camera.measure(x_true)
        if k == 0 and init:
            controller.init(x_meas)
        out["t"][k] = t0 + k * Ts
        out["x_true"][k] = x_true
        out["x_meas"][k] = x_meas
        out["force_true"][k] = plant.force()
        out["in_contact"][k] = plant.in_contact
        i = controller.step(x_meas, x_ref[k])
        out["i"][k] = i
        out["force_estimate"][k] = controller.force_estimate()
        out["position_estimate"][k] = controller.position_estimate()
        out["virtual_input"][k] = controller.virtual_input()
        if eslkf is not None:
            out["force_eslkf"][k] = eslkf()
        out["status"][k] = controller.status()
        if driver is None:
            plant.step(i, Ts)
            out["i_coil"][k] = i
        else:
            impulse = 0.0
            for h, ic in driver.segments(i, Ts):
                plant.step(ic, h)
                impulse += h * ic
            out["i_coil"][k] = impulse / Ts
    return out
