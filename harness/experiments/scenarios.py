"""Experiments of the paper as reproducible closed-loop scenarios, with the figures they report.

Each scenario takes a controller (the generated firmware through ctypes, or the reference) and a
device, builds the simulated instrument, runs it and returns a :class:`ScenarioResult`: the
trajectories and a dict of figures in SI units.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..world.camera import Camera
from .closed_loop import load_unload_reference, run_closed_loop, run_compiled
from ...design.free_response import fit_free, fit_free_response
from ...design.records import RecordError, record_from_arrays
from ..world.oocyte import ElasticOocyte, HertzOocyte, Oocyte, ViscoelasticOocyte
from ..world.plant import Indenter
from .stiffness import branches, fit_contact, force_estimate_error

__all__ = ["ScenarioResult", "tracking_figures", "load_unload", "LOST_DISTANCE",
           "SCENARIOS", "OOCYTE_MODELS", "make_oocyte", "indentation_figures", "load_unload_test",
           "free_response", "force_indentation", "contact_loss", "stiffness_sweep",
           "minimum_contact_depth", "camera_faults", "CAMERA_FAULTS", "eslkf_force",
           "force_figures"]

#: A tracking error beyond this means the indenter was lost: on the unstable magnetic spring it
#: then runs away to the dish edge (Fig. 2), which the controller cannot recover from.
LOST_DISTANCE = 20e-6


@dataclasses.dataclass
class ScenarioResult:
    """Trajectories (dict of arrays, see
    :func:`~virco.harness.experiments.closed_loop.run_closed_loop`)
    and figures (name -> SI value)."""

    name: str
    trace: dict
    figures: dict
    #: Scenarios made of several runs (stiffness-sweep): one dict of figures per run.
    rows: list = dataclasses.field(default_factory=list)

    def format(self) -> str:
        """The figures as an aligned text table with engineering units."""
        lines = [f"{self.name}:"]
        for key, value in self.figures.items():
            unit, scale = _UNITS.get(key, ("", 1.0))
            if isinstance(value, (bool, np.bool_)):
                text = "yes" if value else "no"
            elif isinstance(value, str):
                text = value
            else:
                text = f"{value * scale:.4g} {unit}".rstrip()
            lines.append(f"  {key:<28} {text}")
        return "\n".join(lines)


_UNITS = {
    "rms_error": ("µm", 1e6), "max_error": ("µm", 1e6), "peak_current": ("A", 1.0),
    "rms_current": ("A", 1.0), "current_noise": ("mA", 1e3), "max_force": ("nN", 1e9),
    "preload": ("nN", 1e9), "residual_indentation": ("µm", 1e6), "K_Oo": ("N/m", 1.0),
    "saturated_samples": ("", 1.0), "rejected_samples": ("", 1.0),
    "divergence_rate": ("1/s", 1.0), "divergence_rate_ci95": ("1/s", 1.0),
    "divergence_rate_recursion": ("1/s", 1.0),
    "plant_pole": ("1/s", 1.0), "stable_pole": ("1/s", 1.0), "plant_stable_pole": ("1/s", 1.0),
    "rate_relative_error": ("%", 100.0), "K_m_fit": ("N/m", 1.0), "K_v_fit": ("N*s/m", 1.0),
    "time_to_edge": ("s", 1.0), "hold_rms_error": ("µm", 1e6), "x_eq_fit": ("µm", 1e6),
    "force_error_rms": ("nN", 1e9), "force_error_max": ("nN", 1e9),
    "force_error_relative": ("%", 100.0), "hysteresis": ("pJ", 1e12),
    "hysteresis_true": ("pJ", 1e12),
    "stiffness_linear": ("N/m", 1.0), "stiffness_linear_std": ("N/m", 1.0),
    "stiffness_hertz": ("N/m^1.5", 1.0), "stiffness_hertz_std": ("N/m^1.5", 1.0),
    "contact_linear": ("µm", 1e6), "contact_hertz": ("µm", 1e6), "true_contact": ("µm", 1e6),
    "true_linear": ("N/m", 1.0), "true_hertz": ("N/m^1.5", 1.0),
    "away_rms_error": ("µm", 1e6), "away_max_error": ("µm", 1e6),
    "regain_max_error": ("µm", 1e6), "samples_out_of_contact": ("", 1.0),
    "start_depth": ("µm", 1e6),
    "eslkf_error_rms": ("nN", 1e9), "eslkf_error_max": ("nN", 1e9),
    "eslkf_error_relative": ("%", 100.0),
    "stiffness_linear_eslkf": ("N/m", 1.0), "stiffness_linear_eslkf_std": ("N/m", 1.0),
    "stiffness_hertz_eslkf": ("N/m^1.5", 1.0), "stiffness_hertz_eslkf_std": ("N/m^1.5", 1.0),
    "contact_linear_eslkf": ("µm", 1e6), "contact_hertz_eslkf": ("µm", 1e6),
    **{f"{kind}_{n}_{what}": ("µm", 1e6) for kind in ("freeze", "dropout") for n in (1, 2, 3)
       for what in ("peak_error", "error_after_0.5s")},
    **{f"freeze_{n}_detected_after": ("ms", 1e3) for n in (1, 2, 3)},
}


def tracking_figures(trace: dict, device) -> dict:
    """Tracking error, current and status figures of a closed-loop run."""
    err = trace["x_true"] - trace["x_ref"]
    i = trace["i"]
    return {
        "rms_error": float(np.sqrt(np.mean(err**2))),
        "max_error": float(np.max(np.abs(err))),
        "peak_current": float(np.max(np.abs(i))),
        "rms_current": float(np.sqrt(np.mean(i**2))),
        "saturated_samples": int(np.count_nonzero(trace["status"] & 1)),
        "rejected_samples": int(np.count_nonzero(trace["status"] & 2)),
        "lost": bool(np.max(np.abs(err)) > LOST_DISTANCE or not np.all(np.isfinite(err))),
    }


def load_unload(controller, device, K_Oo: float = 0.02, camera: Camera | None = None,
                approach: float = 2e-6, depth: float = 10e-6, ramp_time: float = 2.0,
                hold: float = 0.3) -> ScenarioResult:
    """The paper's loading/unloading test (Fig. 5) on an elastic oocyte.

    The oocyte's surface is at ``x_u`` (where the paper places its dummy oocyte). The indenter
    starts at rest ``approach`` before the surface, out of contact, where free space is
    unstable; it is loaded ``depth`` into the oocyte at ``depth/ramp_time`` and unloaded back out
    of contact at the same speed.

    Parameters
    ----------
    controller : object
        Firmware or reference controller (see :func:`run_closed_loop`).
    device : Device
        The plant's parameters (the plant is the device as identified).
    K_Oo : float
        Oocyte stiffness [N/m].
    camera : Camera, optional
        Default: an ideal camera (the true position every Ts).

    Notes
    -----
    With a noisy or quantising camera the test is run a second time with an ideal camera of the
    same latency; ``current_noise`` is the RMS difference of the two currents, the part of the
    current the camera's errors cause (exact for the linear loop, whatever the noise's colour).
    """
    x_c = device.x_u
    t, x_ref = load_unload_reference(x_c, device.Ts, approach, depth, ramp_time, hold)

    def once(cam):
        plant = Indenter(device, ElasticOocyte(K_Oo, x_c=x_c), x0=x_ref[0])
        return run_closed_loop(controller, plant, x_ref, camera=cam, Ts=device.Ts)

    trace = once(camera)
    noisy = camera is not None and (camera.noise_rms > 0 or camera.quantum is not None)
    if noisy:
        ideal = once(Camera(Ts=camera.Ts, noise_rms=0.0, latency=camera.latency))
        noise = float(np.sqrt(np.mean((trace["i"] - ideal["i"]) ** 2)))
    else:
        noise = 0.0
    figures = {"K_Oo": K_Oo, **tracking_figures(trace, device), "current_noise": noise,
               "max_force": float(np.max(np.abs(trace["force_true"])))}
    return ScenarioResult("load-unload", trace, figures)


# -- the paper's experiments (Section III) ---------------------------------------------------------

# numpy >= 2 renamed trapz; the project supports numpy 1.26.
_trapezoid = getattr(np, "trapezoid", None) or np.trapz

#: Oocyte contact laws of the scenarios (:func:`make_oocyte`).
OOCYTE_MODELS = ("elastic", "hertz", "viscoelastic")

#: Relaxation time of the scenarios' viscoelastic oocyte [s] (harness/world/oocyte.py's default).
VISCO_TAU = 0.3

#: Samples per chunk of a run: a run stops early once the indenter has left the field of view.
_CHUNK = 100


def make_oocyte(model: str, K_Oo: float, x_c: float, depth: float = 10e-6) -> Oocyte:
    """An oocyte of stiffness ``K_Oo`` [N/m] as seen by a test of indentation ``depth`` [m].

    * ``'elastic'``: the paper's dummy, ``F = -K_Oo d``.
    * ``'hertz'``: ``k_H = K_Oo / sqrt(depth)``, so its secant stiffness F/d at full depth is
      ``K_Oo`` (its tangent stiffness there is 1.5 K_Oo).
    * ``'viscoelastic'``: standard linear solid with ``k_inf = k_1 = K_Oo/2`` and
      ``tau = VISCO_TAU``: instantaneous stiffness ``K_Oo``, relaxed stiffness ``K_Oo/2``.
    """
    if model == "elastic":
        return ElasticOocyte(K_Oo, x_c)
    if model == "hertz":
        return HertzOocyte(K_Oo / np.sqrt(depth), x_c)
    if model == "viscoelastic":
        return ViscoelasticOocyte(0.5 * K_Oo, 0.5 * K_Oo, VISCO_TAU, x_c)
    raise ValueError(f"oocyte model must be one of {', '.join(OOCYTE_MODELS)}, got {model!r}")


class _Off:
    """The controller switched off: zero current (the free response of Fig. 2)."""

    def init(self, x_meas):
        pass

    def step(self, x_meas, x_ref):
        return 0.0

    def force_estimate(self):
        return 0.0

    def force_eslkf(self):
        return 0.0

    def position_estimate(self):
        return float("nan")

    def virtual_input(self):
        return 0.0

    def status(self):
        return 0


def _concat(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _run_chunked(controller, plant, x_ref, camera, device, driver=None, on_sample=None,
                 stop=None) -> dict:
    """run_closed_loop in chunks; stops early when ``stop(plant)`` or the indenter has left
    the field of view (the camera has lost it: the run is over, as on the instrument)."""
    x_ref = np.asarray(x_ref, float)
    parts = []
    for start in range(0, x_ref.size, _CHUNK):
        def hook(k, t, pl, start=start):
            if on_sample is not None:
                on_sample(start + k, t, pl)
        parts.append(run_closed_loop(controller, plant, x_ref[start:start + _CHUNK],
                                     camera=camera, driver=driver, Ts=device.Ts,
                                     on_sample=hook, init=start == 0))
        if not device.x_min <= plant.x <= device.x_max or (stop is not None and stop(plant)):
            break
    return _concat(parts)


def _noisy(camera: Camera | None) -> bool:
    return camera is not None and (camera.noise_rms > 0 or camera.quantum is not None)


def _ideal_like(camera: Camera) -> Camera:
    return Camera(Ts=camera.Ts, noise_rms=0.0, latency=camera.latency)


#: Run scenarios in C where the controller, plant and camera allow it
#: (:func:`~virco.harness.experiments.closed_loop.run_compiled`); False: the Python closed loop.
COMPILED = True


def _run(controller, device, make_plant, x_ref, camera, driver_factory=None, surface=None,
         compiled=None):
    """One test, and again with an ideal camera when the camera is not ideal.

    ``surface``: the oocyte's surface during each sample (default fixed). ``compiled``: run in
    C when possible (default :data:`COMPILED`), else with the Python closed loop.

    Returns the trace (with ``x_c``, the oocyte's rest surface, and ``indentation``, the tip's
    depth past it while in contact, per sample) and the current noise: the RMS difference of the
    two currents, the part of the current the camera's errors cause.
    """
    compiled = COMPILED if compiled is None else compiled

    def once(cam):
        if cam is not None:
            cam.reset()  # every run from the camera's seed: scenarios are reproducible
        plant = make_plant()
        driver = driver_factory() if driver_factory is not None else None
        tr = None
        if compiled and driver is None:
            tr = run_compiled(controller, plant, x_ref, cam, device.Ts, surface,
                              device.x_min, device.x_max, _CHUNK)
        if tr is None:
            x_c = []

            def hook(k, t, pl):
                if surface is not None:
                    pl.oocyte.x_c = float(surface[k])
                x_c.append(pl.oocyte.x_c if pl.oocyte is not None else np.nan)
            tr = _run_chunked(controller, plant, x_ref, cam, device, driver, hook)
            tr["x_c"] = np.array(x_c[:tr["t"].size])
        tr["indentation"] = np.where(tr["in_contact"], tr["x_true"] - tr["x_c"], 0.0)
        return tr

    trace = once(camera)
    noise = 0.0
    if _noisy(camera):
        ideal = once(_ideal_like(camera))
        n = min(ideal["i"].size, trace["i"].size)
        noise = float(np.sqrt(np.mean((trace["i"][:n] - ideal["i"][:n]) ** 2)))
    return trace, noise


def indentation_figures(trace: dict, device, noise: float) -> dict:
    """Tracking figures plus those of an indentation test.

    ``preload``: force pressing on the oocyte at the start [N]; ``residual_indentation``: depth
    of the tip past the oocyte's rest surface at the end [m] (0 out of contact).
    """
    f = tracking_figures(trace, device)
    f["lost"] = f["lost"] or trace["t"].size < trace["x_ref"].size
    return {**f, "current_noise": noise,
            "max_force": float(np.max(np.abs(trace["force_true"]))),
            # "+ 0.0": no "-0 nN" in the tables.
            "preload": float(max(-trace["force_true"][0], 0.0)) + 0.0,
            "residual_indentation": float(max(trace["indentation"][-1], 0.0)) + 0.0}


def _rest_surface(model: str, K_Oo: float, depth: float, device, start_depth: float) -> float:
    """Oocyte surface x_c at which the *uncontrolled* indenter rests ``start_depth`` inside it.

    At zero current eq. (3) balances ``K_m (x - x_u) = F_Oo``: the unstable spring presses the
    indenter into the oocyte until the (relaxed) oocyte pushes back as hard. This is how an
    operator gets the indenter into contact before switching a PID on.
    """
    probe = make_oocyte(model, K_Oo, 0.0, depth)
    if probe.state.size:
        probe.state = np.full(probe.state.size, start_depth)  # relaxed under the preload
    P = -probe.force(start_depth)
    return device.x_u + P / -device.K_m - start_depth


def load_unload_test(controller, device, model: str = "elastic", K_Oo: float = 0.02,
                     camera: Camera | None = None, approach: float = 2e-6,
                     depth: float = 10e-6, ramp_time: float = 2.0, hold: float = 0.3,
                     start_depth: float | None = None, driver_factory=None) -> ScenarioResult:
    """Load-unload test (Fig. 5) on any oocyte model, with either protocol.

    Parameters
    ----------
    controller, device
        As for :func:`load_unload`.
    model : {'elastic', 'hertz', 'viscoelastic'}
        Oocyte contact law (:func:`make_oocyte`).
    K_Oo : float
        Its stiffness [N/m].
    camera : Camera, optional
        Default ideal.
    approach, depth, ramp_time, hold : float
        As for :func:`~virco.harness.experiments.closed_loop.load_unload_reference`.
    start_depth : float, optional
        None (default): VIRCO's protocol, as :func:`load_unload`: the oocyte's surface at
        ``x_u``, start and end ``approach`` before it, out of contact. A depth [m]: the PID's
        protocol (Section V): the controller is switched on with the indenter already resting
        ``start_depth`` inside the oocyte (placed by :func:`_rest_surface` so that it rests there
        at zero current), loaded to ``depth`` and unloaded back to ``start_depth`` at the same
        speed: the test can never leave contact, at the cost of a preload and a residual
        indentation.
    driver_factory : callable, optional
        Returns a fresh :class:`CoilDriver` per run.
    """
    Ts = device.Ts
    if start_depth is None:
        x_c = device.x_u
        _, x_ref = load_unload_reference(x_c, Ts, approach, depth, ramp_time, hold)
        relaxed = 0.0
    else:
        if not 0.0 <= start_depth < depth:
            raise ValueError(f"start_depth {start_depth!r} must be in [0, depth)")
        x_c = _rest_surface(model, K_Oo, depth, device, start_depth)
        _, x_ref = load_unload_reference(x_c + start_depth, Ts, 0.0, depth - start_depth,
                                         ramp_time * (depth - start_depth) / depth, hold)
        relaxed = start_depth

    def make_plant():
        oo = make_oocyte(model, K_Oo, x_c, depth)
        if oo.state.size:
            oo.state = np.full(oo.state.size, relaxed)
        return Indenter(device, oo, x0=x_ref[0])

    trace, noise = _run(controller, device, make_plant, x_ref, camera, driver_factory)
    figures = {"model": model, "K_Oo": K_Oo,
               **({} if start_depth is None else {"start_depth": start_depth}),
               **indentation_figures(trace, device, noise)}
    return ScenarioResult("load-unload", trace, figures)


def minimum_contact_depth(controller, device, model: str = "elastic", K_Oo: float = 0.02,
                          camera: Camera | None = None, high: float = 4e-6,
                          tol: float = 0.02e-6, **options) -> float:
    """Smallest ``start_depth`` of the PID protocol that keeps contact through the whole test.

    Bisection on :func:`load_unload_test` with ``start_depth``: the preload an operator cannot
    avoid with that controller (Section V: "loss of contact ... leading to control failure if
    the preload is too low"). Returns ``high`` if even that loses contact, 0 if contact holds
    at 0.
    """
    def keeps(d):
        tr = load_unload_test(controller, device, model, K_Oo, camera,
                              start_depth=d, **options).trace
        return tr["t"].size == tr["x_ref"].size and bool(np.all(tr["in_contact"][1:]))

    if keeps(0.0):
        return 0.0
    if not keeps(high):
        return high
    lo, hi = 0.0, high
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if keeps(mid) else (mid, hi)
    return hi


def free_response(controller, device, camera: Camera | None = None, offset: float = 5e-6,
                  hold: float = 0.5, edge: float = 500e-6, max_time: float = 2.0
                  ) -> ScenarioResult:
    """Fig. 2: the controller holds the free indenter, is switched off, and it runs away.

    No oocyte. The indenter starts at rest ``offset`` to the right of ``x_u`` (so it runs to +x,
    as in the paper) and the controller holds it there for ``hold`` seconds; then the current is
    zero and the run continues until the indenter is ``edge`` from ``x_u`` (the Petri dish's
    edge stops it in the paper) or ``max_time``. The divergence rate is fitted on the camera's
    readings of the free phase and compared with the unstable pole of eq. (4) at K_Oo = 0.

    Figures: those of the controlled hold (``rms_error``, ``max_error``, ``peak_current``,
    ``current_noise``; ``lost`` when the hold itself failed), ``preload`` and
    ``residual_indentation`` (0: no oocyte), and the fit
    (:func:`~virco.design.free_response.fit_free`,
    with the device's mass): ``divergence_rate`` and the half-width of its 95 % interval
    ``divergence_rate_ci95``, the stable pole, ``plant_pole`` (eq. (4)), ``rate_relative_error``,
    ``K_m_fit``, ``K_v_fit``; ``divergence_rate_recursion``, the linear recursion fit's rate
    (biased high by the camera noise in its regressors); and ``time_to_edge``.
    """
    Ts = device.Ts
    x_start = device.x_u + offset
    n_hold = max(int(round(hold / Ts)), 1)
    ref = np.full(n_hold, x_start)

    def controlled(cam):
        if cam is not None:
            cam.reset()
        plant = Indenter(device, None, x0=x_start)
        return plant, _run_chunked(controller, plant, ref, cam, device)

    plant, held = controlled(camera)
    noise = 0.0
    if _noisy(camera):
        _, ideal = controlled(_ideal_like(camera))
        n = min(ideal["i"].size, held["i"].size)
        noise = float(np.sqrt(np.mean((held["i"][:n] - ideal["i"][:n]) ** 2)))
    hold_fig = tracking_figures(held, device)
    hold_lost = hold_fig["lost"] or held["t"].size < n_hold
    free = _run_chunked(_Off(), plant, np.full(int(round(max_time / Ts)), x_start),
                        camera, device, stop=lambda pl: abs(pl.x - device.x_u) >= edge)
    trace = _concat([held, free])
    trace["phase"] = np.concatenate([np.ones(held["t"].size, int), np.zeros(free["t"].size, int)])
    trace["x_c"] = np.full(trace["t"].size, np.nan)
    trace["indentation"] = np.zeros(trace["t"].size)
    # Eq. (4) with K_Oo = 0, m s^2 + K_v s + K_m = 0 (numpy, independent of the design code).
    poles = np.sort(np.roots([device.m, device.K_v, device.K_m]).real)[::-1]
    figures = {**{k: hold_fig[k] for k in ("rms_error", "max_error", "peak_current")},
               "current_noise": noise, "preload": 0.0, "residual_indentation": 0.0,
               "lost": bool(hold_lost), "plant_pole": float(poles[0]),
               "plant_stable_pole": float(poles[1])}
    # The first readings after the switch may still be frames exposed under current.
    skip = (camera.latency if camera is not None else 0) + 2
    x_free = free["x_meas"][skip:]
    inside = np.abs(x_free - device.x_u) < edge
    x_free = x_free[:np.argmin(inside) if not inside.all() else inside.size]
    # The rate and its interval: the nonlinear fit of the exact solution (unbiased, its 95 %
    # interval covers the plant's pole as stated). The linear recursion fit, its initial guess,
    # is reported beside it: the camera noise sits in its regressors as well as in its target,
    # which biases it high (+0.26 % at 0.05 µm, errors in variables).
    try:
        fit = fit_free(record_from_arrays(np.arange(x_free.size) * Ts, x_free,
                                          source="free phase"), device.m)
    except RecordError:
        fit = None
    if fit is not None:
        figures.update({"divergence_rate": fit.rate.value,
                        "divergence_rate_ci95": fit.rate.half_width,
                        "rate_relative_error": (fit.rate.value - poles[0]) / poles[0],
                        "stable_pole": float(fit.poles[1]), "K_m_fit": fit.K_m.value,
                        "K_v_fit": fit.K_v.value})
    try:
        figures["divergence_rate_recursion"] = fit_free_response(x_free, Ts).rate
    except ValueError:
        pass
    figures["time_to_edge"] = float(free["t"][-1] - free["t"][0]) + Ts
    return ScenarioResult("free-response", trace, figures)


def eslkf_force(trace: dict, device) -> np.ndarray:
    """The ES-LKF's force estimate along a run [N], as the accessor returns it after step k.

    The controller's own (``trace["force_eslkf"]``) when it has an ES-LKF; otherwise the
    reference ES-LKF (:class:`~virco.harness.reference.ReferenceESLKF`) replayed over the
    run's readings and currents, as the firmware runs it: a rejected reading (status bit
    MEAS_REJECTED) coasts, a fault freezes. The filter only observes, so the replay is the
    estimate the firmware's ES-LKF makes on the same run.
    """
    if "force_eslkf" in trace:
        return np.asarray(trace["force_eslkf"], float)
    from ..reference import ReferenceESLKF
    from ..reference import FAULT, MEAS_REJECTED

    kf = ReferenceESLKF(device)
    x, i, status = trace["x_meas"], trace["i"], trace["status"]
    out = np.empty(x.size)
    if x.size:
        kf.init(x[0] if device.x_min <= x[0] <= device.x_max else device.x_u)
    for k in range(x.size):
        if not status[k] & FAULT:
            kf.update(None if status[k] & MEAS_REJECTED else float(x[k]), float(i[k]))
        out[k] = kf.force()
    return out


def force_figures(trace: dict, device) -> dict:
    """The errors of both force estimates against the plant's true force over a run: the
    GeLESO's (``force_error_*``, eq. (3) minus eq. (6)) and the ES-LKF's (``eslkf_error_*``)."""
    trace.setdefault("force_eslkf", eslkf_force(trace, device))
    gel = force_estimate_error(trace)
    es = force_estimate_error({**trace, "force_estimate": trace["force_eslkf"]})
    return {"force_error_rms": gel["rms"], "force_error_max": gel["max"],
            "eslkf_error_rms": es["rms"], "eslkf_error_max": es["max"],
            "eslkf_error_relative": es["rms_relative"]}


def _eslkf_fits(trace: dict, loading: np.ndarray) -> dict:
    """Linear and Hertz fits of the loading branch from the raw ES-LKF force (no average)."""
    P = np.concatenate([[np.nan], -trace["force_eslkf"][:-1]])
    out = {}
    for law in ("linear", "hertz"):
        fit = fit_contact(trace["x_meas"][loading], P[loading], law)
        out.update({f"stiffness_{law}_eslkf": fit.stiffness,
                    f"stiffness_{law}_eslkf_std": fit.stiffness_std,
                    f"contact_{law}_eslkf": fit.contact})
    return out


def force_indentation(controller, device, model: str = "viscoelastic", K_Oo: float = 0.02,
                      camera: Camera | None = None, **options) -> ScenarioResult:
    """Fig. 6: force against indentation, loading and unloading, from the force estimate.

    Runs :func:`load_unload_test` (``options`` go to it) and adds: the force estimate's error
    against the true force over the whole test (``force_error_rms``, ``force_error_max``,
    ``force_error_relative`` = RMS over the peak force), the dissipated energy ``hysteresis``
    (the loop's area from the estimate, against the true position: the estimate's noise is
    correlated with the reading's, which would bias a loop integral over the readings) and
    ``hysteresis_true`` (from the true force), and linear and Hertz fits of the loading branch
    (camera readings against the estimated force, contact point fitted), with the true values
    where the model has them (``true_linear`` for elastic, ``true_hertz`` for Hertz, and
    ``true_contact``). The same from the ES-LKF (:func:`eslkf_force`), raw: ``eslkf_error_*``
    and ``stiffness_*_eslkf``; the trace gains ``force_eslkf``.
    """
    res = load_unload_test(controller, device, model, K_Oo, camera, **options)
    tr = res.trace
    f = dict(res.figures)
    err = force_estimate_error(tr)
    f.update({"force_error_rms": err["rms"], "force_error_max": err["max"],
              "force_error_relative": err["rms_relative"]})
    f.update({k: v for k, v in force_figures(tr, device).items() if k.startswith("eslkf")})
    loading, unloading = branches(tr)
    # Estimate after step k-1 is the one for t_k: align it with the reading of sample k.
    P_hat = np.concatenate([[np.nan], -tr["force_estimate"][:-1]])
    x = tr["x_meas"]
    loading[0] = unloading[0] = False
    if loading.sum() > 10 and unloading.sum() > 10 and not f["lost"]:
        xt, P = tr["x_true"], -tr["force_true"]
        f["hysteresis"] = float(_trapezoid(P_hat[loading], xt[loading])
                                + _trapezoid(P_hat[unloading], xt[unloading]))
        f["hysteresis_true"] = float(_trapezoid(P[loading], xt[loading])
                                     + _trapezoid(P[unloading], xt[unloading]))
        for law in ("linear", "hertz"):
            fit = fit_contact(x[loading], P_hat[loading], law)
            f[f"stiffness_{law}"] = fit.stiffness
            f[f"stiffness_{law}_std"] = fit.stiffness_std
            f[f"contact_{law}"] = fit.contact
        f.update(_eslkf_fits(tr, loading))
    depth = options.get("depth", 10e-6)
    if model == "elastic":
        f["true_linear"] = K_Oo
    elif model == "hertz":
        f["true_hertz"] = float(K_Oo / np.sqrt(depth))
    f["true_contact"] = float(tr["x_c"][0])
    return ScenarioResult("force-indentation", tr, f)


def contact_loss(controller, device, model: str = "elastic", K_Oo: float = 0.02,
                 camera: Camera | None = None, depth: float = 5e-6, approach: float = 2e-6,
                 ramp_time: float = 1.0, hold: float = 0.3, withdraw_by: float = 15e-6,
                 withdraw_time: float = 0.02, away: float = 1.0, return_time: float = 0.2,
                 settle: float = 0.5) -> ScenarioResult:
    """The oocyte is withdrawn in the middle of a test and brought back: contact lost, regained.

    The indenter approaches from out of contact (surface at ``x_u``), is loaded to ``depth``
    and holds there. ``hold`` seconds into that hold the pipette withdraws the oocyte by
    ``withdraw_by`` in ``withdraw_time`` (the indenter is left unsupported, facing the unstable
    spring), keeps it away for ``away`` seconds, brings it back in ``return_time`` (contact is
    regained at the held depth) and the test ends after ``settle`` with the unloading ramp.

    Figures: those of :func:`indentation_figures`, ``away_rms_error``/``away_max_error``
    (tracking while unsupported), ``regain_max_error`` (from the return to the unloading),
    ``samples_out_of_contact`` during the held depth, and ``regained`` (in contact again at the
    end of the hold).
    """
    Ts = device.Ts
    x_c0 = device.x_u
    lo, hi = x_c0 - approach, x_c0 + depth
    t_ramp = (hi - lo) / (depth / ramp_time)
    top = hold + withdraw_time + away + return_time + settle
    knots_t = np.cumsum([0.0, hold, t_ramp, top, t_ramp, hold])
    knots_x = np.array([lo, lo, hi, hi, lo, lo])
    n = int(round(knots_t[-1] / Ts)) + 1
    x_ref = np.interp(np.arange(n) * Ts, knots_t, knots_x)
    t_w = knots_t[2] + hold
    surf_t = t_w + np.cumsum([0.0, withdraw_time, away, return_time])
    surf_x = x_c0 + np.array([0.0, withdraw_by, withdraw_by, 0.0])
    surface = np.interp(np.arange(n) * Ts, surf_t, surf_x)

    def make_plant():
        return Indenter(device, make_oocyte(model, K_Oo, x_c0, depth), x0=lo)

    trace, noise = _run(controller, device, make_plant, x_ref, camera, surface=surface)
    f = {"model": model, "K_Oo": K_Oo, **indentation_figures(trace, device, noise)}
    t = trace["t"] - trace["t"][0]
    err = np.abs(trace["x_true"] - trace["x_ref"])
    away_m = (t >= surf_t[1]) & (t < surf_t[2])
    regain_m = (t >= surf_t[3]) & (t < knots_t[3])
    held_m = (t >= knots_t[2]) & (t < knots_t[3])
    if away_m.any():
        f["away_rms_error"] = float(np.sqrt(np.mean(err[away_m] ** 2)))
        f["away_max_error"] = float(np.max(err[away_m]))
    if regain_m.any():
        f["regain_max_error"] = float(np.max(err[regain_m]))
    f["samples_out_of_contact"] = int(np.count_nonzero(~trace["in_contact"][held_m]))
    end_hold = np.flatnonzero(t < knots_t[3])
    f["regained"] = bool(held_m.any() and end_hold.size and trace["in_contact"][end_hold[-1]]
                         and not f["lost"])
    return ScenarioResult("contact-loss", trace, f)


def stiffness_sweep(controller, device, stiffnesses=(0.006, 0.01, 0.02, 0.035, 0.05),
                    models=OOCYTE_MODELS, camera: Camera | None = None, on_row=None,
                    **options) -> ScenarioResult:
    """The load-unload test over a grid of stiffnesses and oocyte models, as a table.

    ``rows`` holds the figures of each run (with ``model`` and ``K_Oo``, and both force
    estimates' errors, :func:`force_figures`); ``figures`` the worst case over the grid.
    ``on_row(figures)``, if given, is called as each run finishes.
    ``options`` go to :func:`load_unload_test`.
    """
    rows = []
    for model in models:
        for k in stiffnesses:
            res = load_unload_test(controller, device, model, float(k), camera, **options)
            rows.append({**res.figures, **force_figures(res.trace, device)})
            if on_row is not None:
                on_row(rows[-1])
    worst = {"rms_error": max(r["rms_error"] for r in rows),
             "max_error": max(r["max_error"] for r in rows),
             "preload": max(r["preload"] for r in rows),
             "residual_indentation": max(r["residual_indentation"] for r in rows),
             "peak_current": max(r["peak_current"] for r in rows),
             "current_noise": max(r["current_noise"] for r in rows),
             "force_error_rms": max(r["force_error_rms"] for r in rows),
             "eslkf_error_rms": max(r["eslkf_error_rms"] for r in rows),
             "eslkf_error_max": max(r["eslkf_error_max"] for r in rows),
             "lost": any(r["lost"] for r in rows)}
    return ScenarioResult("stiffness-sweep", {}, worst, rows)


#: Camera failures of :func:`camera_faults`: (kind, start [s], duration [s]).
CAMERA_FAULTS = (("dropout", 0.15, 0.05), ("freeze", 1.0, 0.12), ("dropout", 2.8, 0.05))


def camera_faults(controller, device, model: str = "elastic", K_Oo: float = 0.02,
                  camera: Camera | None = None, faults=CAMERA_FAULTS,
                  **options) -> ScenarioResult:
    """The load/unload test with the camera link failing (docs/firmware.md, "Safety envelope").

    By default: a 50 ms dropout out of contact, the camera frozen for 120 ms on the loading
    ramp (a hung driver resending its last frame) and a 50 ms dropout at full depth. The
    camera's noise, pixels and latency are those of ``camera`` (default 0.05 µm RMS, 0.05 µm
    pixels, one frame). ``options`` go to :func:`load_unload_test`.

    Figures: per failure the peak tracking error from its start to 0.5 s after its end and the
    error left then, the delay of the FROZEN flag after the freeze, whether the observer
    re-seeded, and whether the fault latched or the indenter was lost.
    """
    base = camera or Camera(Ts=device.Ts, pixel=0.05e-6, noise_rms=0.05e-6, quantum="pixel",
                            latency=1)
    cam = Camera(Ts=base.Ts, pixel=base.pixel, noise_rms=base.noise_rms, quantum=base.quantum,
                 latency=base.latency, seed=base.seed, faults=faults)
    res = load_unload_test(controller, device, model, K_Oo, cam, **options)
    tr = res.trace
    err = np.abs(tr["x_true"] - tr["x_ref"])
    status = tr["status"]
    figures = {"model": model, "K_Oo": K_Oo}
    for n, (kind, start, duration) in enumerate(faults, 1):
        k0 = int(round(start / device.Ts))
        k1 = min(int(round((start + duration) / device.Ts)), err.size)
        k2 = min(k1 + int(round(0.5 / device.Ts)), err.size)
        figures[f"{kind}_{n}_peak_error"] = float(np.max(err[k0:k2])) if k2 > k0 else np.nan
        figures[f"{kind}_{n}_error_after_0.5s"] = float(err[k2 - 1]) if k2 > k1 else np.nan
        if kind == "freeze":
            hit = np.flatnonzero(status[k0:k1] & 16)
            figures[f"freeze_{n}_detected_after"] = (float(hit[0] * device.Ts) if hit.size
                                                     else np.nan)
    figures["reseeded"] = bool(np.any(status & 32))
    figures["fault_latched"] = bool(np.any(status & 8))
    figures["lost"] = res.figures["lost"] or figures["fault_latched"]
    figures["rms_error"] = res.figures["rms_error"]
    figures["max_error"] = res.figures["max_error"]
    tr["faults"] = np.array([next((n for n, (_, s0, d) in enumerate(faults, 1)
                                   if s0 <= t - tr["t"][0] < s0 + d), 0) for t in tr["t"]])
    return ScenarioResult("camera-faults", tr, figures)


#: Scenario name -> function ``(controller, device, camera=None, **options) -> ScenarioResult``.
SCENARIOS = {
    "free-response": free_response,
    "load-unload": load_unload_test,
    "force-indentation": force_indentation,
    "contact-loss": contact_loss,
    "stiffness-sweep": stiffness_sweep,
    "camera-faults": camera_faults,
}
