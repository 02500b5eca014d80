"""The ES-LKF: an extended-state linear Kalman filter of the oocyte's force, symbolic in CasADi.

The paper measures ``F_Oo`` with an ES-LKF (its ref. [9]) that it does not detail; this is the
one virco designs (docs/design.md, "The ES-LKF"). Its model is the indenter (3) driven by the
coil current, with the force an *extended state* whose rate is an integrated random walk::

    x' = v,   m v' = K_e i + F - K_v v - K_m (x - x_u),   F' = dF,   dF' = w

``w`` white with intensity ``q_force_rate`` [N²/s³]. The camera reads the position with a
latency of ``latency`` frames and white noise of RMS ``sigma_camera``, so the filter carries
the last ``latency`` positions as delay states. The state is, in SI units,

    s = [x - x_u, v, F, dF, x_{k-1} - x_u, ..., x_{k-latency} - x_u]

and the filter runs in predictor form, like the GeLESO (docs/firmware.md, "Timing")::

    s_{k+1} = A (s_k + K (y_k - x_u - C s_k)) + B i_k  =  Ad s_k + Bd [i_k, y_k - x_u]

``A, B`` the exact zero-order hold of the continuous model, ``Q`` its sampled process noise
(Van Loan), ``K`` the steady-state Kalman gain from the discrete algebraic Riccati equation
(:func:`virco.design.exact.solve_dare`), all of it in high precision and rounded once
(docs/design.md, "Reproducible constants"). A rejected reading is replaced by
the prediction ``x_u + C s_k``: the filter coasts on ``A s_k + B i_k``.

Scaling (docs/design.md, "Scaling"): the firmware holds ``ss = S^-1 s`` with
``S = x_scale diag(1, w_f, m w_f^2, m w_f^3, 1, ...)`` and ``w_f = (q / (m^2 sigma^2 Ts))^(1/8)``,
the filter's natural bandwidth (a chain of four integrators driven by ``w/m`` and observed
through noise of density ``sigma^2 Ts``). Every entry of the scaled continuous matrix is then
of order ``w_f`` or ``K_m/(m w_f)``.
"""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np

from . import model
from .device import Device
from . import exact
from .synthesis import X_SCALE

__all__ = ["ESLKF", "continuous_model", "make_eslkf"]

def continuous_model(sym: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``(A_c, B_c, G_c)`` of the extended model, state ``[x - x_u, v, F_Oo, dF_Oo/dt]``.

    Obtained by differentiating eq. (3) (:func:`virco.design.model.plant_rhs`): ``B_c`` is the
    coil current's column, ``G_c`` the one of the white noise driving ``dF_Oo/dt``.
    """
    f = model.plant_rhs(sym)
    x, v, F, dF, i = (ca.SX.sym(n) for n in ("x", "v", "F_Oo", "dF_Oo", "i"))
    xi = ca.vertcat(x, v, F, dF)
    p = ca.vertcat(*sym.values())
    xv_dot = f(ca.vertcat(x + sym["x_u"], v), i, F, p)  # x is measured from x_u
    rhs = ca.vertcat(xv_dot, dF, 0)
    return ca.jacobian(rhs, xi), ca.jacobian(rhs, i), ca.vertcat(0, 0, 0, 1)


@dataclasses.dataclass(frozen=True)
class ESLKF:
    """A steady-state ES-LKF of a device (SI units unless a name says ``_s``, scaled).

    Attributes
    ----------
    latency : int
        Delay states (camera latency in frames).
    sigma, q : float
        Camera noise RMS [m] and force-rate intensity [N²/s³].
    A, B, Q, C : ndarray
        Discrete model: ``s_{k+1} = A s_k + B i_k + w_k``, ``E[w w'] = Q``, ``y_k - x_u = C s_k +
        n_k``.
    P : ndarray
        A-priori steady-state covariance (Riccati solution) [SI].
    K : ndarray
        Measurement-update gain ``P C' / (C P C' + sigma^2)``.
    Ad, Bd : ndarray
        Predictor form ``s_{k+1} = Ad s_k + Bd [i_k, y_k - x_u]``.
    S : ndarray
        Diagonal of the state scaling ``s = diag(S) ss``; ``w_f`` the bandwidth it uses [rad/s].
    Ad_s, Bd_s : ndarray
        Predictor form on the scaled state, input ``[i_k, (y_k - x_u)/x_scale]``.
    A_s, B_s : ndarray
        The model ``A, B`` on the scaled state (the coasting step ``ss A_s + B_s i``).
    poles : ndarray
        Eigenvalues of ``Ad`` (the filter's error dynamics ``A (I - K C)``).
    force_std : float
        Stationary standard deviation of the force error of the prediction [N], ``sqrt(P[2,2])``
        (for the model's own noise; the closed-loop figures are in docs/design.md).
    """

    latency: int
    sigma: float
    q: float
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    C: np.ndarray
    P: np.ndarray
    K: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    S: np.ndarray
    w_f: float
    Ad_s: np.ndarray
    Bd_s: np.ndarray
    A_s: np.ndarray
    B_s: np.ndarray
    poles: np.ndarray

    def __post_init__(self):
        # One filter serves every caller of make_eslkf with the same device: read-only.
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value.setflags(write=False)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def force_std(self) -> float:
        return float(np.sqrt(self.P[2, 2]))

    def to_json(self) -> dict:
        """For ``design.json``."""
        return {
            "state": ["x - x_u", "v", "F_Oo", "dF_Oo/dt"]
                     + [f"x(t_k-{j}) - x_u" for j in range(1, self.latency + 1)],
            "sigma_camera": self.sigma, "q_force_rate": self.q, "latency": self.latency,
            "A": self.A.tolist(), "B": self.B.tolist(), "Q": self.Q.tolist(),
            "C": self.C.tolist(), "P": self.P.tolist(), "K": self.K.tolist(),
            "Ad": self.Ad.tolist(), "Bd": self.Bd.tolist(),
            "scaling": {"x_scale": X_SCALE, "w_f": self.w_f, "S": self.S.tolist(),
                        "Ad_s": self.Ad_s.tolist(), "Bd_s": self.Bd_s.tolist()},
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "poles_modulus": np.abs(self.poles).tolist(),
            "force_std": self.force_std,
        }


def make_eslkf(device: Device) -> ESLKF:
    """Design the steady-state ES-LKF of a validated device (its ``[force]`` section).

    A generate needs the filter more than once (the firmware's law, the force-limited loop's
    check, the hold check): it is designed once per device and process, and the same
    (read-only) :class:`ESLKF` returned for a device of the same values, every one of them
    compared by its ``repr`` (so ``-0.0`` is not ``0.0``, nor ``1`` ``1.0``).
    """
    return _designed(_DeviceKey(device))


class _DeviceKey:
    """A device, hashed and compared by the exact values of all its keys."""

    def __init__(self, device: Device):
        self.device = device
        self._key = tuple(sorted((k, repr(v)) for k, v in device.values.items()))
        self._hash = hash(self._key)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other) -> bool:
        return isinstance(other, _DeviceKey) and self._key == other._key


@functools.lru_cache(maxsize=8)
def _designed(key: _DeviceKey) -> ESLKF:
    return _design(key.device)


def _design(device: Device) -> ESLKF:
    # Every number in high precision from the device's values, rounded once
    # (design/exact.py): the firmware's constants are the same bits on every machine.
    sym = model.symbols()
    A_sym, B_sym, G_sym = continuous_model(sym)
    m, Ts = float(device.m), float(device.Ts)
    sigma, q, L = float(device.sigma_camera), float(device.q_force_rate), int(device.latency)
    w_f = exact.scalar(lambda mp: (mp.mpf(q) / (mp.mpf(m) ** 2 * mp.mpf(sigma) ** 2
                                                 * mp.mpf(Ts))) ** (mp.mpf(1) / 8))
    n = 4 + L
    S = np.concatenate([exact.rounded(lambda: [exact.mp().mpf(X_SCALE) * f for f in (
        1, w_f, exact.mp().mpf(m) * exact.mp().mpf(w_f) ** 2,
        exact.mp().mpf(m) * exact.mp().mpf(w_f) ** 3)]), np.full(L, X_SCALE)])
    C = np.zeros(n)
    C[0 if L == 0 else 3 + L] = 1.0
    C_s = C * S / X_SCALE                           # reads (y - x_u)/x_scale: 0 or 1
    in_scale = (1.0, X_SCALE)

    def compute():
        mp = exact.mp()
        A_c = model.numeric_exact(A_sym, sym, device)
        B_c = model.numeric_exact(B_sym, sym, device)
        G_c = model.numeric_exact(G_sym, sym, device)
        Sm = [mp.mpf(v) for v in S]
        As = mp.matrix(4, 4)
        Bs = mp.matrix(4, 1)
        Gs = mp.matrix(4, 1)
        for r in range(4):
            for c in range(4):
                As[r, c] = A_c[r, c] * Sm[c] / Sm[r]
            Bs[r, 0] = B_c[r, 0] / Sm[r]
            Gs[r, 0] = G_c[r, 0] / Sm[r]
        Ad4, Bd4 = exact.zoh(As, Bs, Ts)
        # Van Loan: exp([[-A, G q G'], [0, A']] Ts) = [[., F12], [0, F22]], Q = F22' F12.
        V = mp.zeros(8, 8)
        GqG = Gs * Gs.T * (mp.mpf(q) * Ts)
        for r in range(4):
            for c in range(4):
                V[r, c] = -As[r, c] * Ts
                V[r, 4 + c] = GqG[r, c]
                V[4 + r, 4 + c] = As[c, r] * Ts
        E = exact.expm(V)
        Qd4 = E[4:, 4:].T * E[:4, 4:]
        A_s = mp.zeros(n, n)
        B_s = mp.zeros(n, 1)
        Q_s = mp.zeros(n, n)
        for r in range(4):
            for c in range(4):
                A_s[r, c] = Ad4[r, c]
                Q_s[r, c] = (Qd4[r, c] + Qd4[c, r]) / 2
            B_s[r, 0] = Bd4[r, 0]
        for j in range(L):
            A_s[4 + j, 0 if j == 0 else 3 + j] = 1     # the delay line of positions
        Cm = exact.matrix(C_s)
        R_s = (mp.mpf(sigma) / X_SCALE) ** 2
        P_s = exact.solve_dare(A_s.T, Cm, Q_s, exact.matrix(R_s))
        K_s = P_s * Cm / ((Cm.T * P_s * Cm)[0, 0] + R_s)
        AK = A_s * K_s
        Ad_s = A_s - AK * Cm.T
        Bd_s = mp.zeros(n, 2)
        for r in range(n):
            Bd_s[r, 0] = B_s[r, 0]
            Bd_s[r, 1] = AK[r, 0]

        def si(M, right):
            out = mp.matrix(M.rows, M.cols)
            for r in range(M.rows):
                for c in range(M.cols):
                    out[r, c] = M[r, c] * Sm[r] / right[c]
            return out
        Sm_n = [mp.mpf(v) for v in S]
        return {"A_s": A_s, "B_s": B_s, "Q_s": Q_s, "P_s": P_s, "K_s": K_s, "Ad_s": Ad_s,
                "Bd_s": Bd_s, "A": si(A_s, Sm_n), "B": si(B_s, [mp.mpf(1)]),
                "Q": si(Q_s.T, [mp.mpf(1) / v for v in Sm_n]).T,
                "P": si(P_s.T, [mp.mpf(1) / v for v in Sm_n]).T,
                "K": si(K_s, [mp.mpf(X_SCALE)]),
                "Ad": si(Ad_s, Sm_n), "Bd": si(Bd_s, [mp.mpf(v) for v in in_scale]),
                "poles": exact.eigvals(Ad_s)}

    e = exact.rounded(compute)
    return ESLKF(
        latency=L, sigma=sigma, q=q,
        A=e["A"], B=e["B"].ravel(), Q=e["Q"], C=C, P=e["P"], K=e["K"].ravel(),
        Ad=e["Ad"], Bd=e["Bd"], S=S, w_f=w_f, Ad_s=e["Ad_s"], Bd_s=e["Bd_s"],
        A_s=e["A_s"], B_s=e["B_s"].ravel(),
        poles=np.array(sorted(e["poles"], key=lambda c: (abs(c), c.imag))),
    )
