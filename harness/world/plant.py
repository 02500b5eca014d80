"""The simulated indenter: eq. (3) with an oocyte contact law, integrated under a held current.

    m x'' + K_v x' + K_m (x - x_u) = K_e i + F_Oo

Two integrators, both accurate within a sample (no Euler step per sample):

* ``'exact'`` (elastic oocyte or none): the dynamics are linear in each region (free, contact),
  so each region is advanced with its closed-form 2x2 matrix exponential; when the trajectory
  meets the surface inside a step the crossing time is located on the analytic solution
  (:func:`scipy.optimize.brentq`) and the step continues with the other region.
* ``'ivp'`` (any oocyte): :func:`scipy.integrate.solve_ivp` with a terminal contact event,
  restarted in the other region at each event.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.integrate
import scipy.optimize

from . import elementary as el
from .oocyte import Oocyte

__all__ = ["Indenter", "LinearRegion"]

#: Tolerances of the 'ivp' path. rtol 1e-10; atol far below the 1e-9 m scale of interest
#: (positions ~1e-5 m, velocities ~1e-4 m/s, internal states ~1e-5 m).
IVP_RTOL = 1e-10
IVP_ATOL_X = 1e-17
IVP_ATOL_V = 1e-15
IVP_ATOL_W = 1e-17


class LinearRegion:
    """x'' = -a0 (x - x_eq) - a1 x' in closed form (one region of the elastic plant).

    With mu = -a1/2 and N = A - mu*I, Cayley-Hamilton gives N^2 = delta2*I, delta2 = mu^2 - a0,
    hence expm(A t) = e^(mu t) [C(t) I + S(t) N] with C = cosh, S = sinh/delta (delta2 > 0),
    C = cos, S = sin/omega (delta2 < 0), or C = 1, S = t (delta2 = 0). The state is advanced as
    a deviation from the equilibrium x_eq of the held forcing.

    Parameters
    ----------
    a0 : float
        Stiffness over mass, K/m [1/s^2] (negative for the unstable free indenter).
    a1 : float
        K_v/m [1/s].
    """

    def __init__(self, a0: float, a1: float):
        self.a0, self.a1 = float(a0), float(a1)
        self.mu = -0.5 * a1
        self.delta2 = self.mu * self.mu - a0
        self.root = math.sqrt(abs(self.delta2))
        self.A = np.array([[0.0, 1.0], [-a0, -a1]])
        self._cache: dict[float, tuple[float, float, float]] = {}

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues mu +- sqrt(delta2)."""
        r = np.sqrt(complex(self.delta2))
        return np.array([self.mu + r, self.mu - r])

    @property
    def max_step(self) -> float:
        """Longest interval on which x' has at most one zero (pi/omega, or inf if real)."""
        return math.pi / self.root if self.delta2 < 0.0 else math.inf

    def _gcs(self, t: float, cache: bool = False) -> tuple[float, float, float]:
        c = self._cache.get(t)
        if c is not None:
            return c
        if self.delta2 > 0.0:
            C, S = el.cosh(self.root * t), el.sinh(self.root * t) / self.root
        elif self.delta2 < 0.0:
            C, S = el.cos(self.root * t), el.sin(self.root * t) / self.root
        else:
            C, S = 1.0, t
        c = (el.exp(self.mu * t), C, S)
        if cache and len(self._cache) < 8:  # the sample period and a few driver sub-steps
            self._cache[t] = c
        return c

    def flow(self, e1: float, e2: float, t: float, cache: bool = False) -> tuple[float, float]:
        """Deviation (x - x_eq, v) after time t from (e1, e2).

        ``cache=True`` memoises the transition for this t (use it for recurring step lengths,
        not for the arbitrary times of a root search).
        """
        g, C, S = self._gcs(t, cache)
        h = 0.5 * self.a1
        return (g * (C * e1 + S * (h * e1 + e2)),
                g * (C * e2 + S * (-self.a0 * e1 - h * e2)))

    def transition(self, t: float) -> np.ndarray:
        """expm(A t) as a matrix (for tests and inspection)."""
        g, C, S = self._gcs(t)
        h = 0.5 * self.a1
        return g * (C * np.eye(2) + S * np.array([[h, 1.0], [-self.a0, -h]]))

    def extremum_time(self, e1: float, e2: float) -> float:
        """First t > 0 where v(t) = 0 (a turning point of x), or inf if none."""
        w = -self.a0 * e1 - 0.5 * self.a1 * e2      # (N e)_2: v ~ C(t) e2 + S(t) w
        if self.delta2 < 0.0:
            om = self.root
            phi = el.atan2(w / om, e2)              # v ~ cos(om t - phi)
            theta = (phi + 0.5 * math.pi) % math.pi
            if theta <= 0.0:
                theta = math.pi
            return theta / om
        if w == 0.0:
            return math.inf
        if self.delta2 > 0.0:
            r = -e2 * self.root / w                 # tanh(delta t) = r
            return el.atanh(r) / self.root if 0.0 < r < 1.0 else math.inf
        t = -e2 / w
        return t if t > 0.0 else math.inf


class Indenter:
    """The levitated indenter of eq. (3), optionally facing an oocyte.

    Parameters
    ----------
    device : virco.design.device.Device
        Reads m, K_v, K_m, K_e, x_u and Ts.
    oocyte : Oocyte, optional
        Contact law (None: free indenter, unstable).
    x0, v0 : float
        Initial position [m] (default x_u) and velocity [m/s].
    method : {'auto', 'exact', 'ivp'}
        'auto' uses 'exact' when the oocyte is linear elastic (or absent), else 'ivp'.
    ivp_method : str
        solve_ivp method of the 'ivp' path (default 'DOP853').

    Attributes
    ----------
    t : float
        Simulated time [s].
    transitions : int
        Number of contact transitions (surface crossings) so far.
    oocyte : Oocyte or None
        Its ``x_c`` may be changed between steps.
    """

    def __init__(self, device, oocyte: Oocyte | None = None, x0: float | None = None,
                 v0: float = 0.0, method: str = "auto", ivp_method: str = "DOP853"):
        self.m = float(device.m)
        self.K_v = float(device.K_v)
        self.K_m = float(device.K_m)
        self.K_e = float(device.K_e)
        self.x_u = float(device.x_u)
        self.Ts = float(device.Ts)
        self.oocyte = oocyte
        self.x = self.x_u if x0 is None else float(x0)
        self.v = float(v0)
        self.t = 0.0
        self.transitions = 0  # surface crossings so far (a diagnostic)
        linear = oocyte is None or oocyte.linear_stiffness is not None
        if method == "auto":
            method = "exact" if linear else "ivp"
        if method == "exact" and not linear:
            raise ValueError("the exact integrator needs a linear elastic oocyte (or none)")
        if method not in ("exact", "ivp"):
            raise ValueError(f"method must be 'auto', 'exact' or 'ivp', got {method!r}")
        self.method = method
        self.ivp_method = ivp_method
        K_Oo = 0.0 if oocyte is None or oocyte.linear_stiffness is None \
            else float(oocyte.linear_stiffness)
        self._K_Oo = K_Oo
        self.free = LinearRegion(self.K_m / self.m, self.K_v / self.m)
        self.contact = LinearRegion((self.K_m + K_Oo) / self.m, self.K_v / self.m)

    # -- state -------------------------------------------------------------------------------
    @property
    def _w(self) -> np.ndarray:
        return self.oocyte.state if self.oocyte is not None else np.zeros(0)

    @property
    def in_contact(self) -> bool:
        """True when the tip overlaps the oocyte surface (gap > 0)."""
        return self.oocyte is not None and self.oocyte.gap(self.x, self._w) > 0.0

    def force(self) -> float:
        """True F_Oo [N] now (the oocyte's force on the indenter, eq. (3))."""
        return 0.0 if self.oocyte is None else self.oocyte.force(self.x)

    def acceleration(self, i: float) -> float:
        """x'' [m/s^2] now under current i [A]."""
        return (self.K_e * i - self.K_v * self.v - self.K_m * (self.x - self.x_u)
                + self.force()) / self.m

    # -- stepping ----------------------------------------------------------------------------
    def step(self, i: float, dt: float | None = None) -> None:
        """Advance by dt [s] (default Ts) with the coil current i [A] held."""
        dt = self.Ts if dt is None else float(dt)
        if dt <= 0.0:
            return
        if self.method == "exact":
            self._step_exact(float(i), dt)
        else:
            self._step_ivp(float(i), dt)
        self.t += dt

    def _side(self, x: float, v: float, i: float, x_c: float) -> bool:
        """Region to integrate in from (x, v): contact unless outside or leaving the surface."""
        if self.oocyte is None:
            return False
        if x != x_c:
            return x > x_c
        if v != 0.0:
            return v > 0.0
        # On the surface at rest: F_Oo = 0 there, so both regions agree on the acceleration.
        return self.K_e * i - self.K_m * (x - self.x_u) > 0.0

    def _step_exact(self, i: float, dt: float) -> None:
        x, v = self.x, self.v
        x_c = self.oocyte.x_c if self.oocyte is not None else math.inf
        F = self.K_e * i + self.K_m * self.x_u
        remaining = dt
        for _ in range(1000):
            contact = self._side(x, v, i, x_c)
            reg = self.contact if contact else self.free
            sigma = 1.0 if contact else -1.0
            K = self.K_m + (self._K_Oo if contact else 0.0)
            Fr = F + (self._K_Oo * x_c if contact else 0.0)
            x_eq = Fr / K if K != 0.0 else math.nan
            if not math.isfinite(x_eq) or abs(x_eq - x) > 1.0:
                # Region stiffness ~0: no usable equilibrium; fall back to the generic solver.
                self.x, self.v = x, v
                self._step_ivp(i, remaining)
                return
            # Chunks short enough that x' has at most one zero, so x is piecewise monotone.
            tau = min(remaining, 0.5 * reg.max_step)
            e1, e2 = x - x_eq, v
            f1, f2 = reg.flow(e1, e2, tau, cache=(tau == dt))
            if self.oocyte is None:
                x, v = x_eq + f1, f2
                remaining -= tau
                if remaining <= 0.0:
                    break
                continue
            t_ext = reg.extremum_time(e1, e2)
            bracket = None
            if t_ext < tau:
                xe = x_eq + reg.flow(e1, e2, t_ext)[0]
                if sigma * (xe - x_c) < 0.0:
                    bracket = (0.0, t_ext)
                elif sigma * (x_eq + f1 - x_c) < 0.0:
                    bracket = (t_ext, tau)
            elif sigma * (x_eq + f1 - x_c) < 0.0:
                bracket = (0.0, tau)
            if bracket is None:
                x, v = x_eq + f1, f2
                remaining -= tau
                if remaining <= 0.0:
                    break
                continue
            g0 = x_eq - x_c
            tc = scipy.optimize.brentq(lambda t, g0=g0, reg=reg, e1=e1, e2=e2:
                                       g0 + reg.flow(e1, e2, t)[0], *bracket,
                                       xtol=1e-18, rtol=4.0 * np.finfo(float).eps)
            # Land exactly on the surface; the force is continuous there, so a rounding error
            # in tc changes the state only at second order.
            x, v = x_c, reg.flow(e1, e2, tc)[1]
            self.transitions += 1
            remaining -= tc
            if remaining <= 0.0:
                break
        else:
            raise RuntimeError("exact integrator: too many contact transitions in one step")
        self.x, self.v = x, v

    def _rhs(self, i: float, contact: bool):
        oo = self.oocyte
        m, K_v, K_m, K_e, x_u = self.m, self.K_v, self.K_m, self.K_e, self.x_u

        def f(t, y):
            x, v, w = y[0], y[1], y[2:]
            F = oo.contact_force(x, w) if contact else 0.0
            dw = oo.state_rate(x, w, contact) if oo is not None else ()
            return np.concatenate(([v, (K_e * i - K_v * v - K_m * (x - x_u) + F) / m], dw))
        return f

    def _initial_side_ivp(self, i: float, y: np.ndarray) -> bool:
        oo = self.oocyte
        if oo is None:
            return False
        g = oo.gap(y[0], y[2:])
        if g != 0.0:
            return g > 0.0
        # On the surface: contact if the gap opens, i.e. the tip moves in faster than the free
        # surface does (every gap here is affine in x and the state, so this difference is
        # the exact gap rate times h).
        h = 1e-6
        dw = oo.state_rate(y[0], y[2:], False)
        dg = oo.gap(y[0] + h * y[1], y[2:] + h * dw) - g
        if dg != 0.0:
            return dg > 0.0
        return (self.K_e * i - self.K_m * (y[0] - self.x_u)) > 0.0

    def _step_ivp(self, i: float, dt: float) -> None:
        oo = self.oocyte
        w = self._w
        y = np.concatenate(([self.x, self.v], w))
        atol = np.concatenate(([IVP_ATOL_X, IVP_ATOL_V], np.full(w.size, IVP_ATOL_W)))
        contact = self._initial_side_ivp(i, y)
        t = 0.0
        for _ in range(1000):
            events = None
            if oo is not None:
                def ev(t, yy):
                    return oo.gap(yy[0], yy[2:])
                ev.terminal = True
                # Only leaving the current region counts; a restart on the surface is ignored
                # because the gap there moves away from zero in the watched direction.
                ev.direction = -1.0 if contact else 1.0
                events = ev
            sol = scipy.integrate.solve_ivp(self._rhs(i, contact), (t, dt), y,
                                            method=self.ivp_method, rtol=IVP_RTOL, atol=atol,
                                            events=events)
            if not sol.success:
                raise RuntimeError(f"solve_ivp failed: {sol.message}")
            if sol.status == 1 and sol.t_events[0].size:
                t = float(sol.t_events[0][0])
                y = sol.y_events[0][0].copy()
                contact = not contact
                self.transitions += 1
                if t >= dt:
                    break
                continue
            y = sol.y[:, -1]
            break
        else:
            raise RuntimeError("ivp integrator: too many contact transitions in one step")
        self.x, self.v = float(y[0]), float(y[1])
        if oo is not None and w.size:
            oo.state = np.array(y[2:], dtype=float)
