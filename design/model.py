"""The continuous-time models of the paper, symbolic in CasADi.

Every model is written once here in terms of CasADi ``SX`` parameter symbols named by the paper's
symbols, so the same expressions serve pole computations, discretisation and code generation.
Numbers enter only through :func:`numeric`, which substitutes a device's values.

Equations (paper numbering):

* (3)  indenter: ``m x'' + K_v x' + K_m (x - x_u) = K_e i + F_Oo``
* (4)  indenter on an elastic dummy oocyte touching at ``x_u``: ``F_Oo = -K_Oo (x - x_u)``
* (5)  target model: ``m x_l'' + K_v_c x_l' + K_m_c (x_l - x_u) = K_e i``
* (7)-(10)  GeLESO: ``Z' = (A_e - L C_e) Z + B_g U`` with ``U = [i, x^m - x_u]``
* (11) virtual-input estimate ``I_hat = (K_m_c z1 + m z3) / K_e``
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from . import exact
from .device import Device

__all__ = [
    "PARAMETERS",
    "symbols",
    "numeric",
    "numeric_exact",
    "plant_rhs",
    "plant_matrices",
    "target_matrices",
    "geleso_matrices",
    "geleso_gains",
    "virtual_input",
    "force_estimate",
]

#: Device keys that appear in the continuous models, in the order of :func:`symbols`.
PARAMETERS = ("m", "K_v", "K_m", "K_e", "x_u", "K_m_c", "K_v_c", "w0")


def symbols() -> dict[str, ca.SX]:
    """One scalar ``SX`` symbol per entry of :data:`PARAMETERS`."""
    return {name: ca.SX.sym(name) for name in PARAMETERS}


def numeric(expr: ca.SX, sym: dict[str, ca.SX], device: Device, **extra: tuple[ca.SX, float]
            ) -> np.ndarray:
    """Evaluate a symbolic expression at a device's values, correctly rounded.

    The expression is evaluated exactly (:func:`virco.design.exact.evaluate`, in high
    precision) at the device's binary64 values and each entry rounded once to the nearest
    binary64, so the result is the same on every machine (docs/design.md, "Reproducible
    constants").

    Parameters
    ----------
    expr : casadi.SX
        Expression in the symbols ``sym`` (and those of ``extra``).
    sym : dict
        The symbols from :func:`symbols`.
    device : Device
        Supplies the value of each symbol of ``sym``.
    **extra
        Further ``name=(symbol, value)`` pairs, e.g. ``K_Oo=(K_Oo_sym, 0.05)``.
    """
    syms, vals = _bindings(sym, device, extra)
    return exact.rounded(lambda: exact.evaluate(expr, syms, vals))


def numeric_exact(expr: ca.SX, sym: dict[str, ca.SX], device: Device,
                  **extra: tuple[ca.SX, float]):
    """:func:`numeric` unrounded: an :class:`mpmath.matrix` in the precision in force (for a
    computation that goes on exactly, inside :func:`virco.design.exact.rounded`)."""
    syms, vals = _bindings(sym, device, extra)
    return exact.evaluate(expr, syms, vals)


def _bindings(sym, device, extra):
    names = list(sym)
    syms = [sym[n] for n in names] + [s for s, _ in extra.values()]
    vals = [float(getattr(device, n)) for n in names] + [float(v) for _, v in extra.values()]
    return syms, vals


def plant_rhs(sym: dict[str, ca.SX]) -> ca.Function:
    """Eq. (3) as a first-order system: ``(x, v, i, F_Oo) -> (x', v')`` in SI units."""
    x, v, i, F = (ca.SX.sym(n) for n in ("x", "v", "i", "F_Oo"))
    m, K_v, K_m, K_e, x_u = (sym[k] for k in ("m", "K_v", "K_m", "K_e", "x_u"))
    a = (K_e * i + F - K_v * v - K_m * (x - x_u)) / m
    p = ca.vertcat(*sym.values())
    return ca.Function("plant_rhs", [ca.vertcat(x, v), i, F, p], [ca.vertcat(v, a)],
                       ["xv", "i", "F_Oo", "p"], ["xv_dot"])


def plant_matrices(sym: dict[str, ca.SX], K_Oo: ca.SX | float = 0.0) -> tuple[ca.SX, ca.SX]:
    """``(A, B)`` of eq. (4), state ``[x - x_u, x']``, input ``i``, by differentiating eq. (3).

    ``K_Oo = 0`` is the free indenter (no oocyte): the unstable magnetic spring alone.
    """
    f = plant_rhs(sym)
    x, v, i = ca.SX.sym("x"), ca.SX.sym("v"), ca.SX.sym("i")
    xv = ca.vertcat(x, v)
    p = ca.vertcat(*sym.values())
    rhs = f(xv, i, -K_Oo * (x - sym["x_u"]), p)
    return ca.jacobian(rhs, xv), ca.jacobian(rhs, i)


def target_matrices(sym: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX]:
    """``(A, B)`` of the target model (5), state ``[x_l - x_u, x_l']``, input ``i``."""
    m, K_e, K_m_c, K_v_c = (sym[k] for k in ("m", "K_e", "K_m_c", "K_v_c"))
    A = ca.SX(2, 2)
    A[0, 1] = 1
    A[1, 0] = -K_m_c / m
    A[1, 1] = -K_v_c / m
    B = ca.vertcat(0, K_e / m)
    return A, B


def _extended(sym: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``A_e, B_e, C_e`` of eq. (7)."""
    m, K_e, K_m_c, K_v_c = (sym[k] for k in ("m", "K_e", "K_m_c", "K_v_c"))
    A_e = ca.SX(4, 4)
    A_e[0, 1] = 1
    A_e[1, 1] = -K_v_c / m
    A_e[1, 2] = 1
    A_e[2, 1] = -K_m_c / m
    A_e[2, 3] = 1
    B_e = ca.vertcat(0, K_e / m, 0, 0)
    C_e = ca.horzcat(1, 0, 0, 0)
    return A_e, B_e, C_e


def geleso_gains(sym: dict[str, ca.SX], gains: str) -> ca.SX:
    """Observer gain ``L`` (4x1).

    Parameters
    ----------
    gains : {'paper', 'exact'}
        ``'paper'``: ``L = [4w0, 6w0^2, 4w0^3, w0^4]``, the paper's formula, which is what runs
        on the instrument. Because ``A_e`` carries ``-K_v_c/m`` and ``-K_m_c/m`` these gains do
        *not* place the poles at ``-w0`` (docs/design.md, "Observer gains").
        ``'exact'``: all four poles of ``A_e - L C_e`` at ``-w0``, by Ackermann's formula
        ``L = p(A_e) O^-1 e_4`` with ``p(s) = (s + w0)^4`` and ``O`` the observability matrix.
    """
    w0 = sym["w0"]
    if gains == "paper":
        return ca.vertcat(4 * w0, 6 * w0**2, 4 * w0**3, w0**4)
    if gains == "exact":
        A_e, _, C_e = _extended(sym)
        obs = ca.vertcat(C_e, C_e @ A_e, C_e @ A_e @ A_e, C_e @ A_e @ A_e @ A_e)
        shifted = A_e + w0 * ca.SX.eye(4)
        p_of_A = shifted @ shifted @ shifted @ shifted
        # O is unit lower-triangular here, so its inverse is exact symbolic arithmetic.
        e4 = ca.vertcat(0, 0, 0, 1)
        return ca.simplify(p_of_A @ ca.solve(obs, e4))
    raise ValueError(f"observer.gains = {gains!r}: must be 'paper' or 'exact'")


def geleso_matrices(sym: dict[str, ca.SX], gains: str) -> dict[str, ca.SX]:
    """The GeLESO of eq. (10): ``A_obs = A_e - L C_e`` and ``B_g`` for ``U = [i, x^m - x_u]``.

    Returns a dict with ``A_e, B_e, C_e, L, A_obs, B_g``.
    """
    A_e, B_e, C_e = _extended(sym)
    L = geleso_gains(sym, gains)
    B_g = ca.horzcat(B_e, L)
    return {"A_e": A_e, "B_e": B_e, "C_e": C_e, "L": L, "A_obs": A_e - L @ C_e, "B_g": B_g}


def virtual_input(sym: dict[str, ca.SX], z: ca.SX) -> ca.SX:
    """Eq. (11): ``I_hat = (K_m_c z1 + m z3) / K_e`` [A] for the SI observer state ``z``."""
    return (sym["K_m_c"] * z[0] + sym["m"] * z[2]) / sym["K_e"]


def force_estimate(sym: dict[str, ca.SX], z: ca.SX) -> ca.SX:
    """Estimate of ``F_Oo`` of eq. (3) [N], the oocyte's force on the indenter.

    Eq. (3) minus eq. (6) gives ``F_Oo = K_e I + (K_v - K_v_c) x' + (K_m - K_m_c)(x - x_u)``;
    the estimate replaces ``I, x', x - x_u`` by ``I_hat, z2, z1``. On an elastic oocyte this is
    ``-K_Oo d``: negative while the indenter pushes in. (Some texts write the opposite sign,
    which is the force the indenter applies to the oocyte, ``-F_Oo``.)
    """
    return (sym["K_e"] * virtual_input(sym, z) + (sym["K_v"] - sym["K_v_c"]) * z[1]
            + (sym["K_m"] - sym["K_m_c"]) * z[0])
