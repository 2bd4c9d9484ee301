"""The C-like emitter shared by every target: IR graph -> source text, via a Dialect table.

Each target is a small subclass of :class:`CLikeRenderer` in its own file (target_c.py,
target_opencl.py, target_glsl.py): class attributes and a few hooks for its declarations,
pragmas and file assembly, as tinygrad's C-style renderers are built. A new C-like target is one
such file, a Dialect in dialects.py, a prelude, and its name in sdflang/tables.py.

The emitter walks the nodes an entry needs in id order (a topological order), giving each
non-leaf node one `const` variable `vN`; constants become literals, params become struct
field accesses, the point is the function's arguments. A ``REDUCE`` node becomes a loop over
its cells whose body holds exactly the nodes that depend on the loop's cell (see
:meth:`sdflang.ir.Graph.reductions_of`). The C grid function walks the same nodes split by
whether they depend on the x coordinate (:meth:`CLikeRenderer.grid_body`). Output is a pure
function of the program text and the options, so it is byte-identical on every run and machine.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sdflang import __version__
from sdflang.checker import ParamInfo
from sdflang.diagnostics import error
from sdflang.ir import Node, Op, Ty
from sdflang.program import Program
from sdflang.tables import GLSL_VERSIONS, TARGETS  # noqa: F401 (re-exported)
from sdflang.types import Type

from .dialects import DEFAULT_MATH, MATH_MODES, Dialect

_PREFIX_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_REDUCE_OP = {"min": Op.MIN, "max": Op.MAX}
UNROLL_NODES = 2400  # cells x body nodes up to which C and OpenCL unroll a cell reduction
VECTOR_WIDTH = 16  # the lanes of the OpenCL P_gridv kernel's values (prelude_vec.cl's types)
GRIDV_RUN = 128  # consecutive points along x per work-item of P_gridv (its row prefix once for them)
_VEC = {Ty.F: "sdfv_float", Ty.I: "sdfv_int", Ty.U: "sdfv_uint", Ty.B: "sdfv_int"}  # masks: -1 true, 0 false
_VCAST = {  # (to, from) -> the 16-lane spelling of a cast (OpenCL: the same values as the scalar casts)
    (Ty.F, Ty.B): "select((sdfv_float)0.0f, (sdfv_float)1.0f, {0})",
    (Ty.F, Ty.I): "convert_float16({0})", (Ty.F, Ty.U): "convert_float16({0})",
    (Ty.I, Ty.F): "sdfv_f2i({0})", (Ty.U, Ty.F): "sdfv_f2u({0})",
    (Ty.I, Ty.U): "as_int16({0})", (Ty.I, Ty.B): "(-{0})",
    (Ty.U, Ty.I): "as_uint16({0})", (Ty.U, Ty.B): "as_uint16(-{0})",
    (Ty.B, Ty.F): "({0} != 0.0f)", (Ty.B, Ty.I): "({0} != 0)", (Ty.B, Ty.U): "({0} != 0u)",
}
_HELPER_RE = re.compile(r"(?<![\w.>])sdf_")  # a prelude helper's name in a template


@dataclass(frozen=True)
class Options:
    """What to generate: the target, the symbol prefix, precision and GLSL version."""

    target: str = "c"
    prefix: str | None = None
    double: bool = False
    glsl_version: str = "450"
    glsl_mode: str = "standalone"  # standalone, include, shadertoy or vulkan (spec/abi.md, "GLSL hosts")
    glsl_set: int = 0  # vulkan: the descriptor set and binding of the params' uniform block
    glsl_binding: int = 0
    glsl_push_constants: bool = False  # vulkan: the params as push constants instead of a uniform block
    bound_leaves: int = 16  # boxes of the k-d tree of the runtime Lipschitz bound (sdflang.bounds)
    math: str = DEFAULT_MATH  # precise | fast | native (spec/abi.md, "Math modes")
    param_grad: bool = False  # also P_param_grad: the entry and its derivatives by every param (spec/abi.md)


def check_prefix(prefix: str) -> str:
    """A prefix must be a plain identifier that no target reserves."""
    if not _PREFIX_RE.match(prefix) or "__" in prefix or prefix.startswith("gl_"):
        raise error(f"--prefix '{prefix}': a prefix is a letter followed by letters, digits and single '_' "
                    "(not starting with 'gl_')")
    return prefix


def symbol(prefix: str, suffix: str) -> str:
    """A generated name: prefix and suffix joined by one '_' (never '__', which GLSL reserves)."""
    return prefix + ("" if prefix.endswith("_") else "_") + suffix


def default_prefix(entry_name: str) -> str:
    """The symbol prefix for an entry: its name, unless a target reserves it."""
    return ("sdf_" + entry_name) if entry_name.startswith("gl_") else entry_name


def field_names(params: list[ParamInfo]) -> dict[str, str]:
    """Struct field names for params: the param's name, with `_` appended to reserved words."""
    from .dialects import KEYWORDS

    names = {p.name: (p.name + "_" if p.name in KEYWORDS else p.name) for p in params}
    seen: dict[str, str] = {}
    for param, mangled in names.items():
        if mangled in seen:
            raise error(f"params '{seen[mangled]}' and '{param}' both become the struct field '{mangled}' "
                        "(a reserved word gets a '_' appended); rename one")
        seen[mangled] = param
    return names


def float_literal(value: float, dialect: Dialect, double: bool) -> str:
    """A literal that reads back as exactly the value at the target precision."""
    if not double:
        with np.errstate(over="ignore"):
            value = float(np.float32(value))  # what the target holds (may overflow to infinity)
    if np.isnan(value):
        return dialect.nan
    if np.isinf(value):
        return dialect.infinity if value > 0 else f"(-{dialect.infinity})"
    text = repr(float(value)) if double else str(np.float32(value))
    if "e" not in text and "." not in text and "inf" not in text:
        text += ".0"
    if "e" in text and "." not in text.split("e")[0]:
        mant, exp = text.split("e")
        text = f"{mant}.0e{exp}"
    text = text if double else text + dialect.float_suffix
    return f"({text})" if text.startswith("-") else text


def int_literal(value: int, ty: Ty) -> str:
    if ty is Ty.U:
        return f"{value}u"
    if value == -(2**31):
        return "(-2147483647 - 1)"
    return f"({value})" if value < 0 else str(value)


class CLikeRenderer:
    """What every target shares: the walk of the graph, the loops of cell reductions, the grid
    split, the spelling of ops through the target's Dialect. A target is a subclass
    (backends/target_*.py) that sets the class attributes below and overrides the hooks of its
    declarations (params, variables, comments), pragmas and file assembly (``render_file``)."""

    target = ""  # the name in sdflang.tables.TARGETS
    dialect: staticmethod  # the factory of the target's Dialect (dialects.py)
    glsl = False  # GLSL spellings where C and OpenCL share theirs (also read by bound.BoundEmitter)
    function_qualifier = ""  # what the bound's functions are declared with (C: static inline)
    sincos_ref = "&"  # how sdf_fast_sincos takes its outputs (GLSL: out parameters)
    reciprocal_division = True  # --math native divides by a param as a multiplication by its reciprocal
    unit_name = ""  # what two files of one prefix would collide in (the include guard's #error)

    def __init__(self, program: Program, entry: str | None, opts: Options):
        self.check_options(opts)
        if opts.math not in MATH_MODES:
            raise error(f"--math '{opts.math}': choose precise, fast or native")
        self.p = program
        self.entry = program.entry(entry)
        self.opts = opts
        self.d = type(self).dialect()
        self.prefix = check_prefix(opts.prefix) if opts.prefix else default_prefix(self.entry.name)
        self.fields = field_names(program.params)
        self.g = program.graph
        self.lines: list[str] = []
        self.expr: dict[int, str] = {}
        self._param_base = "params->"  # C and OpenCL: how params are read (P_grid reads its local copy)
        self._loops: dict[int, frozenset[int]] = {}  # reduction id -> the loops open in its body
        self._squared: set[int] = set()  # LENGTH nodes emitted as their squared sum (see grid_body)
        self._uses: dict[int, int] | None = None  # users per node, where min/max reductions may defer sqrt
        self._vary: set[int] | None = None  # P_gridv: the nodes that hold 16 lanes (they depend on px)
        self._fixed: set[int] | None = None  # the nodes of params and constants only (_invariant_divisor)

    # --- the target's hooks -----------------------------------------------------------------------
    def check_options(self, opts: Options) -> None:
        """A target refuses the options it cannot honour (a located error)."""

    def point(self, axis: int) -> str:
        return f"p{'xyz'[axis]}"

    def var_qualifier(self, ty: Ty) -> str:
        """What a float variable of a sincos pair or a reduction's accumulator is declared with."""
        return ""

    def const_qualifier(self, ty: Ty) -> str:
        """What every other variable is declared with."""
        return "const "

    def unroll_pragma(self, cells: int) -> list[str]:
        """The lines before an unrolled cell loop."""
        return []

    def _comment(self, text: str) -> str:
        return f"/* {text} */"

    def declare(self, ty: Ty, type_name: str, name: str, init: str, mutable: bool = False) -> str:
        """A local's declaration statement: a constant (each node's value) or a variable (an
        accumulator)."""
        qualifier = self.var_qualifier(ty) if mutable else self.const_qualifier(ty)
        return f"{qualifier}{type_name} {name} = {init};"

    def ternary(self, cond: str, a: str, b: str) -> str:
        return f"{cond} ? {a} : {b}"

    def loop_header(self, k: str, count: int) -> str:
        return f"for ({self.tname(Ty.I)} {k} = 0; {k} < {count}; ++{k}) {{"

    def header_kind(self) -> str:
        raise NotImplementedError

    def header_lines(self, text: list[str]) -> list[str]:
        return ["/* " + text[0]] + [" * " + t for t in text[1:]] + [" */"]

    def render_file(self, body: list[str]) -> str:
        raise NotImplementedError

    # --- names and types -------------------------------------------------------------------------
    def tname(self, ty: Ty) -> str:
        return self.d.type_name(ty, self.opts.double)

    @property
    def real(self) -> str:
        return self.tname(Ty.F)

    def helper_suffix(self) -> str:
        """What a float prelude helper's name takes at this precision: C's `f` in float (as libm's
        sinf), OpenCL's `_d` in double (its float and double helpers coexist in one program)."""
        if self.opts.double:
            return self.d.helper_suffix_double
        return self.d.math_suffix_float

    def param_access(self, name: str, k: int) -> str:
        info = self.p.param(name)
        f = self.fields[name]
        if info.type is Type.FLOAT:
            return f"{self._param_base}{f}"
        return f"{self._param_base}{f}[{k}]"

    def leaf(self, node: Node) -> str:
        if node.op is Op.CONST:
            if node.ty is Ty.F:
                return float_literal(node.attr, self.d, self.opts.double)
            if node.ty is Ty.B:
                return "true" if node.attr else "false"
            return int_literal(node.attr, node.ty)
        if node.op is Op.POINT:
            return self.point(node.attr)
        if node.op is Op.PARAM:
            return self.param_access(*node.attr)
        raise AssertionError(node.op)

    # --- body ------------------------------------------------------------------------------------
    def emit_body(self) -> list[str]:
        root = self.entry.root
        ids = self.g.reachable([root])
        self._trig = self._trig_pairs(ids)
        self._loops = self._loop_nests(ids)
        body: list[str] = []
        self._scope(ids, frozenset(), body, 1)
        body.append(f"    return {self.expr[root]};")
        return body

    def _loop_nests(self, ids: list[int]) -> dict[int, frozenset[int]]:
        """Reduction id -> the loops open in its body: its own and those of the reductions around it."""
        g = self.g
        reduce_of = {g.nodes[n].attr[1]: n for n in ids if g.nodes[n].op is Op.REDUCE}
        loops: dict[int, frozenset[int]] = {}
        for rid in sorted(reduce_of, key=reduce_of.get, reverse=True):  # an outer REDUCE has a larger id
            loops[rid] = frozenset({rid}).union(*(loops[r] for r in g.reductions_of(reduce_of[rid])))
        return loops

    def _nest(self, nid: int) -> frozenset[int]:
        """The loops open where node nid is computed."""
        return frozenset().union(*(self._loops[r] for r in self.g.reductions_of(nid)))

    def _scope(self, ids: list[int], active: frozenset[int], out: list[str], depth: int,
               newest: int | None = None) -> None:
        """Emit the nodes of ids that belong in the loop nest `active` whose innermost loop is the
        reduction `newest` (None: outside every loop): those whose reductions are open and include
        newest. A node of an inner reduction that does not depend on the outer one's cell is
        emitted inside the inner loop (recomputed per outer cell)."""
        pad = "    " * depth
        for nid in ids:
            rids = self.g.reductions_of(nid)
            if nid in self.expr or not (rids <= active and (newest in rids if newest is not None else not rids)):
                continue
            node = self.g.nodes[nid]
            if node.op in (Op.CONST, Op.POINT, Op.PARAM):
                self.expr[nid] = self.leaf(node)
            elif nid in self._trig:
                self._sincos(self._trig[nid], out, pad)
            elif node.op is Op.REDUCE:
                self._reduce(nid, node, ids, active, out, depth)
            elif node.op is Op.CELL:
                rid, size, axis = node.attr
                k = f"k{rid}"
                offset = {0: f"({k} % {size})", 1: f"(({k} / {size}) % {size})", 2: f"({k} / {size * size})"}[axis]
                if self._lanes(nid):
                    offset = self._broadcast(offset, Ty.I)
                self._define(nid, node.ty, self._apply(Op.ADD, Ty.I, [self.expr[node.args[0]], offset],
                                                       vector=self._lanes(nid)), out, pad)
            elif node.op in (Op.SHL, Op.SHR) and node.ty is Ty.U and self._const_shift(node) is not None:
                # uint shifts by a constant below 32 need no masking helper
                op = "<<" if node.op is Op.SHL else ">>"
                self._define(nid, node.ty, f"({self.expr[node.args[0]]} {op} {self._const_shift(node)})", out, pad)
            elif nid in self._squared:
                self._define(nid, node.ty, "(" + " + ".join(f"{a} * {a}" for a in (self.expr[a] for a in node.args)) + ")",
                             out, pad)
            elif self._lanes(nid) and self._const_divisor(node):
                # 16 lanes by a constant that is neither 0 nor -1: the operator itself, which the
                # compiler turns into multiplies (the helper's guarding select hides the constant)
                op = "/" if node.op is Op.DIV else "%"
                self._define(nid, node.ty, f"({self._lane_arg(node.args[0])} {op} {self._lane_arg(node.args[1])})", out, pad)
            elif self._lanes(nid):
                self._define(nid, node.ty, self._vector_apply(node), out, pad)
            elif self._invariant_divisor(node):
                self._define(nid, node.ty, self._reciprocal([self.expr[a] for a in node.args]), out, pad)
            else:
                args = [self.expr[a] for a in node.args]
                arg_ty = self.g.nodes[node.args[0]].ty if node.args else None
                self._define(nid, node.ty, self._apply(node.op, node.ty, args, arg_ty, node.attr), out, pad)

    # --- P_gridv: 16 lanes -----------------------------------------------------------------------
    def _lanes(self, nid: int) -> bool:
        """Whether node nid holds 16 lanes (in P_gridv, the nodes that depend on px)."""
        return self._vary is not None and nid in self._vary

    @staticmethod
    def _broadcast(text: str, ty: Ty) -> str:
        if ty is Ty.B:
            return f"((sdfv_int)(-(int)({text})))"  # true -> -1 in every lane
        return f"(({_VEC[ty]})({text}))"

    def _lane_arg(self, a: int) -> str:
        """Operand a of a 16-lane node: its lanes, or its scalar value in every lane."""
        return self.expr[a] if self._lanes(a) else self._broadcast(self.expr[a], self.g.nodes[a].ty)

    def _vector_apply(self, node: Node) -> str:
        args = [self._lane_arg(a) for a in node.args]
        arg_ty = self.g.nodes[node.args[0]].ty if node.args else None
        if node.op is Op.CAST:
            return _VCAST[(node.ty, arg_ty)].format(args[0])
        if self._invariant_divisor(node):  # the reciprocal of the scalar divisor, once
            return self._reciprocal([args[0], self.expr[node.args[1]]])
        if node.op is Op.SELECT:
            cond = node.args[0]
            if self._lanes(cond):
                return f"select({args[2]}, {args[1]}, {args[0]})"
            return f"({self.expr[cond]} ? {args[1]} : {args[2]})"
        return self._apply(node.op, node.ty, args, arg_ty, node.attr, vector=True)

    def grid_body(self, row_depth: int, lanes: bool = False, axes: frozenset[int] = frozenset({0}),
                  param_base: str | None = None) -> tuple[list[str], list[str], str]:
        """The entry split for the C P_grid and the OpenCL P_gridv: (row prefix, per-point lines,
        result expression).

        The row prefix, once per (j, k) row at depth row_depth, holds every node that does not
        depend on px (the y and z parts and the params). A top-level cell reduction that depends
        on px stays in the per-point part (depth row_depth + 1), but its body nodes that do not
        depend on px are computed in the prefix too, once per cell, into arrays `cN[cells]` that
        the per-point loop reads: the cell loop keeps its order and semantics, every node keeps
        its operation and operands, so the values are the entry's bit for bit. Params are read
        from the grid function's local copy (C) or the kernel's by-value struct (OpenCL).

        lanes=True (P_gridv): the per-point nodes hold 16 lanes, 16 consecutive points along x
        (float16, int16, uint16; bools as int16 masks); the prefix stays scalar. axes: the point
        coordinates that vary per point ({0}: the rows' x; {0, 1, 2}: P_evalv, 16 points anywhere,
        whose prefix holds only what depends on the params). param_base: how the params are read
        (default: the grid kernels' copy).
        """
        g, root = self.g, self.entry.root
        ids = g.reachable([root])
        self.expr, self._squared = {}, set()
        self._param_base = param_base if param_base is not None else ("params." if lanes else "local.")
        self._trig = self._trig_pairs(ids)
        self._uses = {}
        for nid in ids:
            for a in set(g.nodes[nid].args):
                self._uses[a] = self._uses.get(a, 0) + 1
        xdep: set[int] = set()  # the nodes that depend on px
        for nid in ids:
            node = g.nodes[nid]
            if (node.op is Op.POINT and node.attr in axes) or any(a in xdep for a in node.args):
                xdep.add(nid)
        reduce_of = {g.nodes[n].attr[1]: n for n in ids if g.nodes[n].op is Op.REDUCE}
        self._loops = self._loop_nests(ids)
        row: list[int] = []
        cells: dict[int, list[int]] = {}  # top-level px-dependent reduction id -> its hoisted body nodes
        for nid in ids:
            if nid in xdep:
                continue
            varying = [r for r in self._nest(nid) if reduce_of[r] in xdep]
            if not varying:
                row.append(nid)  # also the bodies of reductions that do not depend on px
            elif len(varying) == 1 and not g.reductions_of(reduce_of[varying[0]]):
                cells.setdefault(varying[0], []).append(nid)
        pad = "    " * row_depth
        prefix: list[str] = []
        self._scope(row, frozenset(), prefix, row_depth)
        hoisted = {n for body in cells.values() for n in body}
        point = [n for n in ids if n not in hoisted and n not in row]
        needed = sorted({a for n in point for a in g.nodes[n].args if a in hoisted})
        for rid, body in cells.items():
            size = g.nodes[reduce_of[rid]].attr[2]
            stored = [n for n in needed if n in body]
            if not stored:
                continue
            k = f"k{rid}"
            prefix += [f"{pad}{self.tname(g.nodes[n].ty)} c{n}[{size ** 3}];" for n in stored]
            prefix.append(f"{pad}for ({self.tname(Ty.I)} {k} = 0; {k} < {size ** 3}; ++{k}) {{")
            self._scope(body, frozenset({rid}), prefix, row_depth + 1, rid)
            prefix += [f"{pad}    c{n}[{k}] = {self.expr[n]};" for n in stored]
            prefix.append(f"{pad}}}")
            for n in stored:
                self.expr[n] = f"c{n}[{k}]"
        lines: list[str] = []
        self._vary = xdep if lanes else None
        self._scope(point, frozenset(), lines, row_depth + 1)
        result = self._lane_arg(root) if lanes else self.expr[root]
        self._param_base, self._uses, self._vary = "params->", None, None
        return prefix, lines, result

    def _trig_pairs(self, ids: list[int]) -> dict[int, tuple[int, int]]:
        """sin and cos of one argument (in one loop scope) share one sdf_fast_sincos call."""
        if self.d.math_template(Op.SIN, self.opts.math, self.opts.double) != "sdf_fast_sin({0})":
            return {}
        found: dict[tuple[Op, int], int] = {}
        for nid in ids:
            node = self.g.nodes[nid]
            if node.op in (Op.SIN, Op.COS):
                found[(node.op, node.args[0])] = nid
        pairs = {}
        for (op, arg), nid in found.items():
            other = found.get((Op.COS, arg)) if op is Op.SIN else None
            if other is not None and self.g.reductions_of(nid) == self.g.reductions_of(other):
                pairs[nid] = pairs[other] = (nid, other)
        return pairs

    def _sincos(self, pair: tuple[int, int], out: list[str], pad: str) -> None:
        s, c = pair
        arg = self.expr[self.g.nodes[s].args[0]]
        ref = self.sincos_ref
        lanes = self._lanes(s)
        precise = self.var_qualifier(Ty.F)
        out.append(f"{pad}{precise}{_VEC[Ty.F] if lanes else self.real} v{s}, v{c};")
        out.append(f"{pad}{'sdfv' if lanes else 'sdf'}_fast_sincos({arg}, {ref}v{s}, {ref}v{c});")
        self.expr[s], self.expr[c] = f"v{s}", f"v{c}"

    def _const_divisor(self, node: Node) -> bool:
        """An integer division or remainder by a constant that is neither 0 nor -1 (nothing to
        guard: C's / and % are sdflang's there)."""
        if node.op not in (Op.DIV, Op.REM) or node.ty not in (Ty.I, Ty.U):
            return False
        b = self.g.nodes[node.args[1]]
        return b.op is Op.CONST and b.attr not in (0, -1)

    def _const_shift(self, node: Node) -> str | None:
        amount = self.g.nodes[node.args[1]]
        if amount.op is not Op.CONST or not 0 <= amount.attr < 32:
            return None
        return f"{amount.attr}u"

    def _apply(self, op: Op, ty: Ty, args: list[str], arg_ty: Ty | None = None, attr=None,
               vector: bool = False, exact: bool = False) -> str:
        """An op's spelling over argument expressions; vector=True: the 16-lane helper (sdfv_)
        where the scalar spelling calls a prelude helper (sdf_), every argument 16 lanes;
        exact=True: min and max with their NaN rule under every math mode (the bound's code)."""
        def fmt(template: str) -> str:
            return (_HELPER_RE.sub("sdfv_", template) if vector else template).format(*args)

        if op is Op.REACH:
            sfx = self.helper_suffix()
            slots = ", ".join("{" + str(i) + "}" for i in range(len(args)))
            return fmt(f"sdf_reach{attr}{sfx}({slots})")
        if op is Op.LENGTH:
            squares = " + ".join(f"{a} * {a}" for a in args)
            inner = f"({squares})"
            return self.d.template(Op.SQRT, Ty.F, None, self.opts.double).format(inner)
        if op in (Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE, Op.CAST):
            return fmt(self.d.template(op, ty, arg_ty, self.opts.double))
        own = self.d.math_template(op, self.opts.math, self.opts.double)
        if own is not None:
            return fmt(own)
        if self.contracts() and not exact and (op, ty) in self.d.native_ops:
            return fmt(self.d.native_ops[(op, ty)])
        return fmt(self.d.template(op, ty, None, self.opts.double))

    def _invariant_divisor(self, node: Node) -> bool:
        """Whether a float division is `--math native`'s multiplication by the reciprocal: its
        divisor depends on params only (no point, no cell; a constant divisor is left to the
        compiler) and its dividend does not, so the compiler computes the reciprocal once outside a
        loop over points (spec/abi.md, "Math modes"). C and OpenCL: GLSL's native is its precise."""
        if node.op is not Op.DIV or node.ty is not Ty.F or not self.contracts() or not self.reciprocal_division:
            return False
        if self._fixed is None:
            fixed: set[int] = set()
            for nid in self.g.reachable([self.entry.root]):
                n = self.g.nodes[nid]
                if n.op in (Op.CONST, Op.PARAM) or (n.op not in (Op.POINT, Op.CELL) and n.args
                                                     and all(a in fixed for a in n.args)):
                    fixed.add(nid)
            self._fixed = fixed
        d = self.g.nodes[node.args[1]]
        return node.args[1] in self._fixed and node.args[0] not in self._fixed and d.op is not Op.CONST

    def _reciprocal(self, args: list[str]) -> str:
        return f"({args[0]} * ({float_literal(1.0, self.d, self.opts.double)} / {args[1]}))"

    def _define(self, nid: int, ty: Ty, text: str, out: list[str], pad: str) -> None:
        name = f"v{nid}"
        out.append(pad + self.declare(ty, _VEC[ty] if self._lanes(nid) else self.tname(ty), name, text))
        self.expr[nid] = name

    def _reduce(self, nid: int, node: Node, ids: list[int], active, out: list[str], depth: int) -> None:
        kind, rid, size = node.attr
        value, cond, fallback = node.args
        pad = "    " * depth
        acc, hit, k = f"a{nid}", f"h{nid}", f"k{rid}"
        lanes, cond_lanes = self._lanes(nid), self._lanes(cond)  # P_gridv: 16-lane accumulator, mask
        zero = float_literal(0.0, self.d, self.opts.double)
        out.append(pad + self.declare(Ty.F, _VEC[Ty.F] if lanes else self.real, acc,
                                      self._broadcast(zero, Ty.F) if lanes else zero, mutable=True))
        out.append(pad + self.declare(Ty.B, "sdfv_int" if cond_lanes else self.tname(Ty.B), hit,
                                      self._broadcast("false", Ty.B) if cond_lanes else "false", mutable=True))
        body_ids = [m for m in ids if rid in self._nest(m)]
        if size ** 3 * len(body_ids) <= UNROLL_NODES:
            # unrolled, the loop over points around it can vectorize (compilers vectorize innermost loops)
            out += self.unroll_pragma(size ** 3)
        out.append(pad + self.loop_header(k, size ** 3))
        inner = active | {rid}
        # min and max of lengths: of the squared sums, one sqrt after the loop (sqrt is correctly
        # rounded, so monotonic: the same value bit for bit); only where nothing else uses the length
        deferred = (self._uses is not None and kind in _REDUCE_OP and self.g.nodes[value].op is Op.LENGTH
                    and value not in self.expr and self._uses.get(value) == 1)
        if deferred:
            self._squared.add(value)
        self._scope(body_ids, inner, out, depth + 1, rid)
        v, c = (self._lane_arg(value) if lanes else self.expr[value]), self.expr[cond]
        combine = (self._apply(_REDUCE_OP[kind], Ty.F, [acc, v]) if kind in _REDUCE_OP else f"({acc} + {v})")
        if self.g.nodes[cond].op is Op.CONST and self.g.nodes[cond].attr:
            out.append(f"{pad}    {acc} = {self.ternary(hit, combine, v)};")
            out.append(f"{pad}    {hit} = true;")
        elif cond_lanes:
            out.append(f"{pad}    {acc} = select({acc}, select({v}, {combine}, {hit}), {c});")
            out.append(f"{pad}    {hit} = {hit} || {c};")
        else:
            out.append(f"{pad}    {acc} = {self.ternary(c, '(' + self.ternary(hit, combine, v) + ')', acc)};")
            out.append(f"{pad}    {hit} = {hit} || {c};")
        out.append(f"{pad}}}")
        result = self.d.template(Op.SQRT, Ty.F, None, self.opts.double).format(acc) if deferred else acc
        other = self._lane_arg(fallback) if lanes else self.expr[fallback]
        chosen = f"select({other}, {result}, {hit})" if cond_lanes else self.ternary(hit, result, other)
        self._define(nid, Ty.F, chosen, out, pad)

    # --- the whole file --------------------------------------------------------------------------
    def struct_fields(self) -> list[str]:
        lines = []
        for p in self.p.params:
            f = self.fields[p.name]
            rng = "" if p.lo is None else f", range [{_fmt_range(p, 'lo')}, {_fmt_range(p, 'hi')}]"
            note = f"{p.type} param '{p.name}', default {_fmt_default(p)}{rng}"
            decl, more = self.field_decl(p, f)
            note += more
            lines.append(f"    {decl:<24} {self._comment(note)}")
        if not lines:
            lines.append(f"    {self.tname(Ty.I)} sdf_unused_;  {self._comment('this entry has no params')}")
        return lines

    def field_decl(self, p: ParamInfo, f: str) -> tuple[str, str]:
        """A param's field in the params struct, and what its comment adds (C and OpenCL: one
        float per component, a mat3 row-major)."""
        if p.type is Type.FLOAT:
            return f"{self.real} {f};", ""
        return f"{self.real} {f}[{p.type.size}];", " (row-major)" if p.type is Type.MAT3 else ""

    def defaults_initializer(self) -> str:
        parts = []
        for p in self.p.params:
            lits = [float_literal(x, self.d, self.opts.double) for x in p.default]
            parts.append(self.default_value(p, lits))
        return ", ".join(parts) if parts else "0"

    def param_rows(self, offsets: bool = True) -> list[dict]:
        """The params as a host's UI reads them: `sdfc check --json`'s description (name, type,
        default, min, max, field), the number of components and, where the struct is flat floats
        (C, OpenCL), the field's byte offset."""
        from sdflang.program import param_json

        size, at, rows = (8 if self.opts.double else 4), 0, []
        for p in self.p.params:
            row = {**param_json(p, self.fields[p.name]), "components": p.type.size}
            if offsets:
                row["offset"] = at * size
            at += p.type.size
            rows.append(row)
        return rows

    def param_table_comment(self, offsets: bool = True) -> list[str]:
        """One comment line holding the params' rows as JSON (spec/abi.md, "The params table")."""
        import json

        what = "JSON; offset: bytes into the struct" if offsets else "JSON"
        return [self._comment(f"sdflang params ({what}): {json.dumps(self.param_rows(offsets))}"), ""]

    def default_value(self, p: ParamInfo, lits: list[str]) -> str:
        """A param's default in the defaults' initializer, from its components' literals."""
        return lits[0] if p.type is Type.FLOAT else "{ " + ", ".join(lits) + " }"

    def header(self) -> list[str]:
        src = Path(self.p.path).name
        kind = self.header_kind()
        prec = "double" if self.opts.double else "float"
        if not self.opts.double:
            prec += f" precision, --math {self.opts.math}"
        else:
            prec += " precision (the library's math)"
            prec = prec.replace(" precision (", " (").replace("double (", "double precision (")
        text = [
            f"Generated by sdfc {__version__} from {src}, entry '{self.entry.name}': {kind}, {prec}.",
            *self.interface(),
            "Do not edit: regenerate with sdfc compile.",
        ]
        return self.header_lines(text)

    def interface(self, more: str = ".") -> list[str]:
        """The header comment's lines naming what the file defines (spec/abi.md); ``more`` ends
        the second line."""
        box = ", {box}()".format(**self.names()) if self.has_box() else ""
        box += ", {param_grad}()".format(**self.names()) if self.opts.param_grad else ""
        return ["Interface (spec/abi.md): {params}, {defaults}(), {eval}(),".format(**self.names()),
                "{lipschitz}(), {normalized}()".format(**self.names()) + box + more]

    def names(self) -> dict[str, str]:
        return {k: symbol(self.prefix, k) for k in ("params", "defaults", "eval", "kernel", "u", "sdf", "lipschitz",
                                                     "normalized", "grid", "box", "param_grad")}

    def bound_body(self) -> list[str]:
        from sdflang import bounds

        from .bound import BoundEmitter

        fn = bounds.build(self.p, self.entry.name, self.opts.bound_leaves)
        return BoundEmitter(self, fn).body()

    def bound_docs(self) -> tuple[list[str], list[str]]:
        """The comments above P_lipschitz and P_normalized."""
        N = self.names()
        doc = [f"{self._comment('A Lipschitz bound of ' + N['eval'] + ' at these params (spec/lipschitz.md); +inf: none known.')}"]
        norm_doc = [self._comment(f"{N['eval']} / {N['lipschitz']}: a field with Lipschitz bound 1 (unchanged where the bound is 0).")]
        return doc, norm_doc

    def has_box(self) -> bool:
        """Whether the entry gets P_box (backends/box.py: every node has a box rule)."""
        from .box import box_supported

        return box_supported(self.g, self.entry.root)

    def box_doc(self) -> list[str]:
        N = self.names()
        return [self._comment(f"Over the box lo <= p <= hi: out[0] <= {N['eval']} <= out[1], |grad {N['eval']}| <= out[2] "
                              "(spec/abi.md, \"The box bound\").")]

    def box_function(self) -> list[str]:
        """P_box(lo, hi, params, out): C, CUDA and OpenCL (out: three reals)."""
        from .box import box_code, box_lines

        R, N = self.real, self.names()
        b, (fmin, fmax, L) = box_code(self, ["lox", "loy", "loz"], ["hix", "hiy", "hiz"])
        body = box_lines(b, [f"    out[0] = {fmin};", f"    out[1] = {fmax};", f"    out[2] = {L};"])
        sig = (f"{self.function_qualifier}void {N['box']}({R} lox, {R} loy, {R} loz, {R} hix, {R} hiy, {R} hiz, "
               f"const {N['params']} *params, {R} *out) {{")
        unused = "    (void)lox; (void)loy; (void)loz; (void)hix; (void)hiy; (void)hiz; (void)params;"
        return self.box_doc() + [sig, unused] + body + ["}", ""]

    # --- P_param_grad: the entry and its derivatives by the params --------------------------------
    def emit_outputs(self, roots: list[int], assign: str) -> list[str]:
        """The statements computing several nodes, then `assign.format(k, value)` for each."""
        ids = self.g.reachable(roots)
        self._trig = self._trig_pairs(ids)
        self._loops = self._loop_nests(ids)
        body: list[str] = []
        self._scope(ids, frozenset(), body, 1)
        return body + ["    " + assign.format(k, self.expr[r]) for k, r in enumerate(roots)]

    def param_grad_signature(self, n: int) -> tuple[list[str], str, list[str]]:
        """The function's first lines, the statement storing output k, its last lines (C, CUDA,
        OpenCL: out[0] the value, out[1 + k] the derivatives)."""
        R, N = self.real, self.names()
        return ([f"{self.param_grad_qualifier()}void {N['param_grad']}({R} px, {R} py, {R} pz, const {N['params']} "
                 f"*params, {R} *out) {{", "    (void)px; (void)py; (void)pz; (void)params;"], "out[{0}] = {1};", ["}"])

    def param_grad_qualifier(self) -> str:
        return self.function_qualifier

    def param_grad_function(self) -> list[str]:
        """P_param_grad: the entry and its forward-mode derivatives by every param component
        (sdflang.paramgrad's IR, emitted by this target's walk)."""
        from dataclasses import replace

        from sdflang.paramgrad import param_graph

        pg = param_graph(self.p, self.entry.name)
        sub = type(self)(replace(self.p, graph=pg.graph), self.entry.name, self.opts)
        first, assign, last = self.param_grad_signature(1 + len(pg.comps))
        comps = ", ".join(f"{n}[{i}]" if self.p.param(n).type.size > 1 else n for n, i in pg.comps)
        N = self.names()
        doc = [self._comment(f"{N['eval']} and its derivatives by the params (spec/abi.md, \"Parameter gradients\"): "
                             f"[0] the value, then d/d{{{comps}}}.")]
        return doc + first + sub.emit_outputs([pg.root, *pg.grads], assign) + last + [""]

    def bound_functions(self) -> list[str]:
        """P_lipschitz(params) and the normalized entry f / L (spec/abi.md), and P_box where the
        entry has it."""
        R, N, zero = self.real, self.names(), float_literal(0.0, self.d, self.opts.double)
        doc, norm_doc = self.bound_docs()
        body = self.bound_body()
        static = self.function_qualifier
        out = doc + [f"{static}{R} {N['lipschitz']}(const {N['params']} *params) {{", "    (void)params;"] + body + ["}", ""]
        out += norm_doc + [f"{static}{R} {N['normalized']}({R} px, {R} py, {R} pz, const {N['params']} *params) {{",
                           f"    const {R} L = {N['lipschitz']}(params);",
                           f"    const {R} d = {N['eval']}(px, py, pz, params);",
                           f"    return L > {zero} ? d / L : d;", "}", ""]
        if self.has_box():
            out += self.box_function()
        if self.opts.param_grad:
            out += self.param_grad_function()
        return out

    def render(self) -> str:
        return self.render_file(self.emit_body())

    def _guarded(self, code: list[str], kind: str) -> str:
        """The file: its header comment, then the code under an include guard unique to the code's
        text (a hash of it), so the same file included or concatenated twice is read once. A second,
        different file of the same prefix in one translation unit (or OpenCL program) is an #error,
        not a silently skipped definition (spec/abi.md, "Several files in one program")."""
        digest = hashlib.sha256("\n".join(code).encode("utf-8")).hexdigest()[:16].upper()
        guard, mark = f"SDFLANG_{self.prefix}_{kind}_{digest}", f"SDFLANG_{self.prefix}_DEFINED"
        target = self.unit_name
        out = self.header() + [f"#ifndef {guard}", f"#define {guard}", f"#ifdef {mark}",
                               f'#error "sdflang: a different generated file already defines the prefix \'{self.prefix}\' '
                               f'in this {target}: regenerate one of them with sdfc compile --prefix NAME"',
                               "#endif", f"#define {mark}", ""]
        return "\n".join(out + code + ["", f"#endif /* {guard} */", ""])

    def contracts(self) -> bool:
        """Whether the float code may contract into fused multiply-adds: `--math native` in float
        (spec/abi.md, "Math modes"); every other mode is evaluated as written."""
        return self.opts.math == "native" and not self.opts.double


def _fmt_default(p: ParamInfo) -> str:
    shaped = p.shaped(tuple(_g(x) for x in p.default))
    return str(shaped).replace("'", "")


def _fmt_range(p: ParamInfo, which: str) -> str:
    flat = p.lo if which == "lo" else p.hi
    if p.scalar_range:
        return _g(flat[0])
    return str(p.shaped(tuple(_g(x) for x in flat))).replace("'", "")


def _g(x: float) -> str:
    return repr(float(x)) if not float(x).is_integer() else str(int(x))


def renderers() -> dict[str, type[CLikeRenderer]]:
    """Each target's renderer class, by name (sdflang.tables.TARGETS, in that order)."""
    from .target_c import CRenderer
    from .target_cuda import CUDARenderer
    from .target_glsl import GLSLRenderer
    from .target_opencl import OpenCLRenderer
    from .target_wgsl import WGSLRenderer

    classes = {cls.target: cls for cls in (CRenderer, OpenCLRenderer, GLSLRenderer, CUDARenderer, WGSLRenderer)}
    return {name: classes[name] for name in TARGETS}


def entry_only_renderer(target: str) -> type[CLikeRenderer]:
    """A target's renderer without P_lipschitz and P_normalized: the entry's code alone, for hosts
    that take the bound from elsewhere (sdfc preview computes it for the params shown; the test
    libraries evaluate the entry only) and so skip the bound's analysis."""
    base = renderers()[target]
    return type(base.__name__ + "EntryOnly", (base,), {"bound_functions": lambda self: []})


def emit(program: Program, entry: str | None = None, opts: Options | None = None) -> str:
    """Generate the source text of one entry for a target."""
    opts = opts or Options()
    cls = renderers().get(opts.target)
    if cls is None:
        raise error(f"unknown target '{opts.target}'; choose one of {', '.join(TARGETS)}")
    return cls(program, entry, opts).render()


def param_layout(program: Program) -> list[tuple[str, ParamInfo]]:
    """The host-side layout of the params struct in C and OpenCL: fields in declaration order,
    each one float (or double) per component, mat3 row-major, no padding."""
    names = field_names(program.params)
    return [(names[p.name], p) for p in program.params]
