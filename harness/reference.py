"""Independent float64 reference of the VIRCO firmware, in plain numpy/scipy.

This module is the oracle the generated C is checked against, so it shares nothing with the
CasADi design path: it reads the physical parameters from a :class:`virco.design.device.Device`
and derives the GeLESO, its discretisation and the control law itself.

Firmware semantics (one sample k, period ``Ts``)
------------------------------------------------
With the observer state ``z_k``, integrator ``q_k``, last valid reference, last valid reading
``y_last``, the mean interval ``mean`` between changing readings and the counts ``n_same``,
``n_coast``, ``n_agree``, ``n_bad`` held *before* the sample::

    x_hat_k = z1 + x_u;  [x_min, x_max] narrowed to x_u +- VIEW_RADIUS, max_jump to its width
    valid   = x_meas_k finite and in [x_min, x_max]
    same    = valid and x_meas_k - x_u == y_last
    ref_ok  = x_ref_k finite and in [x_min, x_max]; x_ref_k := last valid reference unless
              ref_ok and the previous sample used its reading (held while coasting)
    I_hat_k = (K_m_c*z1 + m*z3) / K_e                       eq. (11)
    u_k     = Kff*(x_ref_k - x_u) + K_i*q_k - I_hat_k       Kff = K_m_c / K_e
    thr     = freeze_min_n + freeze_factor * min(mean, freeze_mean_max_n)      [samples]
    pushed  = n_same + 1 >= freeze_min_n and clamp(u_k) - i_change > freeze_push_i
    frozen  = same and (n_same + 1 >= thr or pushed);   was_frozen = n_same >= thr
    n_same  = (run_max if frozen else n_same + 1) if same, 0 if it changed; run_max =
              ceil(freeze_min_n + freeze_factor*freeze_mean_max_n) + 1, past every threshold:
              a frozen run stays frozen until the reading changes
    fresh   = valid and not frozen
    consistent = valid and |x_meas_k - x_u - y_last| <= max_jump
    close   = fresh and |x_meas_k - x_hat_k| <= max_jump;  near = close and n_coast == 0
    n_agree = (min(n_agree + 1, reseed_frames) if consistent else 1) if fresh else 0
    reseed  = n_coast > 0 and fresh and (close or n_agree >= reseed_frames)
    use     = near or reseed;   n_coast = 0 if use else min(n_coast + 1, max_dropout_n + 1)
    n_bad   = consecutive valid, inconsistent readings (counted up to max_rejected - 1)
    fault   = latched before, or n_coast > max_dropout_n, or the max_rejected-th inconsistent
    off_k   = fault or was_frozen                           (the safe state)
    i_k     = i_hold + (-i_retract - i_hold) * min(n_safe, n_ramp)/n_ramp if off_k
              else clamp(u_k, -i_max, i_max);   n_safe = min(n_safe + 1, n_ramp) if off_k else 0,
              but n_ramp at once while the ES-LKF's force on the oocyte, -F_Oo, is below F_free
    i_hold += hold_beta * min(n_same + 1, hold_n) * (i_k - i_hold) when not off_k, the reading
              changed and n_same >= 0 (a time average: hold_n = 1/hold_beta samples)
    i_change := i_k when the reading changed
    sat_k   = not off_k and |u_k| > i_max
    e_k     = x_ref_k - x_hat_k
    q_{k+1} = clamp(q_k + Ts*e_k, -i_max/K_i, i_max/K_i)   unless off_k, or sat_k and e_k*u_k > 0
    z_{k+1} = Ad z_k + Bd [i_k, y_k - x_u],  y_k = x_meas_k if near else x_hat_k (coasting),
              then z4 := 0 unless near; on reseed z1 := x_meas_k - x_u and z3 moved so that
              I_hat is unchanged (bumpless)
    mean    += (n_same + 1 - mean) / freeze_memory when the reading changed and n_same >= 0
    status  = 1*sat + 2*(not use) + 4*(not ref_ok) + 8*fault + 16*frozen + 32*reseed

In the safe state the observer keeps running with the current applied (its estimates stay
meaningful). Beyond this summary, each in :meth:`ReferenceController.step` and in
docs/firmware.md: the governed reference (re-acquisition, held within reacquire_lead of the
estimate), the acquisition window after init (for acquire_n samples near = fresh, no re-seed,
every reading consistent), the probe, blind coasting beyond max_coast, the state bounds, and
the force limit with its brake (below).
The measurement of sample k therefore reaches the current only at sample k+1 (docs/firmware.md,
"Timing"): the current is computed from the prediction, then the prediction is corrected.

Init(x_meas): ``z = [x_meas - x_u, 0, 0, 0]``, ``q = 0``, last reference and reading
``x_meas``, ``i_hold = i_change = 0``, every count 0 but ``n_same = -RUN_MAX`` (nothing is judged
frozen before the reading first changed), ``mean = freeze_mean_start_n``, status 0,
so that at rest with ``x_ref = x_meas`` the first current is exactly 0 (bumpless start). A
reading that is not finite or outside the field of view starts faulted: ``z = 0``, ``q = 0``,
last reference ``x_u``, status 2 + 8.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.linalg


# Reproducible arithmetic (docs/design.md, "Reproducible constants"): a matrix product through
# BLAS, scipy's expm or a LAPACK solve ends in the last bits on the processor's BLAS kernel, so
# the reference takes its exponentials from mpmath (its own Pade-free Taylor code, not the
# design's) rounded once to the nearest double, and forms its products in a fixed order.
_MP_DIGITS = 40


def _mp_round(x) -> float:
    import mpmath

    return mpmath.libmp.to_float(mpmath.mpf(x)._mpf_, rnd=mpmath.libmp.round_nearest)


def _expm(M: np.ndarray) -> np.ndarray:
    """exp(M), computed by :func:`mpmath.expm` at 40 digits and rounded to the nearest double."""
    import mpmath

    with mpmath.workdps(_MP_DIGITS):
        E = mpmath.expm(mpmath.matrix(np.asarray(M, dtype=float).tolist()))
        return np.array([[_mp_round(E[r, c]) for c in range(E.cols)] for r in range(E.rows)])


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``A @ x`` summed column by column in a fixed order (no BLAS)."""
    x = np.asarray(x, dtype=float)
    out = A[:, 0] * x[0]
    for k in range(1, A.shape[1]):
        out = out + A[:, k] * x[k]
    return out


def _vv(a: np.ndarray, b: np.ndarray) -> float:
    """``a @ b`` summed in a fixed order."""
    total = 0.0
    for u, v in zip(np.asarray(a, dtype=float), np.asarray(b, dtype=float)):
        total += float(u) * float(v)
    return total


def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` of 2-D arrays, each column by :func:`_mv`."""
    return np.column_stack([_mv(A, B[:, j]) for j in range(B.shape[1])])

#: Status bits of the ABI (virco.h's VIRCO_STATUS_*; a test compares them with the header).
SATURATED, MEAS_REJECTED, REF_REJECTED, FAULT, FROZEN, RESEEDED = 1, 2, 4, 8, 16, 32
#: The force limit capped the reference (ReferenceESLKF and the cap, below).
LIMITED = 64

#: Readings further than this from x_u [m] are outside any field of view the firmware accepts.
VIEW_RADIUS = 1.0
#: Largest count the firmware holds (int32, with room for one increment).
COUNT_MAX = 2 ** 30
#: Bound of the run counts: a run starts at -RUN_MAX at init, and the longest threshold is kept
#: below RUN_MAX/2 (a run is counted to one past it, ``run_max``).
RUN_MAX = 2 ** 24


def _count(n) -> int:
    return int(min(max(int(n), 1), COUNT_MAX))

__all__ = [
    "SATURATED", "MEAS_REJECTED", "REF_REJECTED", "FAULT", "FROZEN", "RESEEDED", "LIMITED",
    "VIEW_RADIUS", "COUNT_MAX",
    "geleso_gains",
    "geleso_matrices",
    "discretise",
    "ReferenceDesign",
    "reference_design",
    "ReferenceController",
    "eslkf_model", "ReferenceESLKF",
]


def geleso_gains(w0: float, m: float, K_v_c: float, K_m_c: float,
                 gains: str = "paper") -> np.ndarray:
    """GeLESO output-injection gains L.

    Parameters
    ----------
    w0 : float
        GeLESO setting parameter [rad/s].
    m, K_v_c, K_m_c : float
        Indenter mass [kg] and target model friction [N*s/m] and stiffness [N/m].
    gains : {'paper', 'exact'}
        ``'paper'``: L = [4w0, 6w0^2, 4w0^3, w0^4] as printed in the paper (what runs on the
        instrument; it does *not* put the poles at -w0 because A_e carries -K_v_c/m, -K_m_c/m).
        ``'exact'``: L placing all four eigenvalues of A_e - L C_e at -w0.

    Returns
    -------
    ndarray, shape (4,)

    Notes
    -----
    With a = K_v_c/m, b = K_m_c/m the matrix determinant lemma gives
    det(sI - A_e + L C_e) = s^4 + (a + L1) s^3 + (b + a L1 + L2) s^2 + (b L1 + L3) s + L4,
    which is matched to (s + w0)^4 term by term (triangular, so solved in closed form).
    """
    if gains == "paper":
        return np.array([4.0 * w0, 6.0 * w0**2, 4.0 * w0**3, w0**4])
    if gains == "exact":
        a = K_v_c / m
        b = K_m_c / m
        L1 = 4.0 * w0 - a
        L2 = 6.0 * w0**2 - b - a * L1
        L3 = 4.0 * w0**3 - b * L1
        L4 = w0**4
        return np.array([L1, L2, L3, L4])
    raise ValueError(f"gains must be 'paper' or 'exact', got {gains!r}")


def geleso_matrices(m: float, K_e: float, K_v_c: float, K_m_c: float,
                    L: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous GeLESO of eq. (7)-(10).

    Returns
    -------
    A_e : ndarray (4, 4)
        Extended target-model matrix of eq. (7).
    C_e : ndarray (1, 4)
        Output matrix [1, 0, 0, 0].
    A_obs : ndarray (4, 4)
        A_e - L C_e.
    B_g : ndarray (4, 2)
        Input matrix of eq. (10) for U = [i, x_meas - x_u].
    """
    A_e = np.array([[0.0, 1.0, 0.0, 0.0],
                    [0.0, -K_v_c / m, 1.0, 0.0],
                    [0.0, -K_m_c / m, 0.0, 1.0],
                    [0.0, 0.0, 0.0, 0.0]])
    C_e = np.array([[1.0, 0.0, 0.0, 0.0]])
    L = np.asarray(L, dtype=float).reshape(4)
    A_obs = A_e - np.outer(L, C_e[0])
    B_g = np.column_stack([[0.0, K_e / m, 0.0, 0.0], L])
    return A_e, C_e, A_obs, B_g


def discretise(A: np.ndarray, B: np.ndarray, Ts: float,
               method: str = "zoh") -> tuple[np.ndarray, np.ndarray]:
    """Discretise x' = A x + B u with u held over each period Ts.

    Parameters
    ----------
    A : ndarray (n, n)
    B : ndarray (n, p)
    Ts : float
        Sample period [s].
    method : {'zoh', 'tustin', 'euler'}
        ``'zoh'``: exact zero-order hold, expm of the augmented matrix [[A, B], [0, 0]] Ts.
        ``'tustin'``: Ad = (I - A Ts/2)^-1 (I + A Ts/2), Bd = (I - A Ts/2)^-1 B Ts.
        ``'euler'``: Ad = I + A Ts, Bd = B Ts.

    Returns
    -------
    Ad : ndarray (n, n)
    Bd : ndarray (n, p)

    Notes
    -----
    In SI units the GeLESO spans ~1 to w0^4 ~ 4e8 (docs/design.md, "Scaling"). scipy's expm does not
    balance, so the state is first rescaled by a power-of-two diagonal similarity
    (LAPACK gebal via :func:`scipy.linalg.matrix_balance`) and each input column normalised;
    all three methods are invariant under that similarity, and the power-of-two scaling is exact.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, p = B.shape
    if method == "euler":
        # No scaling needed: nothing is inverted or exponentiated.
        return np.eye(n) + A * Ts, B * Ts
    _, (d, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    As = A * d[None, :] / d[:, None]           # D^-1 A D
    Bs = B / d[:, None]                        # D^-1 B
    c = np.linalg.norm(Bs, axis=0)
    c[c == 0.0] = 1.0
    Bs = Bs / c[None, :]                       # unit-norm input columns
    if method == "zoh":
        M = np.zeros((n + p, n + p))
        M[:n, :n] = As * Ts
        M[:n, n:] = Bs * Ts
        E = _expm(M)
        Ads, Bds = E[:n, :n], E[:n, n:]
    elif method == "tustin":
        left = np.eye(n) - As * (Ts / 2.0)
        Ads = np.linalg.solve(left, np.eye(n) + As * (Ts / 2.0))
        Bds = np.linalg.solve(left, Bs * Ts)
    else:
        raise ValueError(f"method must be 'zoh', 'tustin' or 'euler', got {method!r}")
    Ad = Ads * d[:, None] / d[None, :]
    Bd = Bds * d[:, None] * c[None, :]
    return Ad, Bd


@dataclasses.dataclass(frozen=True)
class ReferenceDesign:
    """Everything the reference derives from a device (SI units, the paper's symbols).

    Attributes
    ----------
    m, K_v, K_m, K_e, x_u, K_m_c, K_v_c, w0, K_i, i_max, Ts : float
        Device values.
    x_min, x_max, max_jump, reseed_jump : float
        Field of view and largest plausible reading-to-prediction distance [m]; a used reading
        further than ``reseed_jump`` from the prediction re-seeds the observer.
    max_rejected : int
        Consecutive returning readings that are not self-consistent that latch the fault.
    max_dropout_n, reseed_frames : int
        Samples without a usable reading that are coasted through, and consistent returning
        readings that re-seed the observer.
    freeze_min_n, freeze_factor, freeze_mean_max_n, freeze_alpha : float
        Frozen-camera detector: a run of identical readings of at least
        ``freeze_min_n + freeze_factor * min(mean, freeze_mean_max_n)`` samples is frozen, with
        ``mean`` the running mean (weight ``freeze_alpha``) of the intervals between changes.
    freeze_mean_start_n, freeze_push_i : float
        The mean at init; and the growth of the current [A] over a run of identical readings
        (at least ``freeze_min_n`` long) since the reading last changed that judges it frozen.
    i_retract, retract_ramp_n, hold_beta, hold_n : float, int, float, float
        Safe state: the current ramps from the hold current (running average over time,
        ``hold_beta`` per sample, of the current over the samples whose reading changed, each
        weighted by the samples since the change before, at most ``hold_n = 1/hold_beta``) to
        ``-i_retract`` in ``retract_ramp_n`` samples.
    run_max : int
        Largest count of a run of identical readings (one past the longest threshold): it
        marks a frozen run; a run that is not frozen counts up to ``run_max - 1``.
    freeze_ref_move, freeze_quiet_n : float
        A run is judged frozen by its length only when the mean interval is below
        ``freeze_quiet_n`` [samples] (a noisy camera); at least ``freeze_min_n`` long, once
        the host's reference has moved ``freeze_ref_move`` [m] since the reading last changed.
    freeze_probe_step, freeze_probe_n : float
        The probe: with no oocyte held back, a run at least ``freeze_min_n`` long moves the
        law's reference ``freeze_probe_step`` [m] per sample away from the oocyte, and one of
        ``freeze_probe_n`` samples is judged frozen (never, with the probe off).
    latch_n : int
        ``max_dropout_n + reseed_frames``: while fresh returning readings are being confirmed,
        the fault latches only after this many samples without a used reading.
    max_coast_n : int
        Samples without a used reading coasted on the prediction; beyond, the safe state until
        a reading is used.
    reacquire_step, reacquire_rate : float
        Re-acquisition: the governed reference moves ``clamp(rate * (x_ref - g), +-step)``
        per sample ([m], and ``Ts/reacquire_tau``).
    reacquire_lead : float
        While re-acquiring the governed reference is held within this distance [m] of the
        estimate.
    acquire_n : int
        The acquisition window: for this many samples after init every fresh reading corrects
        the observer, however far from its prediction (``acquire_time/Ts``, at least 1).
    limit_hysteresis : float
        Fraction of ``F_max``: once set, LIMITED holds while the reference is within
        ``limit_hysteresis F_max / K_limit`` of the cap and the force above
        ``(1/2 - limit_hysteresis) F_max``.
    limit_brake : float
        Seconds: once armed the force limit holds the reference at the cap less
        ``limit_brake`` times the GeLESO's speed estimate.
    bounds : tuple of float
        ``(W, W/Ts, W/Ts^2, W/Ts^3)`` with ``W = x_max - x_min``: every estimate of a position's
        distance from x_u, a speed, an acceleration (a force per mass) and its rate is held
        within them.
    gains, method : str
        Gain formula ('paper'|'exact') and discretisation ('zoh'|'tustin'|'euler').
    L : ndarray (4,)
        GeLESO gains.
    A_e, C_e, A_obs, B_g : ndarray
        Continuous GeLESO, eq. (7)-(10); A_obs = A_e - L C_e.
    Ad, Bd : ndarray (4, 4), (4, 2)
        Discrete observer for U = [i, x_meas - x_u].
    Kff : float
        K_m_c / K_e, static inverse of the target model [A/m].
    poles_c, poles_d : ndarray (4,) complex
        Eigenvalues of A_obs and of Ad.
    """

    m: float
    K_v: float
    K_m: float
    K_e: float
    x_u: float
    K_m_c: float
    K_v_c: float
    w0: float
    K_i: float
    i_max: float
    Ts: float
    x_min: float
    x_max: float
    max_jump: float
    reseed_jump: float
    max_rejected: int
    max_dropout_n: int
    reseed_frames: int
    freeze_min_n: float
    freeze_factor: float
    freeze_mean_max_n: float
    freeze_alpha: float
    freeze_mean_start_n: float
    freeze_push_i: float
    run_max: int
    freeze_ref_move: float
    freeze_quiet_n: float
    freeze_probe_step: float
    freeze_probe_n: float
    latch_n: int
    max_coast_n: int
    reacquire_step: float
    reacquire_rate: float
    reacquire_lead: float
    acquire_n: int
    limit_hysteresis: float
    limit_brake: float
    bounds: tuple
    i_retract: float
    retract_ramp_n: int
    hold_beta: float
    hold_n: float
    gains: str
    method: str
    L: np.ndarray
    A_e: np.ndarray
    C_e: np.ndarray
    A_obs: np.ndarray
    B_g: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    Kff: float
    poles_c: np.ndarray
    poles_d: np.ndarray


def reference_design(device) -> ReferenceDesign:
    """Derive the reference observer and controller constants from a device.

    Parameters
    ----------
    device : virco.design.device.Device
        Only its parameter values are read.
    """
    p = {k: float(getattr(device, k)) for k in
         ("m", "K_v", "K_m", "K_e", "x_u", "K_m_c", "K_v_c", "w0", "K_i", "i_max", "Ts",
          "x_min", "x_max", "max_jump")}
    # The scaled state can hold any reading within VIEW_RADIUS of x_u: a wider field of view
    # is narrowed to it (and max_jump to the view's width), so (x - x_u)/1 µm never overflows.
    p["x_min"] = max(p["x_min"], p["x_u"] - VIEW_RADIUS)
    p["x_max"] = min(p["x_max"], p["x_u"] + VIEW_RADIUS)
    p["max_jump"] = min(p["max_jump"], p["x_max"] - p["x_min"])
    p["reseed_jump"] = min(float(device.reseed_jump), p["x_max"] - p["x_min"])
    p["max_rejected"] = _count(device.max_rejected)
    p["max_dropout_n"] = _count(round(float(device.max_dropout) / p["Ts"]))
    p["reseed_frames"] = min(_count(device.reseed_frames), RUN_MAX)
    # Bounded so the longest threshold stays below RUN_MAX/2, whatever the device file says.
    p["freeze_mean_max_n"] = min(float(device.freeze_mean_max) / p["Ts"], float(RUN_MAX))
    p["freeze_min_n"] = min(float(device.freeze_min_run) / p["Ts"], RUN_MAX / 4)
    p["freeze_factor"] = min(float(device.freeze_factor), RUN_MAX / (4 * p["freeze_mean_max_n"]))
    p["freeze_alpha"] = 1.0 / float(device.freeze_memory)
    p["freeze_mean_start_n"] = min(float(device.freeze_mean_start) / p["Ts"], float(RUN_MAX))
    p["freeze_push_i"] = float(device.freeze_force) / p["K_e"]
    # Runs are counted to one past the longest threshold: frozen from there on, whatever the
    # mean; a pushed run jumps to it; no frozen run weighs more in the mean.
    # The probe's run, when it is on (freeze_probe_speed > 0).
    speed = float(device.freeze_probe_speed)
    probe_n = (p["freeze_min_n"] + min(float(device.freeze_probe_move) / (speed * p["Ts"]),
                                       RUN_MAX / 4)) if speed > 0.0 else 0.0
    p["freeze_probe_step"] = speed * p["Ts"]
    p["freeze_probe_n"] = probe_n if probe_n > 0.0 else float(RUN_MAX)
    p["run_max"] = int(math.ceil(max(p["freeze_min_n"]
                                     + p["freeze_factor"] * p["freeze_mean_max_n"],
                                     probe_n))) + 1
    p["freeze_ref_move"] = float(device.freeze_ref_move)
    p["freeze_quiet_n"] = min(float(device.freeze_quiet_mean) / p["Ts"], float(RUN_MAX))
    p["latch_n"] = p["max_dropout_n"] + _count(device.reseed_frames)
    p["max_coast_n"] = _count(round(float(device.max_coast) / p["Ts"]))
    p["reacquire_step"] = float(device.reacquire_speed) * p["Ts"]
    p["reacquire_rate"] = min(1.0, p["Ts"] / float(device.reacquire_tau))
    p["reacquire_lead"] = float(device.reacquire_lead)
    p["acquire_n"] = _count(round(float(device.acquire_time) / p["Ts"]))
    p["limit_hysteresis"] = float(device.limit_hysteresis)
    p["limit_brake"] = float(device.limit_brake)
    W = p["x_max"] - p["x_min"]
    p["bounds"] = (W, W / p["Ts"], W / p["Ts"] ** 2, W / p["Ts"] ** 3)
    p["i_retract"] = float(device.i_retract)
    p["retract_ramp_n"] = _count(round(float(device.retract_ramp) / p["Ts"]))
    p["hold_beta"] = min(1.0, p["Ts"] / float(device.hold_tau))
    p["hold_n"] = 1.0 / p["hold_beta"]
    gains = str(device.gains)
    method = str(device.method)
    L = geleso_gains(p["w0"], p["m"], p["K_v_c"], p["K_m_c"], gains)
    A_e, C_e, A_obs, B_g = geleso_matrices(p["m"], p["K_e"], p["K_v_c"], p["K_m_c"], L)
    Ad, Bd = discretise(A_obs, B_g, p["Ts"], method)
    return ReferenceDesign(
        **p, gains=gains, method=method, L=L, A_e=A_e, C_e=C_e, A_obs=A_obs, B_g=B_g,
        Ad=Ad, Bd=Bd, Kff=p["K_m_c"] / p["K_e"],
        poles_c=np.linalg.eigvals(A_obs), poles_d=np.linalg.eigvals(Ad))


class ReferenceController:
    """The VIRCO firmware, step by step, in float64 (mirrors the C ABI ``virco_*``).

    Parameters
    ----------
    device : virco.design.device.Device

    Attributes
    ----------
    design : ReferenceDesign
        Derived matrices and constants (also exposed as ``Ad``, ``Bd``, ``L``, ``Kff``, ...).
    z : ndarray (4,)
        Observer state [x_hat - x_u, v_hat, z3, z4]; reading returns a copy, assigning copies in.
    q : float
        Integral of the tracking error x_ref - x_hat [m*s].

    Notes
    -----
    Call :meth:`init` before the first :meth:`step`; the timing semantics are in the module
    docstring.
    """

    def __init__(self, device, limit: bool = True):
        self.design = reference_design(device)
        d = self.design
        #: The ES-LKF beside the observer and the force limit in front of the law
        #: (below); ``limit=False`` leaves the reference uncapped.
        self.eslkf = ReferenceESLKF(device)
        self.limit = bool(limit)
        self.F_max, self.K_limit = float(device.F_max), float(device.K_limit)
        self.F_free = float(device.F_free)
        self.x_ref_effective = math.nan
        self.Ad, self.Bd, self.L, self.Kff = d.Ad, d.Bd, d.L, d.Kff
        self.A_obs, self.B_g = d.A_obs, d.B_g
        self.poles_c, self.poles_d = d.poles_c, d.poles_d
        self.Ts = d.Ts
        self._m_over_K_e = d.m / d.K_e
        self._z = np.zeros(4)
        self.q = 0.0
        self._status = 0
        self._x_ref_last = d.x_u
        self._y_last = 0.0       # last valid reading - x_u [m]
        self._mean_run = d.freeze_mean_max_n  # running mean interval between changes [samples]
        self._n_same = 0         # consecutive valid readings equal to the one before
        self._n_coast = 0        # consecutive samples without a usable reading
        self._n_agree = 0        # consecutive fresh readings, each consistent with the last
        self._n_bad = 0          # consecutive valid readings inconsistent with the last
        self._faulted = False
        self._i_hold = 0.0       # hold current: average current where the reading changed [A]
        self._i_change = 0.0     # current of the last sample whose reading changed [A]
        self._n_safe = 0         # samples in the safe state (up to retract_ramp_n)
        self._governing = False  # following the governed reference (re-acquiring; init)
        self._gref = 0.0         # offset of the governed reference from the host's [m]
        self._anchor = False     # init done, no step yet: the offset starts at the estimate
        self._acquire = 0        # samples left of the acquisition window after init
        # The law's reference when the reading last changed, moved with the probe's steps [m].
        self._ref_change = d.x_u
        self._limited = False    # the LIMITED bit of the previous sample (its hysteresis)

    @property
    def z(self) -> np.ndarray:
        return self._z.copy()

    @z.setter
    def z(self, value) -> None:
        value = np.array(value, dtype=float).reshape(4)
        self._z = value

    def _in_view(self, x: float) -> bool:
        d = self.design
        return math.isfinite(x) and d.x_min <= x <= d.x_max

    def init(self, x_meas: float) -> None:
        """Bumpless start from a measured position x_meas [m]; faulted if it is impossible."""
        d = self.design
        x_meas = float(x_meas)
        self.q = 0.0
        self._mean_run = d.freeze_mean_start_n
        self._n_same = self._n_coast = self._n_agree = self._n_bad = 0
        # No reading is judged frozen before the reading first changed after init (an indenter
        # held exactly still from the start, seen by a noise-free camera).
        self._n_same = -RUN_MAX
        self._i_hold, self._i_change, self._n_safe = 0.0, 0.0, 0
        self._limited = False
        # Re-acquisition from where the indenter is: the governed reference starts at it, and
        # for acquire_n samples every fresh reading corrects the observer.
        self._governing = self._anchor = True
        self._acquire = d.acquire_n
        if self._in_view(x_meas):
            self._z = np.array([x_meas - d.x_u, 0.0, 0.0, 0.0])
            self._x_ref_last = x_meas
            self._y_last = x_meas - d.x_u
            self._faulted, self._status = False, 0
            self._gref, self._ref_change = 0.0, x_meas
        else:
            self._z = np.zeros(4)
            self._x_ref_last = d.x_u
            self._y_last = 0.0
            self._faulted = True
            self._status = MEAS_REJECTED | FAULT
            self._gref, self._ref_change = 0.0, d.x_u
        self.eslkf.init(d.x_u + self._z[0])

    def step(self, x_meas: float, x_ref: float) -> float:
        """One control sample.

        Parameters
        ----------
        x_meas : float
            Camera reading of sample k [m] (enters the observer only, for sample k+1).
        x_ref : float
            Position reference of sample k [m].

        Returns
        -------
        float
            Coil current i_k [A], within [-i_max, i_max]; 0 while faulted.
        """
        d = self.design
        x_meas, x_ref = float(x_meas), float(x_ref)
        z = self._z
        x_hat = z[0] + d.x_u
        coasting = self._n_coast > 0
        valid = self._in_view(x_meas)
        y = x_meas - d.x_u if valid else math.nan
        # The law's demand, from the state held and the reference alone (the frozen-camera
        # detector reads it). Blind in the previous sample, or an impossible reference: hold
        # the reference.
        ref_ok = self._in_view(x_ref)
        if not ref_ok or coasting:
            x_ref = self._x_ref_last
        # Re-acquiring (after init, a re-seed or the safe state): the law follows the
        # governed reference instead of the host's.
        # Right after init the offset is not known yet (init has no reference): it starts at
        # the estimate, which init set to the reading.
        if self._anchor:
            self._gref = x_hat - x_ref
            r = x_hat
        else:
            r = x_ref + self._gref if self._governing else x_ref
        self._anchor = False
        # The force limit caps the reference the law sees; the one asked for is kept.
        # x_capped, capped at the cap alone, is the reference the frozen-camera detector
        # compares: the brake carries the speed estimate's noise.
        x_eff, x_capped, limited = r, r, False
        # Armed once the force on the oocyte reaches F_max/2: below it the reference passes
        # untouched, whatever its steps.
        if self.limit:
            P_hat = -self.eslkf.force()
            cap = x_hat + (self.F_max - P_hat) / self.K_limit
            # The brake: an approach stops short of the cap by limit_brake times its speed.
            brake = cap - d.limit_brake * z[1]
            armed = P_hat >= 0.5 * self.F_max
            if armed and r > brake:
                x_eff = max(brake, d.x_min)
            if armed and r > cap:
                x_capped, limited = max(cap, d.x_min), True
            elif (self._limited and P_hat >= (0.5 - d.limit_hysteresis) * self.F_max
                  and r > cap - d.limit_hysteresis * self.F_max / self.K_limit):
                limited = True   # the bit's hysteresis
        self.x_ref_effective = x_eff
        I_hat = self._I_hat(z)
        u = d.Kff * (x_eff - d.x_u) + d.K_i * self.q - I_hat
        clamped = -d.i_max if u < -d.i_max else (d.i_max if u > d.i_max else u)
        # Frozen camera: a run of identical readings far longer than the recent intervals
        # between changes (a live camera's noise or motion changes the reading); or, once the
        # run is freeze_min_n long, along which the law's current has grown by more than
        # freeze_push_i since the reading last changed (a still indenter would need the oocyte
        # to push back that much harder, and a creeping oocyte's force only relaxes).
        same = valid and y == self._y_last
        threshold = d.freeze_min_n + d.freeze_factor * min(self._mean_run, d.freeze_mean_max_n)
        run = self._n_same + 1  # the run including this reading, if it is the same
        pushed = run >= d.freeze_min_n and clamped - self._i_change > d.freeze_push_i
        # By its length only for a noisy camera (its mean interval short, a long run is
        # improbable alive); for any camera once the law's reference has moved since the
        # reading last changed (the probe's own steps aside), or once the probe (below) has
        # had its run with no oocyte held back: a still indenter read by a quiet camera is not
        # a frozen camera.
        # Moved both without the probe's steps and with them (with no oocyte held back, one
        # per sample of the run from freeze_min_n on): a host that approaches as fast as the
        # probe retracts leaves the law's reference, and a live indenter, still.
        free = -self.eslkf.force() < self.F_free  # no oocyte held back (the held estimate)
        moved = x_capped - self._ref_change
        probed_n = run - d.freeze_min_n if free and run > d.freeze_min_n else 0.0
        moved_all = moved - d.freeze_probe_step * probed_n
        ref_moved = (run >= d.freeze_min_n and abs(moved) > d.freeze_ref_move
                     and abs(moved_all) > d.freeze_ref_move)
        by_length = run >= threshold and self._mean_run < d.freeze_quiet_n
        probed = run >= d.freeze_probe_n and free
        # Once judged frozen (run_max), a run stays frozen until the reading changes.
        frozen = same and (self._n_same >= d.run_max or by_length or ref_moved or probed
                           or pushed)
        was_frozen = self._n_same >= d.run_max  # frozen in the previous sample
        # A frozen run counts run_max (one past the longest threshold) until the reading
        # changes; one that is not frozen counts up to run_max - 1.
        n_same = ((d.run_max if frozen else min(run, d.run_max - 1)) if same else 0) if valid \
            else self._n_same
        if valid and not same and self._n_same >= 0:
            self._mean_run += d.freeze_alpha * (run - self._mean_run)
            # Within its bound (a mean of runs of at most run_max).
            self._mean_run = min(max(self._mean_run, -float(d.run_max)), float(d.run_max))
        fresh = valid and not frozen
        # The acquisition window after init: the host says the camera is back; an indenter
        # still moving fast after a latch is caught only by an observer that follows it, so
        # every fresh reading corrects the observer (no re-seed, no jump rule).
        acquiring = self._acquire > 0
        consistent = acquiring or (valid and abs(y - self._y_last) <= d.max_jump)
        # After coasting (the camera returning) a reading near the prediction re-seeds the
        # observer, bumplessly, as confirmed far ones do; otherwise it corrects it.
        close = fresh and abs(x_meas - x_hat) <= d.max_jump
        # Further than reseed_jump from the prediction: re-seeded at once too.
        big = abs(x_meas - x_hat) > d.reseed_jump
        near = fresh if acquiring else (close and not coasting and not big)
        n_agree = (min(self._n_agree + 1, d.reseed_frames) if consistent else 1) if fresh else 0
        reseed = not acquiring and ((coasting and fresh and (close or n_agree >= d.reseed_frames))
                                    or (close and big))
        use = near or reseed
        blind_before = self._n_coast  # samples without a used reading before this one
        n_coast = 0 if use else min(self._n_coast + 1, d.latch_n + 1)  # saturates
        # Readings in a row that jump from the one before; the max_rejected-th latches.
        jumped = valid and not consistent
        bad_limit = jumped and self._n_bad >= d.max_rejected - 1
        n_bad = (0 if consistent else self._n_bad + (0 if bad_limit else 1)) if valid \
            else self._n_bad
        self._n_same, self._n_agree, self._n_coast, self._n_bad = n_same, n_agree, n_coast, n_bad
        if valid:
            self._y_last = y
        # Beyond max_dropout without a used reading; up to reseed_frames later while fresh
        # returning readings are being confirmed.
        fault = (self._faulted or (n_coast > d.max_dropout_n and not fresh)
                 or n_coast > d.latch_n or bad_limit)
        self._faulted = fault
        status = ((0 if use else MEAS_REJECTED) | (0 if ref_ok else REF_REJECTED)
                  | (FROZEN if frozen else 0) | (FAULT if fault else 0)
                  | (RESEEDED if reseed else 0))
        # Faulted (latched until init), or frozen in the previous sample (an observer misled by
        # a whole run of frozen readings is not coasted on): the safe state, whose current
        # ramps from the hold current to -i_retract (away from the oocyte); the observer keeps
        # estimating with it.
        # Blind beyond max_coast: the safe state too (the prediction drifts; the fault
        # latches at max_dropout only).
        off = fault or was_frozen or (not use and blind_before >= d.max_coast_n)
        saturated = not off and abs(u) > d.i_max
        if off:
            ramp = min(self._n_safe, d.retract_ramp_n) * (1.0 / d.retract_ramp_n)
            i = self._i_hold + (-d.i_retract - self._i_hold) * ramp
            i = min(max(i, -d.i_max), d.i_max)  # a convex combination: never binds
            # No oocyte held back (the ES-LKF's force on it below F_free): nothing can throw
            # the indenter out, and the unstable spring is quick; the ramp ends at once.
            self._n_safe = d.retract_ramp_n if free else min(self._n_safe + 1, d.retract_ramp_n)
        else:
            i = clamped
            self._n_safe = 0
            if valid and not same and run > 0:
                # The hold current learns where the reading changed: an average over time
                # (hold_tau), each current weighted by the samples it stood for.
                self._i_hold += d.hold_beta * min(float(run), d.hold_n) * (i - self._i_hold)
        if valid and not same:
            self._i_change = i
            self._ref_change = x_capped
        e = x_eff - x_hat
        # Conditional integration: freeze q only while it would push further into the limit;
        # otherwise integrate within |K_i q| <= i_max (q pinned at 0 when K_i = 0). In the
        # safe state q holds (no control action).
        if not off and not (saturated and e * u > 0.0):
            q_max = d.i_max / d.K_i if d.K_i > 0.0 else 0.0
            self.q = min(max(self.q + d.Ts * e, -q_max), q_max)
        # Not a near reading: the observer coasts on its prediction and sets the virtual
        # input's rate z4 to 0 (no reading, no evidence that the disturbance is changing).
        y_obs = x_meas if near else x_hat
        z_next = _mv(d.Ad, z) + _mv(d.Bd, np.array([i, y_obs - d.x_u]))
        if not near:
            z_next[3] = 0.0
        if reseed:
            # Re-seed at the returning reading; the estimate of eq. (11) is kept, so the
            # current does not jump (bumpless).
            z_next[2] += (d.K_m_c / d.m) * (z_next[0] - y)
            z_next[0] = y
        # Every estimate within its bound (finite whatever the inputs, for ever).
        W, V, A, J = d.bounds
        lo, hi = d.x_min - d.x_u, d.x_max - d.x_u
        # The governed reference below starts from the estimate before this bound (the bounds
        # come last in the firmware's step); only the lead's clamp uses the bounded one.
        z0_unbounded = z_next[0]
        z_next = np.array([min(max(z_next[0], lo), hi), min(max(z_next[1], -V), V),
                           min(max(z_next[2], -A), A), min(max(z_next[3], -J), J)])
        self._i_hold = min(max(self._i_hold, -d.i_max), d.i_max)
        self._z = z_next
        # The governed reference: the first used reading after coasting (a re-seed, or a near
        # reading after a dropout or a frozen run); the estimate in the safe state; else on
        # its way to the host's reference, which it joins when a step away.
        # The window ends at a re-seed, in the safe state and at the probe.
        window_left = self._acquire - 1 if self._acquire > 1 else 0
        if reseed:  # the returning reading (or one far from the prediction): from it
            self._gref, self._governing = y + d.x_u - x_ref, True
            window_left = 0
        elif off:
            self._gref, self._governing = z0_unbounded + d.x_u - x_ref, True
            window_left = 0
        elif d.freeze_probe_step > 0.0 and same and run >= d.freeze_min_n and free:
            # The probe: a long run with no oocyte held back moves the law's reference away
            # from the oocyte (towards -x), slowly, from where the indenter is believed to be
            # at the run's freeze_min_n-th sample; a live camera sees the indenter follow.
            start = run - 1 < d.freeze_min_n or not self._governing
            base = z0_unbounded + d.x_u - x_ref if start else self._gref
            probed_gref = base - d.freeze_probe_step
            # The reference's-move rule does not count the probe's own move of the reference.
            self._ref_change += probed_gref - (self._gref if self._governing else 0.0)
            self._gref = probed_gref
            self._governing = True
            window_left = 0
        else:
            step = min(max(self._gref * d.reacquire_rate, -d.reacquire_step), d.reacquire_step)
            # Governing for the rest of the window, else until a step away.
            self._governing = self._governing and (window_left > 0
                                                   or abs(self._gref) > d.reacquire_step)
            self._gref = self._gref - step
        self._acquire = window_left
        # While re-acquiring, within reacquire_lead of the estimate: an indenter caught far
        # beyond where re-acquisition began comes back from where it stopped.
        if self._governing:
            here = z_next[0] + d.x_u - x_ref
            self._gref = min(max(self._gref, here - d.reacquire_lead), here + d.reacquire_lead)
        width = d.x_max - d.x_min
        self._gref = min(max(self._gref, -width), width)
        # The reference at the last change within the field of view's width of x_u.
        self._ref_change = min(max(self._ref_change, d.x_u - width), d.x_u + width)
        self._limited = limited
        # The ES-LKF: corrected by a used reading, coasting otherwise; a re-seed moves its
        # positions to the reading and keeps its velocity and force.
        self.eslkf.update(x_meas if near else None, i)
        if reseed:
            self.eslkf.s[0] = y
            self.eslkf.s[4:] = y
        s_e = self.eslkf.s
        s_e[0] = min(max(s_e[0], lo), hi)
        s_e[4:] = np.minimum(np.maximum(s_e[4:], lo), hi)
        s_e[1] = min(max(s_e[1], -V), V)
        s_e[2] = min(max(s_e[2], -d.m * A), d.m * A)
        s_e[3] = min(max(s_e[3], -d.m * J), d.m * J)
        self._x_ref_last = x_ref
        self._status = (status | (SATURATED if saturated else 0)
                        | (LIMITED if limited and not off else 0))
        return float(i)

    def _I_hat(self, z: np.ndarray) -> float:
        # Eq. (11) written as Kff*z1 + (m/K_e)*z3 rather than (K_m_c*z1 + m*z3)/K_e: the same
        # value to an ulp, but rounded like the feedforward Kff*(x_ref - x_u), so that the
        # bumpless start gives a first current of exactly 0.0, not 1e-17 A.
        return self.Kff * z[0] + self._m_over_K_e * z[2]

    def virtual_input(self) -> float:
        """I_hat [A] of the state now held, eq. (11)."""
        return float(self._I_hat(self._z))

    def position_estimate(self) -> float:
        """x_hat [m] in the camera frame, of the state now held."""
        return float(self._z[0] + self.design.x_u)

    def velocity_estimate(self) -> float:
        """v_hat [m/s] of the state now held."""
        return float(self._z[1])

    def force_estimate(self) -> float:
        """F_hat_Oo [N]: estimate of the oocyte's force ON the indenter, eq. (3)'s sign.

        F_hat = K_e*I_hat + (K_v - K_v_c)*v_hat + (K_m - K_m_c)*(x_hat - x_u), obtained by
        subtracting eq. (6) from eq. (3). Indenting an elastic oocyte it tends to -K_Oo*d
        (negative: the oocyte pushes the indenter back). Some texts write the opposite sign, the
        force applied on the oocyte; this reference follows eq. (3).
        """
        d = self.design
        z1, z2 = self._z[0], self._z[1]
        return float(d.K_e * self.virtual_input() + (d.K_v - d.K_v_c) * z2
                     + (d.K_m - d.K_m_c) * z1)

    def force_eslkf(self) -> float:
        """The ES-LKF's F_hat_Oo [N] of the state now held, eq. (3)'s sign."""
        return self.eslkf.force()

    def status(self) -> int:
        """Status word of the last step: the VIRCO_STATUS_* bits."""
        return int(self._status)

    def run(self, x_meas, x_ref) -> dict[str, np.ndarray]:
        """Run an open-loop trajectory from the current state (call :meth:`init` first).

        Parameters
        ----------
        x_meas, x_ref : array_like, shape (N,)
            Measurements and references [m], one per sample (broadcast against each other).

        Returns
        -------
        dict of ndarray (N,)
            ``'i'`` the current of step k; ``'virtual_input'``, ``'position_estimate'``,
            ``'force_estimate'``, ``'status'`` as the accessors return them right after step k
            (i.e. of the state z_{k+1}).
        """
        x_meas, x_ref = np.broadcast_arrays(np.asarray(x_meas, float), np.asarray(x_ref, float))
        n = x_meas.size
        out = {k: np.empty(n) for k in
               ("i", "virtual_input", "position_estimate", "force_estimate", "force_eslkf")}
        out["status"] = np.empty(n, dtype=np.uint32)
        for k, (xm, xr) in enumerate(zip(x_meas.ravel(), x_ref.ravel())):
            out["i"][k] = self.step(float(xm), float(xr))
            out["virtual_input"][k] = self.virtual_input()
            out["position_estimate"][k] = self.position_estimate()
            out["force_estimate"][k] = self.force_estimate()
            out["force_eslkf"][k] = self.force_eslkf()
            out["status"][k] = self._status
        return out


# -- the force measurement: ES-LKF and force limit ------------------------------------------------
#
# Like the controller above, the force measurement shares nothing with the CasADi design path
# (``design/eslkf.py``, ``design/force_limit.py``): it reads the physical parameters from a
# device and derives the filter on its own, with :func:`scipy.linalg.expm` for the exact
# discretisation and :func:`scipy.linalg.solve_discrete_are` (generalised Schur vectors) for the
# Riccati equation (the design solves it by a doubling iteration of its own,
# ``design/exact.py``).
#
# The ES-LKF (extended-state linear Kalman filter)
# ------------------------------------------------
# Model: eq. (3) driven by the coil current, with the oocyte's force ``F_Oo`` an extended state
# whose second derivative is white noise of intensity ``q`` [N²/s³] (an integrated random walk)::
#
#     x' = v
#     v' = (K_e i + F - K_v v - K_m (x - x_u)) / m
#     F' = dF
#     dF' = w,            E[w(t) w(s)] = q δ(t - s)
#
# sampled exactly with the current held over the sample, plus ``L`` delay states for the
# camera's latency of ``L`` frames: the reading of sample k is ``y_k = x(t_{k-L}) + n_k``,
# ``E[n²] = sigma²``. State ``s = [x - x_u, v, F, dF, x_{k-1} - x_u, ..., x_{k-L} - x_u]``.
#
# Per sample, with the current ``i_k`` the controller applied and the reading ``y_k``::
#
#     s_{k|k}   = s_{k|k-1} + K (y_k - x_u - C s_{k|k-1})      (skipped when y_k was rejected)
#     s_{k+1|k} = A s_{k|k} + B i_k
#
# with the steady-state gain ``K = P C' (C P C' + sigma²)^-1`` of the a-priori covariance ``P``
# of the discrete algebraic Riccati equation. After step k the state held is ``s_{k+1|k}``, the
# prediction for t_{k+1}, as for the GeLESO (docs/firmware.md, "Timing").
#
# The force limiter
# -----------------
# :class:`ReferenceController` runs this filter beside its observer and caps its reference with
# it. ``P_hat = -F_hat`` is the force the indenter applies to the oocyte. Once it has reached
# ``F_max/2``, the reference is capped before the law::
#
#     x_cap_k = x_hat_k + (F_max - P_hat_k) / K_limit
#     x_brake_k = x_cap_k - limit_brake v_hat_k
#     x_eff_k = min(x_ref_k, x_brake_k)      (LIMITED when x_cap_k < x_ref_k)
#
# ``x_ref_k`` is the reference after validation (a rejected one, or any while the observer
# coasted, is replaced by the last one, which the cap never changes), ``x_hat_k`` and
# ``v_hat_k`` the GeLESO's position and speed estimates, ``P_hat_k`` the ES-LKF's prediction,
# all held before the sample, ``K_limit`` the stiffest oocyte the limit is for; the capped
# reference is kept inside the field of view, ``x_eff_k >= x_min``. On an elastic oocyte no
# stiffer than ``K_limit`` a reference at the cap asks for at most ``F_max``; while limited the
# integrator integrates ``(F_max - P_hat)/K_limit - limit_brake v_hat``, so the force settles at
# ``F_max`` exactly. The brake makes an approach slow down before the cap: the loop's momentum
# would otherwise carry a reference that stops at the cap past it. The filter coasts when the
# observer does not use a reading, and a re-seed of the observer moves the filter's positions
# to the reading.

# The reference's own internal units (µm, µm/s, nN, nN/s): the covariances then span a few
# decades instead of twenty.
_UNITS = np.array([1e-6, 1e-6, 1e-9, 1e-9])


def eslkf_model(m: float, K_v: float, K_m: float, K_e: float, Ts: float, q: float,
                latency: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The discrete ES-LKF model in SI units.

    Returns
    -------
    A : (4+L, 4+L) ndarray
    B : (4+L,) ndarray
        Response to one ampere held over the sample.
    Q : (4+L, 4+L) ndarray
        Covariance of the sampled process noise, ``∫_0^Ts e^{Ac t} G q G' e^{Ac' t} dt`` (Van
        Loan's exponential).
    C : (4+L,) ndarray
        Reads ``x(t_{k-L}) - x_u``.
    """
    L = int(latency)
    Ac = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-K_m / m, -K_v / m, 1.0 / m, 0.0],
                   [0.0, 0.0, 0.0, 1.0],
                   [0.0, 0.0, 0.0, 0.0]])
    Bc = np.array([0.0, K_e / m, 0.0, 0.0])
    G = np.array([0.0, 0.0, 0.0, 1.0])
    # In the internal units every entry is of order 1e3 at most: expm needs no balancing.
    As = Ac * _UNITS[None, :] / _UNITS[:, None]
    Bs = Bc / _UNITS
    Gs = G / _UNITS
    M = np.zeros((5, 5))
    M[:4, :4] = As * Ts
    M[:4, 4] = Bs * Ts
    E = _expm(M)
    Ad, Bd = E[:4, :4], E[:4, 4]
    V = np.zeros((8, 8))
    V[:4, :4] = -As * Ts
    V[:4, 4:] = np.outer(Gs, Gs) * q * Ts
    V[4:, 4:] = As.T * Ts
    W = _expm(V)
    Qd = _mm(Ad, W[:4, 4:])
    Qd = 0.5 * (Qd + Qd.T)
    n = 4 + L
    A = np.zeros((n, n))
    A[:4, :4] = Ad * _UNITS[:, None] / _UNITS[None, :]
    B = np.zeros(n)
    B[:4] = Bd * _UNITS
    Q = np.zeros((n, n))
    Q[:4, :4] = Qd * _UNITS[:, None] * _UNITS[None, :]
    if L:
        A[4, 0] = 1.0
        for j in range(1, L):
            A[4 + j, 4 + j - 1] = 1.0
    C = np.zeros(n)
    C[0 if L == 0 else 3 + L] = 1.0
    return A, B, Q, C


def _refined_dare(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: float, P0: np.ndarray
                  ) -> np.ndarray:
    """The filter's Riccati solution, scipy's (QZ) refined by Newton's method in mpmath.

    ``P = A P A' - A P C' (C P C' + R)^-1 C P A' + Q``. From scipy's solution (exact to ~1e-15,
    in its last bits a function of the BLAS kernel) each Newton step solves the Stein equation
    ``P = F P F' + Q + A K R K' A'`` of the gain ``K = P C'/(C P C' + R)``, ``F = A (I - K C)``,
    by its Kronecker form; two steps reach the working precision, and the result, rounded to
    the nearest double, no longer depends on the starting point's last bits. (Cached by the
    problem's bytes: a test builds many references of one device.)
    """
    key = (A.tobytes(), C.tobytes(), Q.tobytes(), float(R), A.shape)
    if key not in _DARE_CACHE:
        _DARE_CACHE[key] = _newton_dare(A, C, Q, R, P0)
        _DARE_CACHE[key].setflags(write=False)
    return _DARE_CACHE[key]


_DARE_CACHE: dict = {}


def _newton_dare(A, C, Q, R, P0):
    import mpmath

    n = A.shape[0]
    with mpmath.workdps(_MP_DIGITS):
        Am, Qm = mpmath.matrix(A.tolist()), mpmath.matrix(Q.tolist())
        Cm = mpmath.matrix([[float(c)] for c in C])
        P = mpmath.matrix(P0.tolist())
        I = mpmath.eye(n)
        for _ in range(2):
            K = P * Cm / ((Cm.T * P * Cm)[0, 0] + R)
            F = Am * (I - K * Cm.T)
            rhs = Qm + Am * K * K.T * Am.T * R
            # vec(P) = (I - F kron F)^-1 vec(rhs)
            big = mpmath.matrix(n * n, n * n)
            for a in range(n):
                for b in range(n):
                    for c in range(n):
                        for d in range(n):
                            big[a * n + b, c * n + d] = ((1 if (a, b) == (c, d) else 0)
                                                         - F[a, c] * F[b, d])
            vec = mpmath.lu_solve(big, mpmath.matrix([rhs[a, b] for a in range(n)
                                                      for b in range(n)]))
            P = mpmath.matrix(n, n)
            for a in range(n):
                for b in range(n):
                    P[a, b] = (vec[a * n + b] + vec[b * n + a]) / 2
        return np.array([[_mp_round(P[a, b]) for b in range(n)] for a in range(n)])


class ReferenceESLKF:
    """The ES-LKF, step by step, in float64 (the firmware's ``virco_force_eslkf``).

    Parameters
    ----------
    device : virco.design.device.Device
        Reads ``m, K_v, K_m, K_e, x_u, Ts`` and ``[force]``: ``sigma_camera``,
        ``q_force_rate``, ``latency``.
    """

    def __init__(self, device):
        self.m, self.K_v, self.K_m, self.K_e = (float(getattr(device, k))
                                                for k in ("m", "K_v", "K_m", "K_e"))
        self.x_u, self.Ts = float(device.x_u), float(device.Ts)
        self.sigma = float(device.sigma_camera)
        self.q = float(device.q_force_rate)
        self.latency = int(device.latency)
        self.A, self.B, self.Q, self.C = eslkf_model(self.m, self.K_v, self.K_m, self.K_e,
                                                     self.Ts, self.q, self.latency)
        # Riccati on the internal units, back to SI.
        u = np.concatenate([_UNITS, np.full(self.latency, 1e-6)])
        As = self.A * u[None, :] / u[:, None]
        Qs = self.Q / u[:, None] / u[None, :]
        Cs = self.C * u / 1e-6
        Ps = _refined_dare(As, Cs, Qs, (self.sigma / 1e-6) ** 2,
                           scipy.linalg.solve_discrete_are(
                               As.T, Cs[:, None], Qs, np.array([[(self.sigma / 1e-6) ** 2]])))
        self.P = Ps * u[:, None] * u[None, :]
        S = _vv(self.C, _mv(self.P, self.C)) + self.sigma**2
        self.K = _mv(self.P, self.C) / S
        self.n = self.A.shape[0]
        self.s = np.zeros(self.n)

    def init(self, x_meas: float) -> None:
        """At rest at the first reading, no force: ``s = [x^m - x_u, 0, 0, 0, x^m - x_u, ...]``."""
        d = float(x_meas) - self.x_u
        self.s = np.zeros(self.n)
        self.s[0] = d
        self.s[4:] = d

    def update(self, y: float | None, i: float) -> None:
        """One sample: correct with the reading ``y`` [m] (None: rejected, coast), then
        predict with the current ``i`` [A] held over the sample."""
        s = self.s
        if y is not None:
            s = s + self.K * (float(y) - self.x_u - _vv(self.C, s))
        self.s = _mv(self.A, s) + self.B * float(i)

    def force(self) -> float:
        """F_hat_Oo [N] of the state now held (eq. (3)'s sign: <= 0 pressing an oocyte)."""
        return float(self.s[2])

    def position(self) -> float:
        """x_hat [m] of the state now held, camera frame."""
        return float(self.s[0] + self.x_u)
