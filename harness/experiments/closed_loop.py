"""Closed loop of a controller (reference or generated C) with the simulated instrument.

Sample k at t_k = k*Ts: the camera reads the plant, the controller computes i_k, the driver
turns it into a coil current held while the plant advances Ts.
"""

from __future__ import annotations

import numpy as np

from ..world.camera import Camera, CoilDriver

__all__ = ["run_closed_loop", "run_compiled", "load_unload_reference"]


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


#: Camera attributes the compiled loop reproduces; any other attribute must be off (falsy), or
#: the run stays in Python: a camera feature the C does not model is never dropped.
CAMERA_ATTRIBUTES = frozenset({"Ts", "pixel", "noise_rms", "quantum", "latency", "seed", "noise",
                               "_frames", "_k", "_last"})
# (``_k`` and ``_last``, the frame count and the last reading, serve the camera's injected faults;
# with no fault (``faults`` empty) they do not change a reading, and the run below leaves them as
# the Python loop does.)


def _plant_numbers(plant) -> dict | None:
    """The true indenter and its oocyte as numbers, or None for what the C plant lacks."""
    from ..world.oocyte import ElasticOocyte, HertzOocyte, ViscoelasticOocyte
    from ..world.plant import Indenter

    oo = getattr(plant, "oocyte", None)
    if type(plant) is not Indenter or oo is None:
        return None
    out = {k: getattr(plant, k) for k in ("m", "K_v", "K_m", "K_e", "x_u")}
    out.update(x0=plant.x, v0=plant.v, x_c=oo.x_c)
    if type(oo) is ElasticOocyte:
        out.update(model="elastic", k=oo.K_Oo)
    elif type(oo) is HertzOocyte:
        out.update(model="hertz", k=oo.k_H)
    elif type(oo) is ViscoelasticOocyte and oo.state.size:
        out.update(model="viscoelastic", k=oo.k_inf, k1=oo.k_1, tau=oo.tau, u0=oo.state[0])
    else:
        return None
    return out


def _plain(camera) -> bool:
    extra = [v for k, v in vars(camera).items() if k not in CAMERA_ATTRIBUTES]
    return type(camera) is Camera and not any(extra) and not camera._frames


def run_compiled(controller, plant, x_ref, camera: Camera | None = None,
                 Ts: float | None = None, surface=None, x_min: float = -np.inf,
                 x_max: float = np.inf, chunk: int = 0) -> dict | None:
    """:func:`run_closed_loop` (no coil driver) in one compiled call, or None.

    The controller runs the loop itself when it can (``controller.run_compiled``: the generated
    firmware of :class:`~virco.harness.runners.firmware.Firmware` against the C plant of
    ``harness/runners/c/virco_batch.c``, elastic exact, Hertz and viscoelastic by RK4 with contact
    location, within ``tests/test_compiled_scenarios.py``'s tolerance of
    :class:`~virco.harness.world.plant.Indenter`). The camera's readings are its own: the C takes
    its draws (:class:`~virco.harness.world.elementary.Gaussian`). Afterwards the plant and the
    camera are where :func:`run_closed_loop` leaves them (the controller object is not stepped:
    the compiled run has its own state).

    Parameters
    ----------
    surface : array_like, optional
        The oocyte surface ``x_c`` during each sample [m] (``on_sample`` moving it); default
        fixed.
    x_min, x_max, chunk
        End the run after a chunk of ``chunk`` samples (0: never) that leaves the indenter
        outside [x_min, x_max], as a scenario run in chunks does.

    Returns
    -------
    dict or None
        The records of :func:`run_closed_loop` plus ``x_c``, the surface during each sample;
        None when the controller, plant or camera is one the compiled loop does not reproduce
        (then run :func:`run_closed_loop`).
    """
    run = getattr(controller, "run_compiled", None)
    numbers = _plant_numbers(plant)
    if run is None or numbers is None or (camera is not None and not _plain(camera)):
        return None
    x_ref = np.asarray(x_ref, dtype=float).ravel()
    n = x_ref.size
    if camera is None:
        camera = Camera.ideal(plant.Ts if Ts is None else Ts)
    Ts = camera.Ts if Ts is None else float(Ts)
    numbers.update(noise_rms=camera.noise_rms, latency=camera.latency,
                   quantum=camera.quantum or 0.0)
    state = camera.noise.state
    noise = camera.noise.draws(n) if camera.noise_rms > 0.0 else None
    if surface is not None:
        surface = np.asarray(surface, dtype=float).ravel()
    rec = run(numbers, x_ref, Ts, noise, surface, x_min, x_max, chunk)
    if rec is None:
        camera.noise.restore(state)
        return None
    done = rec["x_true"].size
    # Leave the camera as the Python loop would: the draws of `done` exposures taken, and the
    # last latency + 1 exposures in its buffer (taken again by the camera itself).
    camera.noise.restore(state)
    keep = min(done, camera.latency + 1)
    if camera.noise_rms > 0.0:
        camera.noise.draws(done - keep)
    camera._k += done - keep
    for x in rec["x_true"][done - keep:]:
        camera.measure(x)
    # The plant's clock, added up step by step as Indenter.step does; a loop run in chunks
    # restarts its sample times k*Ts from the clock at each chunk.
    t = np.empty(done)
    step = chunk if chunk > 0 else max(done, 1)
    for start in range(0, done, step):
        stop = min(start + step, done)
        t[start:stop] = plant.t + np.arange(stop - start) * Ts
        for _ in range(stop - start):
            plant.t += Ts
    plant.x, plant.v = float(rec["end"]["x"]), float(rec["end"]["v"])
    if plant.oocyte.state.size:
        plant.oocyte.state = np.array([rec["end"]["u"]])
    x_c = np.full(done, plant.oocyte.x_c) if surface is None else surface[:done].copy()
    if surface is not None and done:
        plant.oocyte.x_c = float(surface[done - 1])
    return {"t": t, "x_true": rec["x_true"], "x_meas": rec["x_meas"], "x_ref": rec["x_ref"],
            "i": rec["i"], "i_coil": rec["i"].copy(), "force_true": rec["force_true"],
            "force_estimate": rec["force_estimate"],
            "position_estimate": rec["position_estimate"],
            "virtual_input": rec["virtual_input"],
            **({"force_eslkf": rec["force_eslkf"]}
               if getattr(controller, "force_eslkf", None) is not None else {}),
            "status": rec["status"],
            "in_contact": rec["in_contact"], "x_c": x_c}
