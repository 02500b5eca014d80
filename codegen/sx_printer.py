"""C of a straight-line SX function, printed from CasADi's own algorithm with typed temporaries.

CasADi's C printer (``casadi.CodeGenerator``) holds every intermediate in ``casadi_real``, so a
comparison becomes a 0.0/1.0 real that is tested again (``a4=(a4&&a6)`` on doubles), and it
prints ``if_else(c, a, b)`` as ``(c?a:0)+(!c?b:0)``: two selects and an addition of 0 that the C
compiler may not remove (``-0.0 + 0.0`` is ``+0.0``). The VIRCO step is mostly selects
(validation, fault latch, clamp, anti-windup, the frozen state of a fault), so that costs about
twice the instructions of a hand-written step (``benchmarks/``). This printer takes the same
algorithm CasADi prints -- the SX instruction list after CasADi's simplification, in CasADi's
order -- and prints it with

* truth values as ``int`` (comparisons, ``&&``, ``||``, ``!``), converted only where a real is
  needed;
* ``if_else(c, a, b)``, i.e. ``IF_ELSE_ZERO(c, a) + IF_ELSE_ZERO(!c, b)``, as ``c ? a : b``: the
  same value (only the sign of a zero result can differ; the numpy reference selects too);
* one branch where many selects share a condition (the fault latch: ``if (fault) {frozen}
  else {running}``), each side printed with the condition known, so its selects, ``!fault``
  and ``!fault && ...`` fold away -- what a hand-written early return does;
* constants as literals of the target real type (:func:`virco.codegen.numbers.c_literal`);
* no null tests on the argument arrays (the wrapper always passes every argument);
* every output stored after every input has been read, so an output may be the very array an
  input is read from (the state is updated in place, without a copy);
* one ``const`` temporary per distinct expression (structurally equal nodes are shared), so the
  C compiler sees plain dataflow; values no output needs are not printed;
* a truth value used once by a logic operation or a condition, and a value used once as a
  select's arm, written into that use: ``a <= x && x <= b`` is then evaluated short-circuit,
  and an arm only when selected (the count of rejected readings, the integrator's clamp);
* selects printed before the arithmetic that does not feed them: a select the compiler turns
  into a branch then does not split the observer's rows, which stay in one basic block where
  the compiler vectorises them;
* inputs declared integer (the counts of the integer state, the integer table) read as
  ``int32_t`` from ``iarg``, compared as integers with each other and with literals, converted
  explicitly where real arithmetic needs them;
* outputs declared integer (the integer state, the status word) computed in ``int`` and stored
  to ``ires`` as ``int32_t``, so the caller needs no conversion from the real type and a count
  is exact in either real type.

No arithmetic is reordered or re-associated: every addition and multiplication is CasADi's, in
its order, so the printed code rounds exactly as CasADi's own output does (only ``x + 0.0`` is
dropped where x is provably not -0.0, which leaves every value unchanged).

The function's signature is ``(arg, res, iarg, ires)``: the real inputs and outputs, in their
order among the real ones (as CasADi numbers them when every input is real), and the integer
ones in their order among the integer ones. Inlined into its only caller, the argument arrays
are scalarised away by the compiler.
"""

from __future__ import annotations

import dataclasses
import math

import casadi as ca

from .numbers import c_literal

__all__ = ["print_function", "UnsupportedOperation", "BRANCH_MIN_SELECTS", "INT_INPUT_MAX"]

#: The largest magnitude an integer input may hold (the law saturates its counts below it), so
#: that a count plus a small increment stays within int32.

#: Branch on a condition when at least this many selects of the outputs' expressions test it;
#: fewer are cheaper as branch-free selects (the compiler's choice).
BRANCH_MIN_SELECTS = 4

INT_INPUT_MAX = 2 ** 30


class UnsupportedOperation(ValueError):
    """The function uses an SX operation this printer does not know."""


_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/",
           ca.OP_LT: "<", ca.OP_LE: "<=", ca.OP_EQ: "==", ca.OP_NE: "!=",
           ca.OP_AND: "&&", ca.OP_OR: "||"}
_COMPARE = ("<", "<=", "==", "!=")
_LOGIC = ("&&", "||")


@dataclasses.dataclass(frozen=True)
class _Node:
    """One value: ``op`` is 'input', 'const', 'bool' (a known truth value), 'select', 'neg',
    '!' or a C binary operator; ``args`` are node ids."""

    op: str
    args: tuple[int, ...] = ()
    value: float | None = None
    source: tuple[int, int] | None = None  # (input, nonzero) of an 'input'


class _Graph:
    """The function as a hash-consed DAG: structurally equal expressions are one node."""

    def __init__(self):
        self.nodes: list[_Node] = []
        self._ids: dict[_Node, int] = {}

    def add(self, node: _Node) -> int:
        if node.op == "select":
            c, a, b = node.args
            if a == b:
                return a  # if_else(c, a, a) is a
        found = self._ids.get(node)
        if found is None:
            found = self._ids[node] = len(self.nodes)
            self.nodes.append(node)
        return found

    def boolean(self, n: int) -> bool:
        node = self.nodes[n]
        if node.op == "select":
            return self.boolean(node.args[1]) and self.boolean(node.args[2])
        return node.op in ("bool", "!") or node.op in _COMPARE or node.op in _LOGIC

    def truth(self, n: int) -> bool | None:
        """The truth value of node n when it is known at code generation time."""
        node = self.nodes[n]
        if node.op == "bool":
            return bool(node.value)
        if node.op == "const":
            return node.value != 0.0
        return None

    def simplify(self, n: int, known: dict[int, bool], memo: dict[int, int]) -> int:
        """Node n with the truth values ``known`` substituted and folded."""
        if n in memo:
            return memo[n]
        node = self.nodes[n]
        if n in known:
            out = self.add(_Node("bool", value=float(known[n])))
        elif not node.args:
            out = n
        else:
            args = tuple(self.simplify(a, known, memo) for a in node.args)
            out = self._fold(node, args)
        memo[n] = out
        return out

    def never_negative_zero(self, n: int) -> bool:
        """Node n is never -0.0 (so ``n + 0.0`` is n exactly)."""
        node = self.nodes[n]
        if node.op in ("const", "bool"):
            return math.copysign(1.0, node.value) > 0.0
        if node.op == "select":
            return self.never_negative_zero(node.args[1]) and self.never_negative_zero(node.args[2])
        if node.op == "+":  # a sum is -0.0 only when both terms are
            return any(self.never_negative_zero(a) for a in node.args)
        return node.op in _COMPARE or node.op in _LOGIC or node.op == "!"

    def _fold(self, node: _Node, args: tuple[int, ...]) -> int:
        if node.op == "+":
            # A select folded to 0.0 leaves "x + 0.0", which is x unless x is -0.0.
            for k in (0, 1):
                zero = self.nodes[args[k]]
                if (zero.op == "const" and zero.value == 0.0
                        and math.copysign(1.0, zero.value) > 0.0
                        and self.never_negative_zero(args[1 - k])):
                    return args[1 - k]
        truth = [self.truth(a) for a in args]
        if node.op == "select" and truth[0] is not None:
            return args[1] if truth[0] else args[2]
        if node.op == "!" and truth[0] is not None:
            return self.add(_Node("bool", value=float(not truth[0])))
        if node.op in _LOGIC:
            absorbing = node.op == "||"  # true || x, false && x
            for k in (0, 1):
                if truth[k] is not None:
                    if truth[k] == absorbing:
                        return self.add(_Node("bool", value=float(absorbing)))
                    other = args[1 - k]
                    if self.boolean(other):
                        return other  # true && x, false || x: x itself
        return self.add(dataclasses.replace(node, args=args))


def _graph_of(f: ca.Function) -> tuple[_Graph, list[tuple[int, int, int]]]:
    """The DAG of f, with if_else pairs fused into selects, and its outputs (res, nz, node)."""
    g = _Graph()
    zero = g.add(_Node("const", value=0.0))
    work: dict[int, int] = {}  # CasADi work variable -> node now held there
    outputs = []
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i = list(f.instruction_input(k))
        o = list(f.instruction_output(k))
        if op == ca.OP_OUTPUT:
            outputs.append((o[0], o[1], work[i[0]]))
            continue
        if op == ca.OP_INPUT:
            n = g.add(_Node("input", source=(i[0], i[1])))
        elif op == ca.OP_CONST:
            n = g.add(_Node("const", value=float(f.instruction_constant(k))))
        else:
            a = [work[w] for w in i]
            if op == ca.OP_IF_ELSE_ZERO:
                n = g.add(_Node("select", (a[0], a[1], zero)))
            elif op == ca.OP_ADD and _complementary(g, a[0], a[1], zero):
                x, y = g.nodes[a[0]], g.nodes[a[1]]
                if g.nodes[y.args[0]].op == "!" and g.nodes[y.args[0]].args[0] == x.args[0]:
                    n = g.add(_Node("select", (x.args[0], x.args[1], y.args[1])))
                else:
                    n = g.add(_Node("select", (y.args[0], y.args[1], x.args[1])))
            elif op == ca.OP_NOT:
                n = g.add(_Node("!", (a[0],)))
            elif op == ca.OP_NEG:
                n = g.add(_Node("neg", (a[0],)))
            elif op == ca.OP_SQ:
                n = g.add(_Node("*", (a[0], a[0])))
            elif op == ca.OP_TWICE:
                n = g.add(_Node("+", (a[0], a[0])))
            elif op == ca.OP_ASSIGN:
                n = a[0]
            elif op in _BINARY:
                n = g.add(_Node(_BINARY[op], (a[0], a[1])))
            else:
                raise UnsupportedOperation(
                    f"{f.name()}: instruction {k} is {_OP_NAMES.get(op, op)}, which "
                    f"codegen/sx_printer.py does not print (add it, or use printer='casadi')")
        work[o[0]] = n
    return g, outputs


def _complementary(g: _Graph, x: int, y: int, zero: int) -> bool:
    """x = (c ? a : 0) and y = (!c ? b : 0), in either order."""
    nx, ny = g.nodes[x], g.nodes[y]
    if nx.op != "select" or ny.op != "select" or nx.args[2] != zero or ny.args[2] != zero:
        return False
    cx, cy = g.nodes[nx.args[0]], g.nodes[ny.args[0]]
    return ((cy.op == "!" and cy.args[0] == nx.args[0])
            or (cx.op == "!" and cx.args[0] == ny.args[0]))


class _Printer:
    """Prints the DAG as blocks of definitions, stores and ``if``s (see :meth:`emit`)."""

    def __init__(self, f: ca.Function, g: _Graph, real: str, ctype: str,
                 int_outputs: dict[int, int] | None = None,
                 int_inputs: dict[int, int] | None = None,
                 real_index: tuple[dict[int, int], dict[int, int]] = ({}, {})):
        self.f, self.g, self.real, self.ctype = f, g, real, ctype
        self.zero = c_literal(0.0, real)
        self.inline: set[int] = set()
        self.int_outputs = int_outputs or {}  # output index -> ires slot
        self.int_inputs = int_inputs or {}    # input index -> iarg slot
        self.real_in, self.real_out = real_index  # index -> arg / res slot
        self._bounds: dict[int, float | None] = {}

    def int_input(self, n: int) -> bool:
        node = self.g.nodes[n]
        return node.op == "input" and node.source[0] in self.int_inputs

    # -- integer outputs ---------------------------------------------------------------------
    def bound(self, n: int) -> float | None:
        """A bound on |n| when n is always an integer, computed exactly in any real type."""
        if n not in self._bounds:
            node, b = self.g.nodes[n], None
            if node.op in ("const", "bool"):
                v = float(node.value)
                b = abs(v) if v == int(v) and abs(v) <= 2 ** 20 else None
            elif self.int_input(n):
                b = float(INT_INPUT_MAX)
            elif self.g.boolean(n) and node.op != "select":
                b = 1.0
            elif node.op == "select":
                arms = [self.bound(a) for a in node.args[1:]]
                b = None if None in arms else max(arms)
            elif node.op in ("+", "-", "*"):
                x, y = (self.bound(a) for a in node.args)
                if x is not None and y is not None:
                    b = x * y if node.op == "*" else x + y
            self._bounds[n] = b if b is None or b < 2 ** 31 else None
        return self._bounds[n]

    def _compound(self, n: int) -> bool:
        return self.g.nodes[n].op in ("select", "+", "-", "*") and self.bound(n) is not None

    def int_nodes(self, n: int) -> list[int]:
        """The integer temporaries of n's integer form, each after those it reads."""
        out: list[int] = []

        def visit(m):
            if self._compound(m) and m not in out:
                node = self.g.nodes[m]
                for a in (node.args[1:] if node.op == "select" else node.args):
                    visit(a)
                out.append(m)

        visit(n)
        return out

    def int_leaves(self, n: int) -> list[int]:
        """The (truth) values n's integer form reads."""
        out = []
        for m in self.int_nodes(n) or [n]:
            node = self.g.nodes[m]
            if not self._compound(m):
                out.append(m)
                continue
            for k, a in enumerate(node.args):
                if (node.op == "select" and k == 0) or not self._compound(a):
                    if self.g.nodes[a].op not in ("const", "bool"):
                        out.append(a)
        return out

    def roots(self, r: int, n: int) -> list[int]:
        """What output r = n needs printed as ordinary values."""
        return self.int_leaves(n) if r in self.int_outputs else [n]

    def iname(self, n: int) -> str:
        node = self.g.nodes[n]
        if node.op in ("const", "bool"):
            return str(int(node.value))
        return f"i{n}" if self._compound(n) else self.name(n)

    def int_expression(self, n: int) -> str:
        node = self.g.nodes[n]
        a = node.args
        if node.op == "select":
            return f"{self.as_bool(a[0])} ? {self.iname(a[1])} : {self.iname(a[2])}"
        return f"{self.iname(a[0])} {node.op} {self.iname(a[1])}"

    def stores(self, r: int, nz: int, n: int) -> list:
        if r not in self.int_outputs:
            return [("store", r, nz, n)]
        return ([("idef", m) for m in self.int_nodes(n)]
                + [("istore", self.int_outputs[r], n, nz)])

    # -- text of a value ---------------------------------------------------------------------
    def name(self, n: int) -> str:
        node = self.g.nodes[n]
        if node.op == "const":
            text = c_literal(node.value, self.real)
            return f"({text})" if text.startswith("-") else text
        if node.op == "bool":
            return "1" if node.value else "0"
        if node.op == "input":
            return f"{self.f.name_in(node.source[0])}_{node.source[1]}"
        if n in self.inline:
            return f"({self.expression(n)})"
        return f"t{n}"

    def as_bool(self, n: int) -> str:
        return self.name(n) if self.g.boolean(n) else f"({self.name(n)} != {self.zero})"

    def as_real(self, n: int) -> str:
        node = self.g.nodes[n]
        if node.op == "bool":
            return c_literal(node.value, self.real)
        if self.int_input(n):
            return f"(({self.ctype}){self.name(n)})"
        return f"(({self.ctype}){self.name(n)})" if self.g.boolean(n) else self.name(n)

    def expression(self, n: int) -> str:
        g, node = self.g, self.g.nodes[n]
        a = node.args
        if node.op == "select":
            if g.boolean(n):
                return f"{self.as_bool(a[0])} ? {self.name(a[1])} : {self.name(a[2])}"
            return f"{self.as_bool(a[0])} ? {self.as_real(a[1])} : {self.as_real(a[2])}"
        if node.op == "!":
            return f"!{self.as_bool(a[0])}"
        if node.op == "neg":
            return f"-{self.as_real(a[0])}"
        if node.op in _LOGIC:
            return f"{self.as_bool(a[0])} {node.op} {self.as_bool(a[1])}"
        if node.op in _COMPARE and any(self.int_input(m) for m in a) and all(
                self.int_input(m) or self.bound(m) is not None and self.g.nodes[m].op == "const"
                for m in a):
            return f"{self.iname(a[0])} {node.op} {self.iname(a[1])}"  # exact, in int
        return f"{self.as_real(a[0])} {node.op} {self.as_real(a[1])}"

    def definition(self, n: int) -> str:
        node = self.g.nodes[n]
        if node.op == "input":
            i, nz = node.source
            if i in self.int_inputs:
                return f"const int32_t {self.name(n)} = iarg[{self.int_inputs[i]}][{nz}];"
            return f"const {self.ctype} {self.name(n)} = arg[{self.real_in[i]}][{nz}];"
        kind = "int" if self.g.boolean(n) else self.ctype
        return f"const {kind} t{n} = {self.expression(n)};"

    # -- structure ---------------------------------------------------------------------------
    def cone(self, roots) -> set[int]:
        """Nodes that must be printed for the values ``roots`` (literals need no line)."""
        out, stack = set(), list(roots)
        while stack:
            n = stack.pop()
            if n in out or self.g.nodes[n].op in ("const", "bool"):
                continue
            out.add(n)
            stack.extend(self.g.nodes[n].args)
        return out

    def order(self, roots, among: set[int]) -> list[int]:
        """The nodes of ``among`` that ``roots`` need, each just before its first use."""
        out: list[int] = []
        done: set[int] = set()
        for root in roots:
            stack = [(root, False)]
            while stack:
                n, expanded = stack.pop()
                if n in done:
                    continue
                if expanded:
                    done.add(n)
                    if n in among:
                        out.append(n)
                    continue
                stack.append((n, True))
                stack.extend((a, False) for a in reversed(self.g.nodes[n].args))
        return out

    def schedule(self, roots, among: set[int], rest: bool = True) -> list[int]:
        """The nodes of ``among`` that ``roots`` need, in print order.

        Inputs first; then every select with what it needs: a select may become a branch,
        which splits the basic block, and the arithmetic printed after it then stays in one
        block, where the compiler can vectorise it (the observer's rows); then (``rest``) the
        others, each value just before its first use.
        """
        roots = list(roots)
        everything = self.order(roots, among)
        inputs = [n for n in everything if self.g.nodes[n].op == "input"]
        selects = [n for n in everything if self.g.nodes[n].op == "select"]
        first = inputs + self.order(selects, among - set(inputs))
        return first + self.order(roots, among - set(first)) if rest else first

    def sides(self, outputs, known: dict[int, bool], printed: set[int], c: int):
        """The outputs, their known truth values and their cone with c true, then false."""
        out = []
        for value in (True, False):
            memo: dict[int, int] = {}
            side_known = {**known, c: value}
            side = [(r, nz, self.g.simplify(n, side_known, memo)) for r, nz, n in outputs]
            roots = [m for r, _, n in side for m in self.roots(r, n)]
            out.append((side, side_known, self.cone(roots) - printed))
        return out

    def branch(self, outputs, known: dict[int, bool], printed: set[int], cone: set[int]):
        """The condition worth a branch, and its two sides; (None, None) if none is.

        A branch pays when many selects test the condition (the fault latch: every output is
        either the frozen state or the running one); the condition most selects test wins.
        """
        count: dict[int, int] = {}
        for n in cone:
            node = self.g.nodes[n]
            if node.op == "select":
                c = node.args[0]
                if self.g.nodes[c].op == "!":
                    c = self.g.nodes[c].args[0]
                count[c] = count.get(c, 0) + 1
        best = max(count.items(), key=lambda kv: (kv[1], -kv[0]), default=None)
        if best is None or best[1] < BRANCH_MIN_SELECTS:
            return None, None
        return best[0], self.sides(outputs, known, printed, best[0])

    def emit(self, outputs, known: dict[int, bool], printed: set[int]) -> list:
        """The block computing ``outputs`` given the truth values ``known`` and the nodes
        ``printed`` in enclosing blocks: items ``('def', n)``, ``('store', res, nz, n)`` and
        ``('if', c, then_block, else_block)``.

        Every store follows every load of the function (loads are printed before the first
        branch that needs them, stores at the end of the branches or after them), so an output
        may be the array an input is read from.
        """
        memo: dict[int, int] = {}
        outputs = [(r, nz, self.g.simplify(n, known, memo)) for r, nz, n in outputs]
        cone = self.cone(m for r, _, n in outputs for m in self.roots(r, n)) - printed
        c, sides = self.branch(outputs, known, printed, cone)
        block: list = []
        if c is None:
            first = self.schedule([m for r, _, n in outputs for m in self.roots(r, n)], cone,
                                  rest=False)
            block.extend(("def", n) for n in first)
            done = set(first)
            for r, nz, n in outputs:  # each output's values, then its store
                for m in self.order(self.roots(r, n), cone - done):
                    block.append(("def", m))
                    done.add(m)
                block.extend(self.stores(r, nz, n))
            return block
        (yes, yes_known, yes_cone), (no, no_known, no_cone) = sides
        common = [a for a, b in zip(yes, no) if a[2] == b[2]]
        shared = (self.cone([c]) | (yes_cone & no_cone)) - printed
        roots = [c] + [m for r, _, n in yes + no for m in self.roots(r, n)]
        block.extend(("def", n) for n in self.schedule(roots, shared))
        printed = printed | shared
        differ = [k for k, (a, b) in enumerate(zip(yes, no)) if a[2] != b[2]]
        block.append(("if", c, self.emit([yes[k] for k in differ], yes_known, printed),
                      self.emit([no[k] for k in differ], no_known, printed)))
        for r, nz, n in common:
            block.extend(self.stores(r, nz, n))
        return block

    def choose_inline(self, block: list) -> None:
        """Write a value into its only use, as by hand, when that use is

        * a logic operation, a select's condition or an ``if`` and the value a truth value
          (``a <= x && x <= b``): the compiler then evaluates it short-circuit, with branches,
          instead of materialising every comparison;
        * a select's arm (``c ? a : (x + 1.0)``): it is then computed only when selected (the
          count of rejected readings, the integrator clamp).
        """
        uses: dict[int, list[str]] = {}

        def walk(items):
            for item in items:
                if item[0] == "def":
                    node = self.g.nodes[item[1]]
                    for k, a in enumerate(node.args):
                        if node.op == "select":
                            kind = "logic" if k == 0 else "arm"
                        else:
                            kind = "logic" if node.op in _LOGIC or node.op == "!" else "other"
                        uses.setdefault(a, []).append(kind)
                elif item[0] == "store":
                    uses.setdefault(item[3], []).append("other")
                elif item[0] == "idef":  # an integer temporary reads truth values
                    node = self.g.nodes[item[1]]
                    for k, a in enumerate(node.args):
                        if not self._compound(a):
                            kind = "logic" if node.op == "select" and k == 0 else "other"
                            uses.setdefault(a, []).append(kind)
                elif item[0] == "istore":
                    if not self._compound(item[2]):
                        uses.setdefault(item[2], []).append("other")
                else:
                    uses.setdefault(item[1], []).append("logic")
                    walk(item[2])
                    walk(item[3])

        walk(block)
        for n, users in uses.items():
            op = self.g.nodes[n].op
            if op in ("input", "const", "bool") or len(users) != 1:
                continue
            truth = op in _COMPARE or op in _LOGIC or op == "!"
            if users == ["arm"] or (truth and users == ["logic"]):
                self.inline.add(n)

    def lines(self, block: list, depth: int = 1) -> list[str]:
        pad = "  " * depth
        out = []
        for item in block:
            if item[0] == "def":
                if item[1] not in self.inline:
                    out.append(pad + self.definition(item[1]))
            elif item[0] == "store":
                out.append(f"{pad}res[{self.real_out[item[1]]}][{item[2]}] = "
                           f"{self.as_real(item[3])};")
            elif item[0] == "idef":
                out.append(f"{pad}const int i{item[1]} = {self.int_expression(item[1])};")
            elif item[0] == "istore":
                out.append(f"{pad}ires[{item[1]}][{item[3]}] = (int32_t)({self.iname(item[2])});")
            else:
                out.append(f"{pad}if ({self.as_bool(item[1])}) {{")
                out.extend(self.lines(item[2], depth + 1))
                out.append(f"{pad}}} else {{")
                out.extend(self.lines(item[3], depth + 1))
                out.append(f"{pad}}}")
        return out


def print_function(f: ca.Function, name: str, real: str, ctype: str = "virco_real_t",
                   int_outputs: tuple[str, ...] = (), int_inputs: tuple[str, ...] = ()) -> str:
    """C definition of ``static int name(arg, res, iarg, ires)`` computing SX function ``f``.

    Parameters
    ----------
    f : casadi.Function
        A straight-line SX function (no calls, no integer work).
    name : str
        Name of the static C function.
    real : {'double', 'float'}
        Real type of the literals.
    ctype : str
        C name of the real type.
    int_outputs : tuple of str
        Outputs that are exact integers (counts, a sum of status bits): computed in ``int``
        and stored as ``int32_t`` to ``ires[j]`` (j: the order among the integer outputs of f)
        instead of ``res``, so the caller gets the integers without a round trip through the
        real type. Names f does not have are ignored.
    int_inputs : tuple of str
        Inputs that are integers (at most :data:`INT_INPUT_MAX` in magnitude), read as
        ``int32_t`` from ``iarg[j]``. Names f does not have are ignored.

    Raises
    ------
    UnsupportedOperation
        If f is not an SX function, uses an operation the printer does not know, or an
        integer output is not provably an integer within int32.
    """
    if not f.is_a("SXFunction"):
        raise UnsupportedOperation(f"{f.name()}: only SX functions can be printed")
    g, outputs = _graph_of(f)
    ints_out = [k for k in range(f.n_out()) if f.name_out(k) in int_outputs]
    ints_in = [k for k in range(f.n_in()) if f.name_in(k) in int_inputs]
    slots = {k: j for j, k in enumerate(ints_out)}
    islots = {k: j for j, k in enumerate(ints_in)}
    real_in = {k: j for j, k in enumerate(k for k in range(f.n_in()) if k not in islots)}
    real_out = {k: j for j, k in enumerate(k for k in range(f.n_out()) if k not in slots)}
    p = _Printer(f, g, real, ctype, slots, islots, (real_in, real_out))
    for r, _, n in outputs:
        if r in slots and p.bound(n) is None:
            raise UnsupportedOperation(f"{f.name()}: output {f.name_out(r)!r} is not provably "
                                       f"an integer within int32")
    block = p.emit(outputs, {}, set())
    p.choose_inline(block)

    def kind(i, table, prefix):
        return f" (integer, {prefix}[{table[i]}])" if i in table else ""

    signature = ", ".join(f"{f.name_in(i)}[{f.nnz_in(i)}]{kind(i, islots, 'iarg')}"
                          for i in range(f.n_in()))
    results = ", ".join(f"{f.name_out(i)}[{f.nnz_out(i)}]{kind(i, slots, 'ires')}"
                        for i in range(f.n_out()))
    text = "\n".join(p.lines(block))
    unused = "".join(f"  (void){v};\n" for v in ("arg", "res", "iarg", "ires")
                     if f"{v}[" not in text)
    return (f"/* {f.name()}: ({signature}) -> ({results}): the {f.n_instructions()} SX "
            f"instructions\n * of CasADi {ca.__version__}, printed by codegen/sx_printer.py. */\n"
            f"static int {name}(const {ctype} **arg, {ctype} **res, const int32_t **iarg, "
            f"int32_t **ires)\n{{\n{unused}"
            + text + "\n  return 0;\n}\n")
