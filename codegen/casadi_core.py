"""The numeric core: C from CasADi's code generator for the functions of the control law."""

from __future__ import annotations

import dataclasses

import casadi as ca

from ..design.control_law import INT_INPUTS, INT_OUTPUTS, ControlLaw
from .config import CoreConfig
from .sx_printer import print_function

__all__ = ["CoreSource", "generate_core", "INT_INPUTS", "INT_OUTPUTS"]


@dataclasses.dataclass(frozen=True)
class CoreSource:
    """The core's C text and the static body names the wrapper calls.

    With the ``'casadi'`` printer every body has CasADi's signature ``(arg, res, iw, w, mem)``
    and every input and output is real (the wrapper converts the integer state and table); with
    the ``'typed'`` printer the bodies are ``(arg, res, iarg, ires)``, the integer inputs and
    outputs (:data:`INT_INPUTS`, :data:`INT_OUTPUTS`) in int32 arrays of their own. With the
    ``'casadi'`` printer,
    CasADi names the bodies of the functions added to one generator ``casadi_f0, casadi_f1, ...``
    in order of addition (its own public entry points are one-line calls to them); calling the
    static bodies lets the compiler inline the core into the wrapper. With the ``'typed'``
    printer the bodies are ``virco_core_<key>``, store their outputs only after reading every
    input (an output may be the very array an input is read from: the wrapper updates the state
    in place).
    """

    text: str
    body: dict[str, str]
    printer: str = "casadi"


def _check_straight_line(f: ca.Function) -> None:
    # The wrapper passes no work arrays. SX code keeps its work variables in locals (CasADi's
    # avoid_stack option is off), so only integer work or an MX function would need them.
    if not f.is_a("SXFunction") or f.sz_iw():
        raise RuntimeError(f"{f.name()}: the wrapper supports straight-line SX functions only "
                           f"(iw={f.sz_iw()})")
    if f.sz_arg() != f.n_in() or f.sz_res() != f.n_out():
        raise RuntimeError(f"{f.name()}: argument arrays larger than its inputs/outputs")


def generate_core(law: ControlLaw, config: CoreConfig) -> CoreSource:
    """C of ``law.step``, ``law.init`` and ``law.estimates`` for one real type and printer."""
    functions = {"step": law.step, "init": law.init, "estimates": law.estimates}
    if law.eslkf is not None:
        functions["eslkf"] = law.eslkf
    if law.bounds is not None:
        functions["bounds"] = law.bounds
    if config.printer == "typed":
        for f in functions.values():
            _check_straight_line(f)
        body = {key: f"virco_core_{key}" for key in functions}
        text = "\n".join(print_function(f, body[key], config.real, int_outputs=INT_OUTPUTS,
                                        int_inputs=INT_INPUTS)
                         for key, f in functions.items())
        return CoreSource(text=text, body=body, printer="typed")
    gen = ca.CodeGenerator("virco_core", config.casadi_options())
    body = {}
    for index, (key, f) in enumerate(functions.items()):
        _check_straight_line(f)
        gen.add(f)
        body[key] = f"casadi_f{index}"
    return CoreSource(text=gen.dump().rstrip() + "\n", body=body, printer="casadi")
