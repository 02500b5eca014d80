"""The force measurement's arithmetic at one sample, as CasADi pieces of the firmware's step.

:mod:`virco.design.control_law` builds the step from these, so that the ES-LKF and the force
limit are generated with the GeLESO by the same printer (float and double), every constant an
entry of the same parameter table. The semantics (docs/firmware.md; the reference is
:class:`virco.harness.reference.ReferenceController`):

* before the law: once the force on the oocyte ``-F_hat`` has reached ``F_max/2`` the
  validated reference ``dref`` (scaled, ``(x_ref - x_u)/x_scale``) is capped,
  ``dref_eff = max(min(dref, brake), dx_min)`` with
  ``cap = zs0 + (F_max + F_hat)/(K_limit x_scale)`` and ``brake = cap - limit_brake v_hat/x_scale``
  (:func:`force_limit`); LIMITED is ``dref > cap``, with its hysteresis;
* after the law: the ES-LKF advances with the current applied and the reading, or coasts on
  its prediction when the reading was rejected (:func:`eslkf_update`);
* the accessor reads ``F_hat = S_2 ss_2`` (:func:`eslkf_force`).
"""

from __future__ import annotations

import casadi as ca

from . import exact
from .eslkf import ESLKF
from .synthesis import X_SCALE

__all__ = ["eslkf_state_names", "eslkf_update", "eslkf_force", "eslkf_bounds", "force_limit",
           "limit_values",
           "eslkf_step"]


def eslkf_state_names(eslkf: ESLKF) -> tuple[str, ...]:
    """Names of the ES-LKF's scaled states, for the C struct's documentation."""
    names = ["es1: (x - x_u)/x_scale", "es2: v/(w_f x_scale)", "es3: F_Oo/(m w_f^2 x_scale)",
             "es4: dF_Oo/(m w_f^3 x_scale)"]
    names += [f"es{5 + j}: (x(t_k-{j + 1}) - x_u)/x_scale" for j in range(eslkf.latency)]
    return tuple(names)


def eslkf_update(t, eslkf: ESLKF, ss: ca.SX, i: ca.SX, dmeas: ca.SX, meas_ok: ca.SX) -> ca.SX:
    """``ss_next = Ad_s ss + Bd_s [i, y]``; ``y`` the scaled reading, or the filter's own
    prediction of it when the reading was rejected (then ``ss_next = A_s ss + B_s i``)."""
    Ad = t.matrix("Ae", eslkf.Ad_s, "ES-LKF predictor matrix on the scaled state")
    Bd = t.matrix("Be", eslkf.Bd_s, "ES-LKF input matrix, input [i, (x^m - x_u)/x_scale]")
    read = 0 if eslkf.latency == 0 else 3 + eslkf.latency
    y = ca.if_else(meas_ok, dmeas, ss[read])
    return Ad @ ss + Bd @ ca.vertcat(i, y)


def eslkf_force(t, eslkf: ESLKF, ss: ca.SX) -> ca.SX:
    """The ES-LKF's ``F_hat_Oo`` [N] (eq. (3)'s sign) of the scaled state."""
    return t.scalar("F_scale_e", eslkf.S[2], "ES-LKF force per scaled state es3 [N]") * ss[2]


def force_limit(t, device, eslkf: ESLKF, zs0: ca.SX, zs1: ca.SX, v_scale: float, ss: ca.SX,
                dref: ca.SX, x_lo: float, was_limited: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The law's reference (scaled), the reference capped at the cap alone (the one the
    frozen-camera detector compares: it does not carry the speed estimate's noise) and the
    LIMITED truth value; ``x_lo`` [m] is the lower edge of the field of view the law uses,
    ``v_scale`` the GeLESO's speed per unit of ``zs1``.

    ``cap = zs0 + a + b ss_2`` with ``a = F_max/(K_limit x_scale)``, ``b = S_2/(K_limit x_scale)``:
    the GeLESO's position plus the force headroom ``(F_max - P_hat)/K_limit``, ``P_hat = -F_hat``.
    Once armed the reference is held at ``brake = cap - c zs1``,
    ``c = limit_brake v_scale/x_scale``: an approach at speed ``v`` stops ``limit_brake v`` short
    of the cap, so that the loop's momentum carries it to the cap rather than past it. LIMITED
    means the reference reached the cap itself.
    """
    v = limit_values(device, eslkf)
    a = t.scalar("cap_a", v["cap_a"],
                 "F_max/(K_limit x_scale): the cap's headroom at zero force [um]")
    b = t.scalar("cap_b", v["cap_b"], "ES-LKF force per es3 over K_limit x_scale [um]")
    c = t.scalar("brake_s", exact.scalar(
                     lambda mp: mp.mpf(device.limit_brake) * mp.mpf(v_scale) / X_SCALE),
                 "limit_brake times the GeLESO's speed per zs2 over x_scale: the brake's "
                 "distance per unit of zs2 [um]")
    lo = t.scalar("dx_min", exact.scalar(
                      lambda mp: (mp.mpf(x_lo) - mp.mpf(device.x_u)) / X_SCALE),
                  "(x_min - x_u)/x_scale: the capped reference stays in the field of view [um]")
    arm = t.scalar("arm_s", v["arm_s"],
                   "es3 at which the limit arms: a force of F_max/2 on the oocyte")
    hyst = t.scalar("limit_hyst_s", v["limit_hyst_s"],
                    "limit_hysteresis*F_max/(K_limit x_scale): LIMITED is released once the "
                    "reference is this far below the cap [um]")
    release = t.scalar("release_s", v["release_s"],
                       "es3 below which LIMITED is released: a force of "
                       "(1/2 - limit_hysteresis) F_max on the oocyte")
    armed = ss[2] <= arm
    cap = zs0 + a + b * ss[2]
    brake = cap - c * zs1
    braking = ca.logic_and(armed, dref > brake)
    held_back = ca.if_else(brake < lo, lo, brake)
    capping = ca.logic_and(armed, dref > cap)
    capped = ca.if_else(capping, ca.if_else(cap < lo, lo, cap), dref)
    # The bit with hysteresis: once set it holds while the reference stays within hyst of the
    # cap and the force above release.
    held = _and3(was_limited, ss[2] <= release, dref > cap - hyst)
    return ca.if_else(braking, held_back, dref), capped, ca.logic_or(capping, held)


def _and3(a, b, c):
    return ca.logic_and(ca.logic_and(a, b), c)


def limit_values(device, eslkf: ESLKF) -> dict[str, float]:
    """The parameter table's entries of :func:`force_limit` that follow ``F_max`` and
    ``K_limit``, by name: all of the law that depends on them (a law's limit can be moved by
    these values alone, :mod:`virco.design.assurance`)."""
    F_max, K_limit, S2 = float(device.F_max), float(device.K_limit), float(eslkf.S[2])
    return {"cap_a": exact.scalar(lambda mp: mp.mpf(F_max) / (mp.mpf(K_limit) * X_SCALE)),
            "cap_b": exact.scalar(lambda mp: mp.mpf(S2) / (mp.mpf(K_limit) * X_SCALE)),
            "arm_s": exact.scalar(lambda mp: -mp.mpf(F_max) / 2 / mp.mpf(S2)),
            "limit_hyst_s": exact.scalar(lambda mp: mp.mpf(device.limit_hysteresis)
                                         * mp.mpf(F_max) / (mp.mpf(K_limit) * X_SCALE)),
            "release_s": exact.scalar(lambda mp: -(mp.mpf(1) / 2 - mp.mpf(device.limit_hysteresis))
                                      * mp.mpf(F_max) / mp.mpf(S2))}


def eslkf_step(t, eslkf: ESLKF, x_u: ca.SX, inv_x_scale: ca.SX) -> tuple[list, ca.SX]:
    """Inputs ``[es, i, x_meas, flags]`` and next state of the ES-LKF's own step function.

    The firmware runs it right after the control law's step (the wrapper passes the current
    applied and, as the integer ``flags``, 1 when the observer used the reading without a
    re-seed, -1 when it re-seeded, 0 when it coasted), so that the law's values are no longer
    live while the filter is computed. ``(x_meas - x_u) * inv_x_scale`` is the law's own
    scaled reading.
    """
    es = ca.SX.sym("es", eslkf.n)
    i = ca.SX.sym("i")
    x_meas = ca.SX.sym("x_meas")
    flags = ca.SX.sym("flags", 1)
    dmeas = (x_meas - x_u) * inv_x_scale
    reseed = flags[0] < 0
    pred = eslkf_update(t, eslkf, es, i, dmeas, flags[0] > 0)
    nxt = ca.vertcat(ca.if_else(reseed, dmeas, pred[0]), pred[1:4],
                     *[ca.if_else(reseed, dmeas, pred[4 + j]) for j in range(eslkf.latency)])
    return [es, i, x_meas, flags], nxt


def eslkf_bounds(t, eslkf: ESLKF, bounds, m: float, dx_hi: ca.SX) -> list:
    """Upper bounds of the ES-LKF's scaled states (their lower bounds are the negatives, the
    positions' the field of view's lower edge), from the state bounds of
    :func:`virco.design.control_law.state_bounds`: the velocity's, the mass times the
    acceleration's (a force), the mass times its rate's."""
    S = eslkf.S
    hi = [t.scalar("es_bound_1", exact.scalar(lambda mp: mp.mpf(bounds[1]) / mp.mpf(S[1])),
                   "bound of |es1|: the speed that crosses the field of view in one sample"),
          t.scalar("es_bound_2", exact.scalar(
              lambda mp: mp.mpf(m) * mp.mpf(bounds[2]) / mp.mpf(S[2])),
              "bound of |es2|: the mass times the acceleration bound"),
          t.scalar("es_bound_3", exact.scalar(
              lambda mp: mp.mpf(m) * mp.mpf(bounds[3]) / mp.mpf(S[3])),
              "bound of |es3|: the mass times the acceleration's rate bound")]
    return [dx_hi, *hi, *([dx_hi] * eslkf.latency)]

