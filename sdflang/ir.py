"""The typed SSA IR: one hash-consed graph of scalar nodes per program.

Vectors and matrices exist only in the front end; lowering scalarizes them, so every node
is a scalar of one of four types (float, int, uint, bool). Nodes are interned: building a
node that already exists returns the existing id (common subexpression elimination), and a
node whose arguments are all constants is folded on the spot. Params are never constants, so
nothing that depends on a param is folded. Because arguments are built before their users,
node ids are a topological order.

Cell reductions are structured: ``CELL`` leaves (one per axis) stand for the current cell's
integer coordinate and a ``REDUCE`` node combines its ``value`` argument over the cells.
A node belongs to the body of every reduction whose ``CELL`` leaves it depends on; see
:meth:`Graph.reductions_of`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .diagnostics import Span


class Ty(enum.Enum):
    """Scalar types of IR nodes."""

    F = "float"
    I = "int"  # noqa: E741 - the natural one-letter name of the int type
    U = "uint"
    B = "bool"


class Op(enum.Enum):
    # leaves
    CONST = "const"      # attr: the value (float, int or bool)
    PARAM = "param"      # attr: (param name, component index)
    POINT = "point"      # attr: axis 0..2
    CELL = "cell"        # attr: (reduction id, neighbourhood size, axis); arg: base coordinate
    # float and integer arithmetic (the node type says which semantics apply)
    NEG = "neg"
    ADD = "add"
    SUB = "sub"
    MUL = "mul"
    DIV = "div"
    REM = "rem"          # integer remainder, C semantics (truncated)
    MIN = "min"
    MAX = "max"
    ABS = "abs"
    SIGN = "sign"
    # float functions
    SIN = "sin"
    COS = "cos"
    TAN = "tan"
    ASIN = "asin"
    ACOS = "acos"
    ATAN = "atan"
    ATAN2 = "atan2"
    EXP = "exp"
    LOG = "log"
    POW = "pow"
    SQRT = "sqrt"
    FLOOR = "floor"
    CEIL = "ceil"
    MOD = "mod"          # floored: x - y * floor(x / y) (GLSL mod)
    FMOD = "fmod"        # truncated, exact (C fmod)
    SMIN = "smin"        # quadratic smooth minimum, args (a, b, k)
    LENGTH = "length"    # Euclidean norm of 2 or 3 args
    # comparisons and logic
    LT = "lt"
    LE = "le"
    GT = "gt"
    GE = "ge"
    EQ = "eq"
    NE = "ne"
    AND = "and"
    OR = "or"
    NOT = "not"
    SELECT = "select"    # args (cond, if_true, if_false)
    # bitwise (int and uint)
    BAND = "band"
    BOR = "bor"
    BXOR = "bxor"
    BNOT = "bnot"
    SHL = "shl"          # shift amount taken modulo 32
    SHR = "shr"          # arithmetic for int, logical for uint
    CAST = "cast"        # to the node's type
    REDUCE = "reduce"    # attr: (kind, reduction id, size); args (value, cond, fallback)
    REACH = "reach"      # attr: neighbourhood size; args: the centre (x, y, z). The distance from the
    #                      centre to the nearest cell outside its neighbourhood (see spec, Sec. 7)


# Enum hashes its members by name in Python code; ops and types are looked up in sets and dicts
# on every node the analyses visit, so they hash by identity in C (members are singletons, and a
# name's hash is randomized per process anyway: no set of them has a fixed order either way).
Op.__hash__ = object.__hash__  # type: ignore[method-assign]
Ty.__hash__ = object.__hash__  # type: ignore[method-assign]

LEAVES = {Op.CONST, Op.PARAM, Op.POINT, Op.CELL}
COMPARISONS = {Op.LT, Op.LE, Op.GT, Op.GE, Op.EQ, Op.NE}
NOT_FOLDABLE = {Op.PARAM, Op.POINT, Op.CELL, Op.REDUCE}

_NP_DTYPES = {Ty.I: np.int32, Ty.U: np.uint32, Ty.B: np.bool_}


def np_dtype(ty: Ty, float_dtype=np.float64):
    """The numpy dtype that holds a value of IR type ty."""
    return float_dtype if ty is Ty.F else _NP_DTYPES[ty]


@dataclass(frozen=True)
class Node:
    """One SSA value: an op applied to earlier nodes (by id)."""

    op: Op
    ty: Ty
    args: tuple[int, ...] = ()
    attr: Any = None


def _const_key(ty: Ty, value):
    # -0.0 and 0.0 (and NaN payloads) must not be merged by Python's == on floats.
    if ty is Ty.F:
        return ("f", float(value).hex() if not math.isnan(value) else "nan")
    return (ty.value, value)


COMMUTATIVE = frozenset({Op.ADD, Op.MUL, Op.BAND, Op.BOR, Op.BXOR, Op.EQ, Op.NE, Op.AND, Op.OR})


class Graph:
    """A hash-consed, constant-folding builder and store of IR nodes."""

    def __init__(self) -> None:
        self.nodes: list[Node] = []
        self.spans: list[Span | None] = []
        self._index: dict[tuple, int] = {}
        self._rids: list[frozenset[int]] = []
        self._next_rid = 0
        self.current_span: Span | None = None  # the span given to nodes built without one

    def __len__(self) -> int:
        return len(self.nodes)

    # --- building --------------------------------------------------------------------------------
    def const(self, ty: Ty, value, span: Span | None = None) -> int:
        """The id of a constant of type ty (normalized: ints wrap to 32 bits)."""
        value = normalize_const(ty, value)
        return self._intern(Node(Op.CONST, ty, (), value), ("const", _const_key(ty, value)), span)

    def add(self, op: Op, ty: Ty, args: tuple[int, ...] | list[int], attr=None, span: Span | None = None) -> int:
        """Build (or find) a node, folding it when all its arguments are constants."""
        args = tuple(args)
        if op not in NOT_FOLDABLE and args and all(self.nodes[a].op is Op.CONST for a in args):
            return self.const(ty, self._fold(op, ty, args, attr), span)
        simplified = self._simplify(op, ty, args)
        if simplified is not None:
            return simplified
        # a + b and b + a are one node (IEEE and wrapping integer + and * commute bit for bit)
        key_args = tuple(sorted(args)) if op in COMMUTATIVE else args
        return self._intern(Node(op, ty, args, attr), (op, ty, key_args, attr), span)

    def new_rid(self) -> int:
        """A fresh id for a cell reduction."""
        self._next_rid += 1
        return self._next_rid

    def _intern(self, node: Node, key: tuple, span: Span | None) -> int:
        found = self._index.get(key)
        if found is not None:
            return found
        nid = len(self.nodes)
        self.nodes.append(node)
        self.spans.append(span if span is not None else self.current_span)
        self._index[key] = nid
        rids = frozenset().union(*(self._rids[a] for a in node.args)) if node.args else frozenset()
        if node.op is Op.CELL:
            rids = rids | {node.attr[0]}
        elif node.op is Op.REDUCE:
            rids = rids - {node.attr[1]}
        self._rids.append(rids)
        return nid

    def _fold(self, op: Op, ty: Ty, args: tuple[int, ...], attr):
        from .evaluate import apply_op  # the reference semantics are the folding semantics

        vals = []
        for a in args:
            n = self.nodes[a]
            vals.append(np.array([n.attr], dtype=np_dtype(n.ty)))
        with np.errstate(all="ignore"):
            out = apply_op(Node(op, ty, args, attr), vals, [self.nodes[a].ty for a in args])
        return out.reshape(-1)[0].item()

    def _simplify(self, op: Op, ty: Ty, args: tuple[int, ...]) -> int | None:
        """Identities that hold bit for bit (x*1, x+0 for ints, x/1, select on a constant)."""
        def const_of(i):
            n = self.nodes[args[i]]
            return n.attr if n.op is Op.CONST else None

        if op is Op.SELECT:
            c = const_of(0)
            if c is not None:
                return args[1] if c else args[2]
            if args[1] == args[2]:
                return args[1]
        elif op is Op.MUL and ty is not Ty.B:
            if const_of(1) == 1 and _is_one(self.nodes[args[1]]):
                return args[0]
            if const_of(0) == 1 and _is_one(self.nodes[args[0]]):
                return args[1]
        elif op in (Op.ADD, Op.SUB, Op.BOR, Op.BXOR) and ty in (Ty.I, Ty.U) and const_of(1) == 0:
            return args[0]
        elif op is Op.DIV and const_of(1) == 1 and _is_one(self.nodes[args[1]]):
            return args[0]
        elif op is Op.DIV and ty is Ty.F and const_of(1) == 0:
            # x / +-0 is x * +-inf exactly in IEEE arithmetic; targets (GLSL) need not divide by zero
            inf = math.copysign(math.inf, self.nodes[args[1]].attr)
            return self.add(Op.MUL, Ty.F, (args[0], self.const(Ty.F, inf)))
        elif op in (Op.AND, Op.OR):
            for i in (0, 1):
                c = const_of(i)
                if c is not None:
                    other = args[1 - i]
                    if op is Op.AND:
                        return other if c else args[i]
                    return args[i] if c else other
        elif op is Op.NEG:
            inner = self.nodes[args[0]]
            if inner.op is Op.NEG:
                return inner.args[0]
        elif op is Op.CAST and self.nodes[args[0]].ty is ty:
            return args[0]
        return None

    # --- queries ---------------------------------------------------------------------------------
    def reductions_of(self, nid: int) -> frozenset[int]:
        """The ids of the reductions whose body node nid belongs to."""
        return self._rids[nid]

    def reachable(self, roots) -> list[int]:
        """All node ids reachable from roots, in topological (id) order."""
        seen: set[int] = set()
        stack = list(roots)
        while stack:
            n = stack.pop()
            if n in seen:
                continue
            seen.add(n)
            stack.extend(self.nodes[n].args)
        return sorted(seen)

    def describe(self, roots=None) -> str:
        """A readable listing of the nodes (for debugging and `sdfc check --ir`)."""
        ids = self.reachable(roots) if roots is not None else range(len(self.nodes))
        lines = []
        for i in ids:
            n = self.nodes[i]
            args = ", ".join(f"%{a}" for a in n.args)
            attr = "" if n.attr is None else f" [{n.attr!r}]"
            lines.append(f"%{i}: {n.ty.value} = {n.op.value}({args}){attr}")
        return "\n".join(lines)


def _is_one(node: Node) -> bool:
    return node.op is Op.CONST and node.ty is not Ty.B and node.attr == 1


def normalize_const(ty: Ty, value):
    """Python value of a constant, with integers wrapped to 32 bits."""
    if ty is Ty.F:
        return float(value)
    if ty is Ty.B:
        return bool(value)
    v = int(value) & 0xFFFFFFFF
    if ty is Ty.I and v >= 0x80000000:
        v -= 0x100000000
    return v
