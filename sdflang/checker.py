"""The checker: names, types, arity, recursion, ranges -- and lowering to the IR in the same walk.

Checking and lowering share one typed walk over the AST (an elaborator): every expression is
type-checked and, when well-typed, scalarized into IR nodes at once, so the type rules live in
one place. Functions are inlined at each call. Every function body is also checked once on its
own (with placeholder arguments) so errors in functions no entry calls are still reported.

Errors are collected (duplicates from repeated inlining are merged) and raised together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import ast
from .builtins import BUILTIN_CONSTANTS, BUILTINS
from .diagnostics import Diagnostic, SdfError, Span, did_you_mean
from .hashing import multilinear_hash, random01
from .ir import Graph, Op, Ty
from .types import ERR, TYPE_NAMES, VECTOR_OF_SIZE, CellVar, Type, Val, unify_scalars

PARAM_TYPES = (Type.FLOAT, Type.VEC2, Type.VEC3, Type.MAT3)
REDUCTION_KINDS = ("min", "max", "sum")
NEIGHBOURHOODS = {"cells2": 2, "cells3": 3}
SWIZZLE = {"x": 0, "y": 1, "z": 2}
CELL_FIELDS = ("cell", "ix", "iy", "iz", "hash")
CELL_METHODS = ("rand", "rand3")
INT_MIN, INT_MAX, UINT_MAX = -(2**31), 2**31 - 1, 2**32 - 1


@dataclass
class ParamInfo:
    """A declared param: its type, default and optional range (Python values)."""

    name: str
    type: Type
    default: tuple[float, ...]
    lo: tuple[float, ...] | None
    hi: tuple[float, ...] | None
    span: Span
    scalar_range: bool = True

    def shaped(self, flat):
        """A flat tuple of components in the JSON shape of this param's type."""
        if flat is None:
            return None
        if self.type is Type.FLOAT:
            return flat[0]
        if self.type is Type.MAT3:
            return [list(flat[0:3]), list(flat[3:6]), list(flat[6:9])]
        return list(flat)


@dataclass
class EntryInfo:
    """An exported `sdf` entry and the IR node of its value."""

    name: str
    root: int
    span: Span


class Elaborator:
    """Checks a set of parsed modules and lowers their entries into one IR graph."""

    def __init__(self, main: ast.Module, modules: list[ast.Module]):
        self.main = main
        self.modules = modules
        self.g = Graph()
        self.diags: list[Diagnostic] = []
        self._seen: set[tuple] = set()
        self.functions: dict[str, ast.Function] = {}
        self.consts: dict[str, ast.Const] = {}
        self.param_decls: dict[str, ast.Param] = {}
        self.params: dict[str, ParamInfo] = {}
        self._const_values: dict[str, tuple[Type, tuple] | None] = {}
        self._const_busy: list[str] = []
        self.stack: list[str] = []
        self.entries: list[EntryInfo] = []
        self._constant_what: str | None = None  # set while elaborating a compile-time constant
        self.checked: set[str] = set()  # functions whose body has been elaborated at least once
        # (function, constant context, argument types and ids) -> the inlined result in self.g: a
        # call whose arguments are nodes already inlined with is the same nodes again (the graph
        # interns every node but a reduction), so f(x) + f(x), nested, stays linear, not 2^depth
        self._inlined: dict[tuple, Val] = {}

    # --- diagnostics -----------------------------------------------------------------------------
    def error(self, message: str, span: Span | None, notes: list[Diagnostic] | None = None) -> Val:
        key = ("error", message, span.start if span else None, span.end if span else None,
               span.source.path if span else None)
        if key not in self._seen:
            self._seen.add(key)
            self.diags.append(Diagnostic("error", message, span, notes or []))
        return ERR

    def warning(self, message: str, span: Span | None) -> None:
        key = ("warning", message, span.start if span else None, span.source.path if span else None)
        if key not in self._seen:
            self._seen.add(key)
            self.diags.append(Diagnostic("warning", message, span))

    @property
    def has_errors(self) -> bool:
        return any(d.severity == "error" for d in self.diags)

    # --- top level -------------------------------------------------------------------------------
    def run(self) -> None:
        self._collect_definitions()
        for decl in self.param_decls.values():
            self._declare_param(decl)
        for name, decl in self.consts.items():
            self._const_value(name, decl.name_span)
        if not self.main.entries:
            src = self.main.source
            self.error("no 'sdf' entry: a program needs at least one, e.g. 'sdf shape(p) = length(p) - 1.0;'",
                       Span(src, 0, 1) if src is not None else None)
        seen_entries: dict[str, ast.Entry] = {}
        for entry in self.main.entries:
            if entry.name in seen_entries:
                self._duplicate("sdf entry", entry.name, entry.name_span, seen_entries[entry.name].name_span)
                continue
            seen_entries[entry.name] = entry
            self._lower_entry(entry)
        # Functions no entry inlined are checked on their own, those no other function calls
        # first (so a chain of calls is walked once): a function inlined anywhere was checked there.
        called = {name for fn in self.functions.values() for name in _called_names(fn.body)}
        order = sorted(self.functions.values(), key=lambda fn: fn.name in called)
        for fn in order:
            if fn.name not in self.checked:
                self._check_function_alone(fn)
        self.diags.sort(key=_diagnostic_order)
        if not self.has_errors:
            self._warn_unused_params()

    def _duplicate(self, what: str, name: str, span: Span, first: Span) -> None:
        self.error(f"{what} '{name}' is defined twice", span,
                   [Diagnostic("note", f"'{name}' was first defined here", first)])

    def _collect_definitions(self) -> None:
        values: dict[str, Span] = {}
        for mod in self.modules:
            is_main = mod is self.main
            for item in mod.order:
                if isinstance(item, ast.Import):
                    continue
                if isinstance(item, (ast.Param, ast.Entry)) and not is_main:
                    kind = "param" if isinstance(item, ast.Param) else "sdf entry"
                    self.error(f"{kind} '{item.name}' in an imported module: modules may declare only "
                               "functions and consts; params and entries belong to the main file", item.name_span)
                    continue
                if isinstance(item, ast.Function):
                    if item.name in self.functions:
                        self._duplicate("function", item.name, item.name_span, self.functions[item.name].name_span)
                    else:
                        self.functions[item.name] = item
                        if item.name in BUILTINS:
                            self.warning(f"function '{item.name}' shadows the builtin of the same name", item.name_span)
                elif isinstance(item, (ast.Param, ast.Const)):
                    if item.name in BUILTIN_CONSTANTS:
                        self.error(f"'{item.name}' is a builtin constant and cannot be redefined", item.name_span)
                    elif item.name in values:
                        self._duplicate("name", item.name, item.name_span, values[item.name])
                    else:
                        values[item.name] = item.name_span
                        if isinstance(item, ast.Param):
                            self.param_decls[item.name] = item
                        else:
                            self.consts[item.name] = item

    # --- params and consts -----------------------------------------------------------------------
    def _resolve_type(self, name: str, span: Span, allowed=None, what: str = "type") -> Type | None:
        t = TYPE_NAMES.get(name)
        if t is None:
            self.error(f"unknown type '{name}'{did_you_mean(name, TYPE_NAMES)}", span)
            return None
        if allowed is not None and t not in allowed:
            spelled = ", ".join(str(a) for a in allowed[:-1]) + f" or {allowed[-1]}"
            self.error(f"a {what} must be {spelled}, not {t}", span)
            return None
        return t

    def constant(self, expr: ast.Expr, what: str) -> Val:
        """Elaborate an expression that must fold to constants (defaults, ranges, consts)."""
        saved, self._constant_what = self._constant_what, what
        try:
            v = self.expr(expr, [])
        finally:
            self._constant_what = saved
        if v.ok and not all(self.g.nodes[i].op is Op.CONST for i in v.ids):
            return self.error(f"{what} must be a constant expression (no params or points)", expr.span)
        return v

    def _flat_consts(self, v: Val) -> tuple:
        return tuple(self.g.nodes[i].attr for i in v.ids)

    def _declare_param(self, decl: ast.Param) -> None:
        t = self._resolve_type(decl.type_name, decl.type_span, PARAM_TYPES, "param type")
        default = self.constant(decl.default, "a param default")
        lo = self.constant(decl.lo, "a range bound") if decl.lo is not None else None
        hi = self.constant(decl.hi, "a range bound") if decl.hi is not None else None
        if t is None or not default.ok:
            return
        default = self.coerce(default, t, decl.default.span, f"the default of param '{decl.name}'")
        if not default.ok:
            return
        info = ParamInfo(decl.name, t, tuple(float(x) for x in self._flat_consts(default)), None, None, decl.span)
        if lo is not None and hi is not None:
            bounds = []
            for b, expr in ((lo, decl.lo), (hi, decl.hi)):
                if not b.ok:
                    return
                target = Type.FLOAT if b.type.is_numeric_scalar else t
                b = self.coerce(b, target, expr.span, "a range bound")
                if not b.ok:
                    return
                flat = tuple(float(x) for x in self._flat_consts(b))
                if not all(math.isfinite(x) for x in flat):
                    self.error("a range bound must be finite", expr.span)
                    return
                bounds.append(flat * t.size if len(flat) == 1 else flat)
                info.scalar_range = info.scalar_range and len(flat) == 1
            info.lo, info.hi = bounds
            for i, (a, d, z) in enumerate(zip(info.lo, info.default, info.hi)):
                comp = "" if t is Type.FLOAT else f" (component {i})"
                if a > z:
                    self.error(f"empty range for param '{decl.name}'{comp}: {_num(a)} > {_num(z)}", decl.lo.span.to(decl.hi.span))
                    return
                if not a <= d <= z:
                    self.error(f"default {_num(d)} of param '{decl.name}'{comp} is outside its range "
                               f"[{_num(a)}, {_num(z)}]", decl.default.span)
                    return
        for d in info.default:
            if not math.isfinite(d):
                self.error(f"default of param '{decl.name}' is not finite", decl.default.span)
                return
        self.params[decl.name] = info

    def _const_value(self, name: str, span: Span) -> Val:
        decl = self.consts[name]
        if name in self._const_values:
            cached = self._const_values[name]
            if cached is None:
                return ERR
            t, flat = cached
            return Val(t, tuple(self.g.const(t.scalar, x) for x in flat))
        if name in self._const_busy:
            return self.error(f"const '{name}' is defined in terms of itself", span)
        self._const_busy.append(name)
        saved, self.stack = self.stack, []
        v = self.constant(decl.value, f"const '{name}'")
        self.stack = saved
        self._const_busy.pop()
        if v.ok and decl.type_name is not None:
            t = self._resolve_type(decl.type_name, decl.type_span)
            v = self.coerce(v, t, decl.value.span, f"const '{name}'") if t is not None else ERR
        self._const_values[name] = (v.type, self._flat_consts(v)) if v.ok else None
        return v

    # --- functions and entries -------------------------------------------------------------------
    def _check_function_alone(self, fn: ast.Function) -> None:
        """Check a function body with placeholder arguments, in a scratch graph."""
        saved_graph, self.g = self.g, Graph()
        saved_inlined, self._inlined = self._inlined, {}
        args = []
        for i, prm in enumerate(fn.params):
            t = self._resolve_type(prm.type_name, prm.type_span, tuple(TYPE_NAMES.values()), "parameter type")
            if t is None:
                args.append(ERR)
                continue
            ids = tuple(self.g.add(Op.PARAM, t.scalar, (), ("$arg", fn.name, i, k)) for k in range(t.size))
            args.append(Val(t, ids))
        self._inline(fn, args, [p.name_span for p in fn.params], fn.name_span)
        self.g, self._inlined = saved_graph, saved_inlined

    def _inline(self, fn: ast.Function, args: list[Val], arg_spans: list[Span], call_span: Span) -> Val:
        if fn.name in self.stack:
            chain = " -> ".join(self.stack[self.stack.index(fn.name):] + [fn.name])
            return self.error(f"recursive call of '{fn.name}' ({chain}): functions are inlined, so "
                              "recursion is not allowed", call_span)
        if len(args) != len(fn.params):
            return self.error(f"'{fn.name}' takes {len(fn.params)} argument{'s' * (len(fn.params) != 1)}, "
                              f"got {len(args)}", call_span,
                              [Diagnostic("note", f"'{fn.name}' is defined here", fn.name_span)])
        scope: dict[str, Val] = {}
        for prm, arg, span in zip(fn.params, args, arg_spans):
            if prm.name in scope:
                self.error(f"parameter '{prm.name}' is defined twice", prm.name_span)
            t = self._resolve_type(prm.type_name, prm.type_span, tuple(TYPE_NAMES.values()), "parameter type")
            scope[prm.name] = self.coerce(arg, t, span, f"argument '{prm.name}' of '{fn.name}'") if t else ERR
        key = None
        if all(v.ok and v.cell is None for v in scope.values()):
            key = (fn.name, self._constant_what, tuple((v.type, v.ids) for v in scope.values()))
            if key in self._inlined:
                return self._inlined[key]
        rid = self.g._next_rid
        self.stack.append(fn.name)
        self.checked.add(fn.name)
        try:
            result = self.expr(fn.body, [scope])
        finally:
            self.stack.pop()
        if fn.ret_type is not None and result.ok:
            t = self._resolve_type(fn.ret_type, fn.ret_span)
            if t is None:
                return ERR
            result = self.coerce(result, t, result_span(fn.body), f"the result of '{fn.name}'")
        if key is not None and result.ok and result.cell is None and self.g._next_rid == rid:
            # (a body with a reduction is inlined again: each reduction is a node of its own)
            self._inlined[key] = result
        return result

    def _lower_entry(self, entry: ast.Entry) -> None:
        if entry.point_type is not None and entry.point_type != "vec3":
            self.error(f"the point of an sdf entry is a vec3, not {entry.point_type}", entry.point_type_span)
        point = Val(Type.VEC3, tuple(self.g.add(Op.POINT, Ty.F, (), axis) for axis in range(3)))
        v = self.expr(entry.body, [{entry.point: point}])
        if not v.ok:
            return
        v = self.coerce(v, Type.FLOAT, result_span(entry.body), f"sdf entry '{entry.name}'")
        if v.ok:
            self.entries.append(EntryInfo(entry.name, v.ids[0], entry.span))

    def _warn_unused_params(self) -> None:
        used = set()
        for nid in self.g.reachable([e.root for e in self.entries]):
            node = self.g.nodes[nid]
            if node.op is Op.PARAM:
                used.add(node.attr[0])
        for name in self.params:
            if name not in used:
                self.warning(f"param '{name}' does not affect any sdf entry", self.param_decls[name].name_span)

    # --- coercion --------------------------------------------------------------------------------
    def coerce(self, v: Val, target: Type, span: Span, what: str) -> Val:
        """Implicit conversions: int/uint -> float (also into vectors by splat), int -> uint."""
        if not v.ok:
            return ERR
        if v.type is target:
            return v
        if target is Type.FLOAT and v.type.is_integer:
            return self.cast(v, Type.FLOAT)
        if target is Type.UINT and v.type is Type.INT:
            return self.cast(v, Type.UINT)
        return self.error(f"{what} must be {target}, but this is {v.type}", span)

    def cast(self, v: Val, target: Type) -> Val:
        """Convert a scalar value to another scalar type."""
        return Val(target, (self.g.add(Op.CAST, target.scalar, v.ids),))

    def as_float(self, v: Val, span: Span, what: str) -> Val:
        """A float, vec2, vec3 or mat3 value; ints become floats, anything else is an error."""
        if not v.ok:
            return ERR
        if v.type in (Type.FLOAT, Type.VEC2, Type.VEC3, Type.MAT3):
            return v
        if v.type.is_integer:
            return self.cast(v, Type.FLOAT)
        return self.error(f"{what} must be a number or vector, but this is {v.type}", span)

    # --- expressions -----------------------------------------------------------------------------
    def expr(self, e: ast.Expr, scope: list[dict]) -> Val:
        method = getattr(self, "_e_" + type(e).__name__)
        saved, self.g.current_span = self.g.current_span, e.span
        try:
            return method(e, scope)
        finally:
            self.g.current_span = saved

    def _e_IntLit(self, e: ast.IntLit, scope) -> Val:
        if e.unsigned:
            if e.value > UINT_MAX:
                return self.error(f"integer literal {e.value} does not fit in a uint (at most {UINT_MAX})", e.span)
            return Val(Type.UINT, (self.g.const(Ty.U, e.value),))
        if e.value > INT_MAX:
            return self.error(f"integer literal {e.value} does not fit in an int (at most {INT_MAX}); "
                              "add 'u' for a uint or write it as a float", e.span)
        return Val(Type.INT, (self.g.const(Ty.I, e.value),))

    def _e_FloatLit(self, e: ast.FloatLit, scope) -> Val:
        if not math.isfinite(e.value):
            return self.error("float literal is too large (it overflows to infinity)", e.span)
        return Val(Type.FLOAT, (self.g.const(Ty.F, e.value),))

    def _e_BoolLit(self, e: ast.BoolLit, scope) -> Val:
        return Val(Type.BOOL, (self.g.const(Ty.B, e.value),))

    def _e_Var(self, e: ast.Var, scope) -> Val:
        for frame in reversed(scope):
            if e.name in frame:
                return frame[e.name]
        if e.name in self.consts:
            return self._const_value(e.name, e.span)
        if e.name in self.param_decls:
            if self._constant_what is not None:
                return self.error(f"{self._constant_what} must be a constant expression, but '{e.name}' is a param "
                                  "(params are runtime inputs)", e.span)
            info = self.params.get(e.name)
            if info is None:
                return ERR
            return Val(info.type, tuple(self.g.add(Op.PARAM, Ty.F, (), (e.name, k)) for k in range(info.type.size)))
        if e.name in BUILTIN_CONSTANTS:
            return Val(Type.FLOAT, (self.g.const(Ty.F, BUILTIN_CONSTANTS[e.name]),))
        if e.name in self.functions or e.name in BUILTINS:
            return self.error(f"'{e.name}' is a function; call it as {e.name}(...)", e.span)
        visible = [n for frame in scope for n in frame] + list(self.consts) + list(self.param_decls) + list(BUILTIN_CONSTANTS)
        return self.error(f"unknown name '{e.name}'{did_you_mean(e.name, visible)}", e.span)

    def _e_Block(self, e: ast.Block, scope) -> Val:
        frame: dict[str, Val] = {}
        spans: dict[str, Span] = {}
        inner = scope + [frame]
        for let in e.lets:
            v = self.expr(let.value, inner)
            if let.type_name is not None and v.ok:
                t = self._resolve_type(let.type_name, let.type_span)
                v = self.coerce(v, t, let.value.span, f"'{let.name}'") if t else ERR
            if let.name in frame:
                self.error(f"'{let.name}' is already defined in this block (values are immutable; "
                           "choose a new name)", let.name_span,
                           [Diagnostic("note", f"'{let.name}' was first defined here", spans[let.name])])
            if v.type is Type.CELL:
                self.error("a cell cannot be bound with let; use its fields directly", let.name_span)
            frame[let.name] = v
            spans[let.name] = let.name_span
        return self.expr(e.result, inner)

    def _e_Cond(self, e: ast.Cond, scope) -> Val:
        test = self.expr(e.test, scope)
        a = self.expr(e.then, scope)
        b = self.expr(e.other, scope)
        if test.ok and test.type is not Type.BOOL:
            return self.error(f"the condition of '?:' must be bool, but this is {test.type}", e.test.span)
        if not (test.ok and a.ok and b.ok):
            return ERR
        for v, side in ((a, e.then), (b, e.other)):
            if v.type is Type.CELL:
                return self.error("a cell cannot be selected with '?:'; use its fields", side.span)
        t = unify_scalars(a.type, b.type) if a.type.is_numeric_scalar and b.type.is_numeric_scalar else None
        if t is not None:
            a, b = self.cast_to(a, t), self.cast_to(b, t)
        if a.type is not b.type or a.type is Type.CELL:
            return self.error(f"the branches of '?:' have different types: {a.type} and {b.type}", e.span)
        return Val(a.type, tuple(self.g.add(Op.SELECT, self.g.nodes[x].ty, (test.ids[0], x, y))
                                 for x, y in zip(a.ids, b.ids)))

    def cast_to(self, v: Val, t: Type) -> Val:
        return v if v.type is t else self.cast(v, t)

    def _e_Unary(self, e: ast.Unary, scope) -> Val:
        if e.op == "-" and isinstance(e.operand, ast.IntLit) and not e.operand.unsigned and e.operand.value == INT_MAX + 1:
            return Val(Type.INT, (self.g.const(Ty.I, INT_MIN),))
        v = self.expr(e.operand, scope)
        if not v.ok:
            return ERR
        if e.op == "!":
            if v.type is not Type.BOOL:
                return self.error(f"'!' needs a bool, but this is {v.type}", e.operand.span)
            return Val(Type.BOOL, (self.g.add(Op.NOT, Ty.B, v.ids),))
        if e.op == "~":
            if not v.type.is_integer:
                return self.error(f"'~' needs an int or uint, but this is {v.type}", e.operand.span)
            return Val(v.type, (self.g.add(Op.BNOT, v.type.scalar, v.ids),))
        if v.type in (Type.BOOL, Type.CELL):
            return self.error(f"unary '{e.op}' needs a number, vector or matrix, but this is {v.type}", e.operand.span)
        if e.op == "+":
            return v
        return Val(v.type, tuple(self.g.add(Op.NEG, self.g.nodes[i].ty, (i,)) for i in v.ids))

    def _e_Binary(self, e: ast.Binary, scope) -> Val:
        a = self.expr(e.left, scope)
        b = self.expr(e.right, scope)
        if not (a.ok and b.ok):
            return ERR
        from .operators import binary  # the operator rules live with their lowering

        return binary(self, e, a, b)

    def _e_Field(self, e: ast.Field, scope) -> Val:
        base = self.expr(e.base, scope)
        if not base.ok:
            return ERR
        if base.type is Type.CELL:
            return self._cell_field(base.cell, e)
        if base.type.is_vector:
            n = base.type.size
            letters = "xyz"[:n]
            if not (1 <= len(e.name) <= 3) or any(ch not in letters for ch in e.name):
                return self.error(f"'{e.name}' is not a swizzle of a {base.type} (use 1 to 3 of "
                                  f"{', '.join(letters)})", e.name_span)
            return Val(VECTOR_OF_SIZE[len(e.name)], tuple(base.ids[SWIZZLE[ch]] for ch in e.name))
        return self.error(f"{article(base.type)} {base.type} has no field '{e.name}'", e.name_span)

    def _cell_field(self, cell: CellVar, e: ast.Field) -> Val:
        ix, iy, iz = cell.coords
        if e.name == "cell":
            return Val(Type.VEC3, tuple(self.g.add(Op.CAST, Ty.F, (c,)) for c in cell.coords))
        if e.name in ("ix", "iy", "iz"):
            return Val(Type.INT, (cell.coords["xyz".index(e.name[1])],))
        if e.name == "hash":
            return Val(Type.UINT, (multilinear_hash(self.g, ix, iy, iz),))
        if e.name in CELL_METHODS:
            base = e.base.name if isinstance(e.base, ast.Var) else "c"
            return self.error(f"'{e.name}' is a method of cells: write {base}.{e.name}(k) with an integer k",
                              e.name_span)
        return self.error(f"a cell has no field '{e.name}'{did_you_mean(e.name, CELL_FIELDS + CELL_METHODS)}; "
                          f"it has {', '.join(CELL_FIELDS)} and rand(k), rand3(k)", e.name_span)

    def _e_Method(self, e: ast.Method, scope) -> Val:
        base = self.expr(e.base, scope)
        args = [self.expr(a, scope) for a in e.args]
        if not base.ok or not all(a.ok for a in args):
            return ERR
        if base.type is not Type.CELL:
            return self.error(f"{article(base.type)} {base.type} has no methods; only cells have (rand, rand3)",
                              e.name_span)
        if e.name not in CELL_METHODS:
            if e.name in CELL_FIELDS:
                return self.error(f"'{e.name}' is a field of cells, not a method: write c.{e.name}", e.name_span)
            return self.error(f"a cell has no method '{e.name}'{did_you_mean(e.name, CELL_METHODS)}", e.name_span)
        if len(args) != 1:
            return self.error(f"'{e.name}' takes 1 argument (the index k), got {len(args)}", e.span)
        k = args[0]
        if not k.type.is_integer:
            return self.error(f"the index of '{e.name}' must be an int or uint, but this is {k.type}", e.args[0].span)
        k = self.cast_to(k, Type.UINT)
        t = multilinear_hash(self.g, *base.cell.coords)
        count = 1 if e.name == "rand" else 3
        ids = []
        for j in range(count):
            kj = k.ids[0] if j == 0 else self.g.add(Op.ADD, Ty.U, (k.ids[0], self.g.const(Ty.U, j)))
            ids.append(random01(self.g, t, kj))
        return Val(VECTOR_OF_SIZE[count], tuple(ids))

    def _e_Call(self, e: ast.Call, scope) -> Val:
        args = [self.expr(a, scope) for a in e.args]
        if e.name in self.functions:
            if not all(a.ok for a in args):
                return ERR
            for a, expr in zip(args, e.args):
                if a.type is Type.CELL:
                    return self.error("a cell cannot be passed to a function; pass its fields", expr.span)
            return self._inline(self.functions[e.name], args, [a.span for a in e.args], e.span)
        spec = BUILTINS.get(e.name)
        if spec is None:
            known = list(self.functions) + list(BUILTINS)
            return self.error(f"unknown function '{e.name}'{did_you_mean(e.name, known)}", e.name_span)
        if not all(a.ok for a in args):
            return ERR
        for a, expr in zip(args, e.args):
            if a.type is Type.CELL:
                return self.error(f"a cell cannot be passed to '{e.name}'; pass its fields", expr.span)
        return spec(self, e, args)

    def _e_Reduction(self, e: ast.Reduction, scope) -> Val:
        if e.kind not in REDUCTION_KINDS:
            return self.error(f"unknown reduction '{e.kind}'; a cell reduction is min, max or sum", e.kind_span)
        size = NEIGHBOURHOODS.get(e.hood)
        if size is None:
            return self.error(f"unknown neighbourhood '{e.hood}'{did_you_mean(e.hood, NEIGHBOURHOODS)}; "
                              "use cells2 (2x2x2 around the nearest cell corner) or cells3 (3x3x3)", e.hood_span)
        center = self.expr(e.center, scope)
        if center.ok and center.type is not Type.VEC3:
            return self.error(f"the centre of a cell reduction must be a vec3, but this is {center.type}", e.center.span)
        if not center.ok:
            return ERR
        base = []
        for c in center.ids:
            if size == 2:
                c = self.g.add(Op.ADD, Ty.F, (c, self.g.const(Ty.F, 0.5)))
            floor = self.g.add(Op.CAST, Ty.I, (self.g.add(Op.FLOOR, Ty.F, (c,)),))
            base.append(self.g.add(Op.SUB, Ty.I, (floor, self.g.const(Ty.I, 1))))
        rid = self.g.new_rid()
        coords = tuple(self.g.add(Op.CELL, Ty.I, (b,), (rid, size, axis)) for axis, b in enumerate(base))
        inner = scope + [{e.var: Val(Type.CELL, (), CellVar(rid, size, coords))}]
        cond = self.g.const(Ty.B, True)
        if e.where is not None:
            w = self.expr(e.where, inner)
            if w.ok and w.type is not Type.BOOL:
                return self.error(f"a 'where' condition must be bool, but this is {w.type}", e.where.span)
            if not w.ok:
                return ERR
            cond = w.ids[0]
        value = self.expr(e.body, inner)
        if value.ok:
            value = self.coerce(value, Type.FLOAT, result_span(e.body), f"the body of a '{e.kind}' reduction")
        if e.fallback is None:
            if e.where is not None and e.kind != "sum":
                return self.error(f"a '{e.kind}' reduction with 'where' needs 'else VALUE' for points where no "
                                  "cell passes", e.where.span)
            fallback = self.g.const(Ty.F, 0.0)
        else:
            if e.where is None:
                self.warning("'else' has no effect without 'where': every cell takes part", e.fallback.span)
            fb = self.expr(e.fallback, scope)
            fb = self.coerce(fb, Type.FLOAT, e.fallback.span, "the 'else' value of a reduction") if fb.ok else ERR
            if not fb.ok:
                return ERR
            fallback = fb.ids[0]
        if not value.ok:
            return ERR
        result = self.g.add(Op.REDUCE, Ty.F, (value.ids[0], cond, fallback), (e.kind, rid, size), e.span)
        if e.kind == "min":
            # Clamp to the neighbourhood's reach (and, with a filter, to the fallback) so that the
            # field is continuous where the neighbourhood changes and never exceeds the distance
            # to the particles of cells outside it (spec/language.md, Sec. 7).
            result = self.g.add(Op.MIN, Ty.F, (result, self.g.add(Op.REACH, Ty.F, center.ids, size)))
            if e.where is not None:
                result = self.g.add(Op.MIN, Ty.F, (result, fallback))
        return Val(Type.FLOAT, (result,))


def _called_names(e) -> set[str]:
    """The names of the functions an expression calls (an AST walk)."""
    out: set[str] = set()
    stack = [e]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Call):
            out.add(node.name)
        if isinstance(node, list):
            stack.extend(node)
        elif hasattr(node, "__dataclass_fields__"):
            stack.extend(getattr(node, f) for f in node.__dataclass_fields__ if f not in ("span",))
    return out


def _diagnostic_order(d: Diagnostic):
    """Report in source order (files in the order they were read, then position)."""
    if d.span is None:
        return (1, "", 0)
    return (0, d.span.source.path, d.span.start)


def article(t: Type) -> str:
    return "an" if str(t) == "int" else "a"


def result_span(e: ast.Expr) -> Span:
    """The span of the expression that gives a (possibly block) expression its value."""
    while isinstance(e, ast.Block):
        e = e.result
    return e.span


def _num(x: float) -> str:
    return repr(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(x)


def check_modules(main: ast.Module, modules: list[ast.Module]) -> Elaborator:
    """Run the checker; raise SdfError (with every diagnostic) if anything is wrong."""
    elab = Elaborator(main, modules)
    elab.run()
    if elab.has_errors:
        raise SdfError(elab.diags)
    return elab

