"""The discrete closed loop of the firmware with the indenter, as a batch of linear systems.

One model serves the robust-stability certificate, the stability margins and the noise figures,
so all three analyse the same loop. It is the firmware of :mod:`virco.design.control_law`
*unsaturated*, sampled exactly:

* plant, eq. (4), with an elastic oocyte ``K_Oo`` touching at ``x_u`` and the true parameters
  ``m, K_v, K_m, K_e`` (which may deviate from the device's), the coil current held over each
  sample (exact zero-order hold);
* camera: exposure ``y_k = x(t_k) - x_u + n_k`` (``n`` the camera noise); with a latency of ``j``
  samples the observer receives ``y_{k-j}``;
* control law at sample k, from the state held *before* the sample (the firmware's order)::

      i_k     = Kff r_k + K_i q_k - I_hat(z_k)          r_k = x_ref_k - x_u
      q_{k+1} = q_k + Ts (r_k - z1_k)
      z_{k+1} = Ad z_k + Bd [i_k, y_{k-j}]

  with the controller's constants (``Kff``, ``Ad``, ``Bd``, eq. (11)) from the *nominal* design.

State, in order: plant ``[x - x_u, x']``, observer ``z`` (4), integrator ``q`` (left out when
``K_i = 0``: it then feeds nothing back), and a shift register of the last ``latency_max``
exposures ``[y_{k-1}, ..., y_{k-latency_max}]``. The
register is always ``latency_max`` long so that loops of every latency stack into one array;
entries a shorter latency does not read add eigenvalues at 0, which leave the spectral radius
alone.

Everything is returned on a *scaled* state (positions in µm, velocities in µm per 1/w0, the
observer as in :mod:`virco.design.synthesis`): in SI units the matrices span ~14 decades
(docs/design.md, "Scaling"), which costs the Lyapunov solver and the eigenvalue routine accuracy.
Inputs and outputs stay in SI units.

Every entry is an IEEE-754 sum, product or quotient of the design's doubles in an order this
code fixes (the plant's exponential included, :func:`virco.design.discretize.expm`), never a
BLAS routine: the same device gives the same matrices to the last bit on every machine, and
the figures computed exactly from them are the same numbers everywhere (docs/design.md,
"Reproducible constants").
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .discretize import expm
from .synthesis import X_SCALE, Design

__all__ = ["PLANT_PARAMETERS", "Loop", "plant_zoh", "closed_loop", "latencies"]

#: The plant parameters a loop may perturb, in the order of the ``factors`` argument.
PLANT_PARAMETERS = ("m", "K_v", "K_m", "K_e")

#: Index of the first observer state and of the integrator in the loop state.
_Z, _Q, _B = 2, 6, 7


@dataclasses.dataclass(frozen=True)
class Loop:
    """A batch of discrete closed loops on the scaled state ``s`` (SI state = ``scale * s``).

    Attributes
    ----------
    A_open : (..., n, n) ndarray
        Loop broken at the coil current: the plant receives an external current ``w_k``
        while the firmware runs on (its observer is fed the firmware's own command ``i_k``).
    B_plant : (..., n) ndarray
        Where ``w_k`` [A] enters (the plant rows only).
    H_current : (n,) ndarray
        The firmware's command ``i_k`` [A] from the state (no direct feedthrough: the law uses
        the state held before the sample).
    G_ref : (..., n) ndarray
        Closed-loop input of ``r_k = x_ref_k - x_u`` [m]; the command also carries ``Kff r_k``.
    G_noise : (..., n) ndarray
        Closed-loop input of the camera noise ``n_k`` [m].
    H_position : (n,) ndarray
        True position ``x - x_u`` [m].
    H_estimate : (n,) ndarray
        Observer position estimate ``x_hat - x_u`` [m].
    scale : (n,) ndarray
        SI value of one unit of each scaled state.
    Kff : float
        Feedforward gain [A/m], the command's direct term in ``r``.
    """

    A_open: np.ndarray
    B_plant: np.ndarray
    H_current: np.ndarray
    G_ref: np.ndarray
    G_noise: np.ndarray
    H_position: np.ndarray
    H_estimate: np.ndarray
    scale: np.ndarray
    Kff: float

    @property
    def F(self) -> np.ndarray:
        """Closed-loop matrices ``s_{k+1} = F s_k + G_ref r_k + G_noise n_k``."""
        return self.A_open + self.B_plant[..., :, None] * self.H_current

    @property
    def n(self) -> int:
        return self.scale.size

    def to_si(self, M: np.ndarray) -> np.ndarray:
        """A state-space matrix of the scaled state as the same matrix on the SI state."""
        return M * self.scale[..., :, None] / self.scale[..., None, :]


def plant_zoh(m, K_v, K_m, K_e, K_Oo, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of eq. (4), vectorised over its arguments.

    Parameters
    ----------
    m, K_v, K_m, K_e, K_Oo : array_like, broadcastable
        True plant parameters [kg, N*s/m, N/m, N/A] and oocyte stiffness [N/m].
    Ts : float
        Sample period [s].

    Returns
    -------
    Ap : (..., 2, 2) ndarray
        State transition of ``[x - x_u, x']`` over one sample.
    Bp : (..., 2) ndarray
        Response to one ampere held over the sample.

    Notes
    -----
    The exponential of the augmented matrix ``[[A, B], [0, 0]] Ts`` is used rather than
    ``A^-1 (Ap - I) B``, because ``K_m + K_Oo = 0`` (the oocyte exactly cancelling the magnetic
    spring, K_Oo = 9.79e-4 N/m for Table I) lies inside the design range and makes ``A``
    singular. The whole batch goes through :func:`virco.design.discretize.expm` at once.
    """
    m, K_v, K_m, K_e, K_Oo = np.broadcast_arrays(*(np.asarray(a, dtype=float)
                                                   for a in (m, K_v, K_m, K_e, K_Oo)))
    M = np.zeros(m.shape + (3, 3))
    M[..., 0, 1] = Ts
    M[..., 1, 0] = -(K_m + K_Oo) / m * Ts
    M[..., 1, 1] = -K_v / m * Ts
    M[..., 1, 2] = K_e / m * Ts
    E = expm(M)
    return E[..., :2, :2], E[..., :2, 2]


def latencies(latency, latency_max: int | None = None) -> tuple[np.ndarray, int]:
    """``(latency, latency_max)`` as :func:`closed_loop` takes them: integers, the register's
    length by default the largest latency; a latency outside ``[0, latency_max]`` is refused."""
    latency = np.asarray(latency, dtype=int)
    if latency_max is None:
        latency_max = int(latency.max(initial=0))
    if latency.min(initial=0) < 0 or latency.max(initial=0) > latency_max:
        raise ValueError(f"latency {latency!r}: must lie in [0, {latency_max}]")
    return latency, latency_max


def closed_loop(design: Design, K_Oo=0.0, factors=None, latency=0,
                latency_max: int | None = None) -> Loop:
    """The firmware's closed loop with the indenter on an elastic oocyte, for a batch of cases.

    Parameters
    ----------
    design : Design
        The nominal design: the controller's constants and the nominal plant parameters.
    K_Oo : array_like
        Oocyte stiffness [N/m], touching at ``x_u`` (0: no oocyte).
    factors : array_like (..., 4), optional
        True plant parameters relative to the device's, in the order of
        :data:`PLANT_PARAMETERS` (1 = nominal). Default: the nominal plant.
    latency : array_like of int
        Camera latency in samples, each in ``[0, latency_max]``.
    latency_max : int, optional
        Length of the exposure register (default: the largest ``latency``).

    Returns
    -------
    Loop
        Batched over the broadcast shape of ``K_Oo``, ``factors[..., 0]`` and ``latency``.
    """
    dev = design.device
    Ts = dev.Ts
    nominal = np.array([getattr(dev, k) for k in PLANT_PARAMETERS])
    factors = np.ones(4) if factors is None else np.asarray(factors, dtype=float)
    latency, latency_max = latencies(latency, latency_max)
    shape = np.broadcast_shapes(np.shape(K_Oo), factors.shape[:-1], latency.shape)
    p = nominal * factors
    # The plant does not depend on the latency: discretise before broadcasting over it.
    Ap, Bp = plant_zoh(p[..., 0], p[..., 1], p[..., 2], p[..., 3], K_Oo, Ts)
    latency = np.broadcast_to(latency, shape)

    n = _B + latency_max
    Bd_i, Bd_y = design.Bd[:, 0], design.Bd[:, 1]
    # Eq. (11) with the controller's (nominal) m and K_e: I_hat = (K_m_c z1 + m z3) / K_e.
    c_I = np.array([dev.K_m_c / dev.K_e, 0.0, dev.m / dev.K_e, 0.0])
    H_i = np.zeros(n)
    H_i[_Z:_Q] = -c_I
    H_i[_Q] = dev.K_i

    # Scaled state: positions in x_scale, the plant velocity like the observer's, the
    # integrator in x_scale*s as the firmware holds it (qs).
    scale = np.concatenate([[X_SCALE, X_SCALE * dev.w0], design.S, [X_SCALE],
                            np.full(latency_max, X_SCALE)])
    # Without integral action q integrates the error but feeds nothing back: its eigenvalue 1
    # is no mode of the loop, and would make every design look marginally stable. Drop it.
    keep = np.arange(n) if dev.K_i != 0.0 else np.delete(np.arange(n), _Q)

    # Everything but the plant depends on the latency alone: one matrix per latency (the
    # firmware's rows), gathered for the batch, then the plant's rows written in.
    # A_open: the plant receives w (B_plant), the observer the firmware's command H_i s.
    T = np.zeros((latency_max + 1, n, n))
    T[:, _Z:_Q, :] += Bd_i[:, None] * H_i
    T[:, _Z:_Q, _Z:_Q] += design.Ad
    T[:, _Q, _Q] = 1.0
    T[:, _Q, _Z] = -Ts
    if latency_max:
        T[:, _B, 0] = 1.0                         # y_{k-1} <- y_k
        for j in range(1, latency_max):
            T[:, _B + j, _B + j - 1] = 1.0        # y_{k-j-1} <- y_{k-j}
    # The camera noise enters with the exposure: into the observer without latency, else into
    # the register.
    N = np.zeros((latency_max + 1, n))
    if latency_max:
        N[:, _B] = 1.0
    for j in range(latency_max + 1):
        # The observer reads y_{k-j}: column 0 (x - x_u) for j = 0, register entry j-1 otherwise.
        T[j, _Z:_Q, 0 if j == 0 else _B + j - 1] += Bd_y
        if j == 0:
            N[j, _Z:_Q] = Bd_y
    T = (T * scale / scale[:, None])[:, keep[:, None], keep]
    A = T[latency]
    A[..., 0:2, 0:2] = Ap * scale[:2] / scale[:2, None]
    B_plant = np.zeros(shape + (keep.size,))
    B_plant[..., 0:2] = Bp / scale[:2]
    g = np.zeros(n)
    g[_Z:_Q] = Bd_i * design.Kff
    g[_Q] = Ts
    G_ref = np.repeat((g / scale)[keep][None], B_plant[..., 0].size, axis=0).reshape(B_plant.shape)
    G_ref[..., 0:2] = Bp * design.Kff / scale[:2]
    G_noise = (N / scale)[:, keep][latency]
    H_x = np.zeros(n)
    H_x[0] = 1.0
    H_z = np.zeros(n)
    H_z[_Z] = 1.0
    return Loop(
        A_open=A,
        B_plant=B_plant,
        H_current=(H_i * scale)[keep],
        G_ref=G_ref,
        G_noise=G_noise,
        H_position=(H_x * scale)[keep],
        H_estimate=(H_z * scale)[keep],
        scale=scale[keep],
        Kff=float(design.Kff),
    )
