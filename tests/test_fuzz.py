"""Property tests of the front end, the evaluator and `sdfc check` on generated and mangled input.

a. A typed generator of random valid programs (params, consts, functions calling each other,
   entries whose bodies are random expression trees of every type, cell reductions): every
   program must load and evaluate, in float32 and float64, without raising.
b. Random text, token soup, mutations of the examples and of generated programs, random bytes:
   the front end either succeeds or raises SdfError whose error diagnostics render as
   `FILE:LINE:COL: error: ...` (or `sdfc: error: ...` without a span); nothing else escapes.
c. `sdfc check` / `sdfc eval` in-process on random bytes: exit 0 or 1, never a traceback.

Every test is derandomized (a fixed seed, no example database), so CI is reproducible.
"""

from __future__ import annotations

import json
import math
import random
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, note, settings
from hypothesis import strategies as st
from sizes import examples

import sdflang
from sdflang.cli import main as sdfc_main
from sdflang.parser import decode_source
from sdflang.program import Program, load_source

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE_PATHS = sorted((ROOT / "examples").rglob("*.sdf")) + sorted((ROOT / "stdlib").glob("*.sdf"))
EXAMPLE_TEXTS = [p.read_text(encoding="utf-8") for p in EXAMPLE_PATHS]


def fuzz_settings(n: int, shrink: bool = True, **kw) -> settings:
    """Bounded, derandomized settings. shrink=False for the big generated programs: shrinking them takes
    minutes, and the failure report (the whole program and a located diagnostic) is readable as it is."""
    if not shrink:
        kw["phases"] = [Phase.explicit, Phase.reuse, Phase.generate]
    return settings(
        max_examples=examples(n),  # a quarter in make test, all of n in make test-full (tests/sizes.py)
        deadline=None,
        derandomize=True,
        database=None,
        print_blob=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example,
                               HealthCheck.function_scoped_fixture, HealthCheck.filter_too_much],
        **kw,
    )


# ==================================================================================================
# a. A typed generator of valid programs
# ==================================================================================================
F, I, U, B, V2, V3, M3 = "float", "int", "uint", "bool", "vec2", "vec3", "mat3"  # noqa: E741 - as in ir.Ty
ALL_TYPES = (F, I, U, B, V2, V3, M3)
NUMERIC = (F, I, U)
VEC_OF = {1: F, 2: V2, 3: V3}
SIZE = {F: 1, V2: 2, V3: 3}
PARAM_TYPES = (F, V3, M3, V2)
SHIFT_OPS = ["<<", ">>"]

# Precedences of what an expression text is, from the grammar (higher binds tighter).
P_TOP, P_TERN, P_OR, P_AND, P_BOR, P_BXOR, P_BAND, P_EQ, P_REL, P_SHIFT, P_ADD, P_MUL, P_UNARY, P_POST, P_ATOM = range(15)
BIN_PREC = {"||": P_OR, "&&": P_AND, "|": P_BOR, "^": P_BXOR, "&": P_BAND, "==": P_EQ, "!=": P_EQ,
            "<": P_REL, "<=": P_REL, ">": P_REL, ">=": P_REL, "<<": P_SHIFT, ">>": P_SHIFT,
            "+": P_ADD, "-": P_ADD, "*": P_MUL, "/": P_MUL, "%": P_MUL}

# Names a user may pick that are not keywords: type names and builtin names are plain identifiers.
TRICKY_NAMES = ["float", "vec3", "mat3", "int", "uint", "bool", "sin", "length", "cells2", "hash3", "rnd", "min"]

# The standard library's functions: (argument types, result type).
STDLIB = {
    "shapes": {"sd_sphere": ([V3, F], F), "sd_box": ([V3, V3], F), "sd_round_box": ([V3, V3, F], F),
               "sd_torus": ([V3, F, F], F), "sd_capsule": ([V3, V3, V3, F], F), "sd_plane": ([V3, V3], F)},
    "tpms": {"gyroid": ([V3], F), "schwarz_p": ([V3], F), "schwarz_d": ([V3], F)},
}


@dataclass
class Fn:
    name: str
    params: list[tuple[str, str]]
    ret: str
    has_reduction: bool = False


@dataclass
class ParamSpec:
    name: str
    type: str
    default: tuple[float, ...]
    lo: tuple[float, ...] | None
    hi: tuple[float, ...] | None


@dataclass
class GenProgram:
    text: str
    params: list[ParamSpec]
    entries: list[str]


@dataclass
class Scope:
    vars: dict[str, str]
    cells: list[str] = field(default_factory=list)
    const_only: bool = False
    fns: list[Fn] = field(default_factory=list)
    reductions: int = 0  # how many more nested reductions are allowed here
    point: str | None = None  # a vec3 that varies from point to point (the entry's point, a vec3 argument)

    def child(self, **kw) -> Scope:
        d = dict(vars=dict(self.vars), cells=list(self.cells), const_only=self.const_only, fns=self.fns,
                 reductions=self.reductions, point=self.point)
        d.update(kw)
        return Scope(**d)


def wrap(e: tuple[str, int], need: int) -> str:
    text, prec = e
    return text if prec >= need else f"({text})"


class Gen:
    """Draws a well-typed program; every method that builds an expression returns (text, precedence).

    Every choice goes through pick / int_in / coin / shuffle, and comes from hypothesis (`draw`, in the property
    tests) or from a seeded random.Random (`rng`, for a fixed sample: see seeded_programs)."""

    def __init__(self, draw=None, rng: random.Random | None = None):
        assert (draw is None) != (rng is None), "give draw or rng"
        self.draw = draw
        self.rng = rng
        self.n = 0
        self.budget = 0
        self.used_names: set[str] = set()

    # --- drawing helpers -------------------------------------------------------------------------
    def pick(self, seq):
        seq = list(seq)
        if self.rng is not None:
            return self.rng.choice(seq)
        return self.draw(st.sampled_from(seq))

    def int_in(self, lo: int, hi: int) -> int:
        if self.rng is not None:
            return self.rng.randint(lo, hi)
        return self.draw(st.integers(lo, hi))

    def coin(self, percent: int) -> bool:
        return self.int_in(0, 99) < percent

    def shuffle(self, items: list) -> None:
        if self.rng is not None:
            self.rng.shuffle(items)
        else:
            self.draw(st.randoms(use_true_random=False)).shuffle(items)

    def fresh(self, prefix: str) -> str:
        self.n += 1
        return f"{prefix}{self.n}"

    def global_name(self, prefix: str) -> str:
        if self.coin(12):
            name = self.pick(TRICKY_NAMES)
            if name not in self.used_names:
                self.used_names.add(name)
                return name
        name = self.fresh(prefix)
        self.used_names.add(name)
        return name

    # --- literals --------------------------------------------------------------------------------
    def float_lit(self) -> tuple[str, int]:
        form = self.int_in(0, 6)
        i, frac = self.int_in(0, 50), self.int_in(0, 999)
        text = [f"{i}.{frac}", f"{i}.0", f".{frac + 1}", f"{i}.", f"{i + 1}e{self.int_in(-4, 3)}",
                f"{i}.{frac}E+{self.int_in(0, 2)}", f"{i}.{frac}e-{self.int_in(0, 6)}"][form]
        if self.coin(20):
            return f"-{text}", P_UNARY
        return text, P_ATOM

    def int_lit(self) -> tuple[str, int]:
        form = self.int_in(0, 4)
        v = self.int_in(0, 2**31 - 1) if form == 3 else self.int_in(0, 40)
        text = [str(v), str(v), f"0x{v:X}", str(v), "2147483647"][form]
        if self.coin(15):
            return f"-{text}", P_UNARY
        return text, P_ATOM

    def uint_lit(self) -> tuple[str, int]:
        form = self.int_in(0, 3)
        v = self.int_in(0, 2**32 - 1) if form == 2 else self.int_in(0, 40)
        return [f"{v}u", f"0x{v:x}u", f"{v}U", "0xFFFFFFFFu"][form], P_ATOM

    def lit(self, t: str) -> tuple[str, int]:
        if t == F:
            return self.float_lit()
        if t == I:
            return self.int_lit()
        if t == U:
            return self.uint_lit()
        if t == B:
            return self.pick(["true", "false"]), P_ATOM
        if t in (V2, V3):
            n = SIZE[t]
            if self.coin(40):
                return f"{t}({self.float_lit()[0]})", P_ATOM
            return f"{t}({', '.join(self.float_lit()[0] for _ in range(n))})", P_ATOM
        if self.coin(50):
            return f"mat3({self.float_lit()[0]})", P_ATOM
        return f"mat3({', '.join(self.float_lit()[0] for _ in range(9))})", P_ATOM

    # --- expressions -----------------------------------------------------------------------------
    def expr(self, t: str, sc: Scope, depth: int) -> tuple[str, int]:
        self.budget -= 1
        if depth <= 0 or self.budget <= 0:
            return self.leaf(t, sc)
        options = [self.leaf] + self.productions(t, sc)
        k = self.int_in(0, len(options) - 1)  # shrinks towards 0, a leaf
        if k == 0:
            return self.leaf(t, sc)
        return options[k](t, sc, depth - 1)

    def leaf(self, t: str, sc: Scope, depth: int = 0) -> tuple[str, int]:
        if sc.cells and t in (F, I, U, V3) and self.coin(40):
            c = sc.cells[-1] if self.coin(70) else self.pick(sc.cells)
            if t == F:
                return f"{c}.rand({self.int_in(0, 9)})", P_POST
            if t == I:
                return f"{c}.{self.pick(['ix', 'iy', 'iz'])}", P_POST
            if t == U:
                return f"{c}.hash", P_POST
            return self.pick([f"{c}.cell", f"{c}.rand3({self.int_in(0, 9)}u)"]), P_POST
        if sc.point and sc.vars.get(sc.point) == V3 and t in (F, V2, V3) and self.coin(40):
            if t == V3:
                return sc.point, P_ATOM
            return f"{sc.point}.{''.join(self.pick('xyz') for _ in range(SIZE[t]))}", P_POST
        names = [n for n, ty in sc.vars.items() if ty == t]
        if names and self.coin(55):
            return self.pick(names), P_ATOM
        if t == F and self.coin(10):
            return self.pick(["PI", "TAU"]), P_ATOM
        return self.lit(t)

    def sub(self, t: str, sc: Scope, depth: int, need: int = P_TOP) -> str:
        return wrap(self.expr(t, sc, depth), need)

    def binop(self, op: str, lt: str, rt: str, sc: Scope, depth: int, rhs=None) -> tuple[str, int]:
        p = BIN_PREC[op]
        left = self.sub(lt, sc, depth, p)
        right = rhs if rhs is not None else self.sub(rt, sc, depth, p + 1)
        return f"{left} {op} {right}", p

    def nonzero(self, t: str, sc: Scope, depth: int) -> str:
        """An integer divisor that cannot fold to a literal zero (a compile error): x | 1 is odd."""
        one = "1u" if t == U and self.coin(50) else "1"
        return f"({self.sub(t, sc, depth, P_BOR)} | {one})"

    def call(self, name: str, args: list[str]) -> tuple[str, int]:
        return f"{name}({', '.join(args)})", P_ATOM

    def gen_args(self, n_args: int, n: int, sc: Scope, depth: int) -> list[str]:
        """Arguments of a genType builtin whose result has n components: at least one of size n."""
        sizes = [n if (n > 1 and self.coin(60)) else 1 for _ in range(n_args)]
        if n > 1 and n not in sizes:
            sizes[self.int_in(0, n_args - 1)] = n
        out = []
        for s in sizes:
            if s == 1:
                t = F if self.coin(70) else self.pick([I, U])
            else:
                t = VEC_OF[s]
            out.append(self.sub(t, sc, depth))
        return out

    def productions(self, t: str, sc: Scope) -> list:
        p = []
        p.append(self.ternary)
        p.append(self.block)
        if [f for f in sc.fns if f.ret == t and not (sc.cells and f.has_reduction)] and not sc.const_only:
            p.append(self.user_call)
        if t == F:
            p += [self.f_arith, self.f_arith, self.f_unary, self.f_swizzle, self.f_func1, self.f_func2, self.f_func3,
                  self.f_geometry, self.f_convert, self.f_rnd]
            if not sc.const_only and sc.reductions > 0:
                p += [self.reduction] * 4
            if sc.cells:
                p += [self.f_cell_rand, self.f_cell_distance, self.f_cell_distance]
        elif t == I:
            p += [self.i_arith, self.i_arith, self.i_bitwise, self.i_unary, self.i_func, self.i_convert]
        elif t == U:
            p += [self.u_arith, self.u_bitwise, self.u_unary, self.u_func, self.u_convert, self.u_hash]
        elif t == B:
            p += [self.b_compare, self.b_compare, self.b_logic, self.b_not, self.b_convert]
        elif t in (V2, V3):
            p += [self.v_arith, self.v_arith, self.v_unary, self.v_swizzle, self.v_func1, self.v_func2, self.v_func3,
                  self.v_ctor, self.v_normalize]
            if t == V3:
                p += [self.v3_cross, self.v3_matmul]
        elif t == M3:
            p += [self.m_arith, self.m_unary, self.m_rot, self.m_ctor, self.m_transpose]
        return p

    # shared forms
    def ternary(self, t, sc, d):
        test = self.sub(B, sc, d, P_OR)
        a_t, b_t = t, t
        if t == F and self.coin(30):
            a_t, b_t = self.pick([(F, I), (I, F), (U, F)])
        elif t == U and self.coin(30):
            a_t, b_t = self.pick([(U, I), (I, U)])
        then = self.sub(a_t, sc, d, P_TOP)
        other = self.sub(b_t, sc, d, P_TERN)
        return f"{test} ? {then} : {other}", P_TERN

    def block(self, t, sc, d, force_result_type=None):
        inner = sc.child()
        lets = []
        for _ in range(self.int_in(0, 3)):
            lt = self.pick(ALL_TYPES)
            vt = lt
            if lt == F and self.coin(25):
                vt = self.pick([I, U])
            elif lt == U and self.coin(25):
                vt = I
            value = self.sub(vt, inner, d)
            name = self.fresh("v")
            ann = f": {lt}" if vt != lt or self.coin(30) else ""
            lets.append(f"let {name}{ann} = {value};")
            inner = inner.child(vars={**inner.vars, name: lt})
        result = self.sub(force_result_type or t, inner, d)
        return "{ " + " ".join(lets + [result]) + " }", P_ATOM

    def user_call(self, t, sc, d):
        fns = [f for f in sc.fns if f.ret == t and not (sc.cells and f.has_reduction)]
        fn = self.pick(fns)
        args = []
        for _, pt in fn.params:
            at = pt
            if pt == F and self.coin(20):
                at = self.pick([I, U])
            elif pt == U and self.coin(20):
                at = I
            args.append(self.sub(at, sc, d))
        return self.call(fn.name, args)

    # float
    def f_arith(self, t, sc, d):
        op = self.pick("+-*/")
        lt, rt = self.pick([(F, F), (F, F), (F, I), (I, F), (F, U), (U, F)])
        return self.binop(op, lt, rt, sc, d)

    def f_unary(self, t, sc, d):
        return f"{self.pick('-+')}{self.sub(F, sc, d, P_UNARY)}", P_UNARY

    def f_swizzle(self, t, sc, d):
        vt = self.pick([V2, V3])
        return f"{self.sub(vt, sc, d, P_POST)}.{self.pick('xyz'[:SIZE[vt]])}", P_POST

    def f_func1(self, t, sc, d):
        name = self.pick(["sin", "cos", "tan", "asin", "acos", "atan", "exp", "log", "sqrt", "floor", "ceil",
                          "fract", "abs", "sign"])
        at = F if name in ("abs", "sign") else self.pick([F, F, I, U])
        return self.call(name, [self.sub(at, sc, d)])

    def f_func2(self, t, sc, d):
        name = self.pick(["atan2", "pow", "mod", "fmod", "min", "max", "step"])
        args = [self.sub(F, sc, d), self.sub(self.pick(NUMERIC), sc, d)]
        if self.coin(50):
            args.reverse()
        return self.call(name, args)

    def f_func3(self, t, sc, d):
        name = self.pick(["clamp", "mix", "smoothstep", "smin", "smax"])
        args = [self.sub(F, sc, d)] + [self.sub(self.pick([F, F, I]), sc, d) for _ in range(2)]
        return self.call(name, args)

    def f_geometry(self, t, sc, d):
        name = self.pick(["length", "distance", "dot"])
        if name == "length":
            return self.call(name, [self.sub(self.pick([F, I, V2, V3]), sc, d)])
        vt = self.pick([F, V2, V3])
        a = self.sub(vt, sc, d)
        b = self.sub(vt if self.coin(75) else F, sc, d)
        return self.call(name, [a, b] if self.coin(50) else [b, a])

    def f_convert(self, t, sc, d):
        return self.call("float", [self.sub(self.pick([F, I, U, B]), sc, d)])

    def f_rnd(self, t, sc, d):
        return self.call("rnd", [self.sub(self.pick([U, I]), sc, d), self.sub(self.pick([I, U]), sc, d)])

    def f_cell_rand(self, t, sc, d):
        c = self.pick(sc.cells)
        return f"{c}.rand({self.sub(self.pick([I, U]), sc, d)})", P_POST

    def f_cell_distance(self, t, sc, d):
        c = self.pick(sc.cells)
        jitter = self.pick([f"{c}.rand3({self.int_in(0, 5)})", f"{c}.rand3({self.sub(U, sc, d)})",
                            f"{c}.rand3({self.sub(I, sc, d)}) * 0.5",
                            f"float({c}.hash & 255u) / 255.0", f"rnd({c}.hash, {c}.ix)"])
        return f"length({c}.cell + {jitter} - {self.sub(V3, sc, d, P_ADD + 1)}) - {self.sub(F, sc, d, P_ADD + 1)}", P_ADD

    def reduction(self, t, sc, d):
        kind = self.pick(["min", "max", "sum"])
        hood = "cells2" if len(sc.cells) > 0 else self.pick(["cells2", "cells3"])
        center = self.sub(V3, sc, d)
        cv = self.fresh("c")
        inner = sc.child(cells=sc.cells + [cv], reductions=sc.reductions - 1)
        where = self.sub(B, inner, d) if self.coin(40) else None
        body = self.block(F, inner, d, force_result_type=self.pick([F, F, F, I]))[0]
        text = f"{kind} {cv} in {hood}({center}) " + (f"where {where} " if where is not None else "") + body
        needs_else = where is not None and kind != "sum"
        if needs_else or self.coin(10):
            text += f" else {self.sub(self.pick([F, I]), sc, d)}"
            return text, P_TOP
        return text, P_ATOM

    # int
    def i_arith(self, t, sc, d):
        op = self.pick("+-*/%")
        if op in "/%":
            return self.binop(op, I, I, sc, d, rhs=self.nonzero(I, sc, d))
        return self.binop(op, I, I, sc, d)

    def i_bitwise(self, t, sc, d):
        op = self.pick(["&", "|", "^"] + SHIFT_OPS)
        rt = self.pick([I, U]) if op in ("<<", ">>") else I
        return self.binop(op, I, rt, sc, d)

    def i_unary(self, t, sc, d):
        return f"{self.pick(['-', '~', '+'])}{self.sub(I, sc, d, P_UNARY)}", P_UNARY

    def i_func(self, t, sc, d):
        name = self.pick(["abs", "sign", "min", "max", "clamp"])
        n = {"abs": 1, "sign": 1, "min": 2, "max": 2, "clamp": 3}[name]
        return self.call(name, [self.sub(I, sc, d) for _ in range(n)])

    def i_convert(self, t, sc, d):
        return self.call("int", [self.sub(self.pick([F, I, U, B]), sc, d)])

    # uint
    def u_arith(self, t, sc, d):
        op = self.pick("+-*/%")
        lt, rt = self.pick([(U, U), (U, I), (I, U)])
        if op in "/%":
            return self.binop(op, lt, rt, sc, d, rhs=self.nonzero(rt, sc, d))
        return self.binop(op, lt, rt, sc, d)

    def u_bitwise(self, t, sc, d):
        op = self.pick(["&", "|", "^"] + SHIFT_OPS)
        if op in ("<<", ">>"):
            return self.binop(op, U, self.pick([I, U]), sc, d)
        lt, rt = self.pick([(U, U), (U, I), (I, U)])
        return self.binop(op, lt, rt, sc, d)

    def u_unary(self, t, sc, d):
        return f"{self.pick(['-', '~'])}{self.sub(U, sc, d, P_UNARY)}", P_UNARY

    def u_func(self, t, sc, d):
        name = self.pick(["abs", "min", "max", "clamp"])
        n = {"abs": 1, "min": 2, "max": 2, "clamp": 3}[name]
        types = [U] + [self.pick([U, I]) for _ in range(n - 1)]
        self.shuffle(types)
        return self.call(name, [self.sub(at, sc, d) for at in types])

    def u_convert(self, t, sc, d):
        return self.call("uint", [self.sub(self.pick([F, I, U, B]), sc, d)])

    def u_hash(self, t, sc, d):
        return self.call("hash3", [self.sub(self.pick([I, I, U]), sc, d) for _ in range(3)])

    # bool
    def b_compare(self, t, sc, d):
        if self.coin(20):
            return self.binop(self.pick(["==", "!="]), B, B, sc, d)
        op = self.pick(["<", "<=", ">", ">=", "==", "!="])
        return self.binop(op, self.pick(NUMERIC), self.pick(NUMERIC), sc, d)

    def b_logic(self, t, sc, d):
        return self.binop(self.pick(["&&", "||"]), B, B, sc, d)

    def b_not(self, t, sc, d):
        return f"!{self.sub(B, sc, d, P_UNARY)}", P_UNARY

    def b_convert(self, t, sc, d):
        return self.call("bool", [self.sub(self.pick([F, I, U, B]), sc, d)])

    # vec2 / vec3
    def v_arith(self, t, sc, d):
        op = self.pick("+-*/")
        s = self.pick([F, F, I, U])
        lt, rt = self.pick([(t, t), (t, s), (s, t)])
        return self.binop(op, lt, rt, sc, d)

    def v_unary(self, t, sc, d):
        return f"{self.pick('-+')}{self.sub(t, sc, d, P_UNARY)}", P_UNARY

    def v_swizzle(self, t, sc, d):
        base = self.pick([V2, V3])
        letters = "xyz"[:SIZE[base]]
        sw = "".join(self.pick(letters) for _ in range(SIZE[t]))
        return f"{self.sub(base, sc, d, P_POST)}.{sw}", P_POST

    def v_func1(self, t, sc, d):
        name = self.pick(["sin", "cos", "tan", "asin", "acos", "atan", "exp", "log", "sqrt", "floor", "ceil",
                          "fract", "abs", "sign"])
        return self.call(name, [self.sub(t, sc, d)])

    def v_func2(self, t, sc, d):
        name = self.pick(["atan2", "pow", "mod", "fmod", "min", "max", "step"])
        return self.call(name, self.gen_args(2, SIZE[t], sc, d))

    def v_func3(self, t, sc, d):
        name = self.pick(["clamp", "mix", "smoothstep", "smin", "smax"])
        return self.call(name, self.gen_args(3, SIZE[t], sc, d))

    def v_ctor(self, t, sc, d):
        n = SIZE[t]
        if self.coin(25):
            return self.call(t, [self.sub(self.pick(NUMERIC), sc, d)])
        parts, left = [], n
        while left:
            k = self.int_in(1, min(left, 2)) if n == 3 else 1
            left -= k
            parts.append(self.sub(VEC_OF[k] if k > 1 else self.pick([F, F, I, U]), sc, d))
        return self.call(t, parts)

    def v_normalize(self, t, sc, d):
        return self.call("normalize", [self.sub(t, sc, d)])

    def v3_cross(self, t, sc, d):
        return self.call("cross", [self.sub(V3, sc, d), self.sub(V3, sc, d)])

    def v3_matmul(self, t, sc, d):
        if self.coin(50):
            return self.binop("*", M3, V3, sc, d)
        return self.binop("*", V3, M3, sc, d)

    # mat3
    def m_arith(self, t, sc, d):
        s = self.pick([F, F, I, U])
        op, lt, rt = self.pick([("+", M3, M3), ("-", M3, M3), ("*", M3, M3), ("*", s, M3), ("+", s, M3),
                                ("-", s, M3), ("*", M3, s), ("/", M3, s), ("+", M3, s), ("-", M3, s)])
        return self.binop(op, lt, rt, sc, d)

    def m_unary(self, t, sc, d):
        return f"{self.pick('-+')}{self.sub(M3, sc, d, P_UNARY)}", P_UNARY

    def m_rot(self, t, sc, d):
        name = self.pick(["rotate_x", "rotate_y", "rotate_z", "rotate_axis"])
        angle = self.sub(self.pick([F, F, I]), sc, d)
        if name == "rotate_axis":
            return self.call(name, [self.sub(V3, sc, d), angle])
        return self.call(name, [angle])

    def m_ctor(self, t, sc, d):
        form = self.int_in(0, 3)
        if form == 0:
            return self.call("mat3", [self.sub(self.pick([F, I]), sc, d)])
        if form == 1:
            return self.call("mat3", [self.sub(M3, sc, d)])
        if form == 2:
            return self.call("mat3", [self.sub(V3, sc, d) for _ in range(3)])
        return self.call("mat3", [self.sub(self.pick([F, F, I]), sc, 0) for _ in range(9)])

    def m_transpose(self, t, sc, d):
        return self.call("transpose", [self.sub(M3, sc, d)])

    # --- declarations ----------------------------------------------------------------------------
    def num_text(self, lo: float, hi: float) -> tuple[str, float]:
        """A literal (possibly negated) whose value lies in [lo, hi]."""
        k = self.int_in(0, 4)
        x = lo + (hi - lo) * k / 4
        if self.coin(30) and float(round(x)) == round(x) and lo <= round(x) <= hi:
            v = int(round(x))
            return (str(v) if v >= 0 else f"-{-v}"), float(v)
        text = f"{abs(x):.3f}"
        value = float(text) * (1 if x >= 0 else -1)
        if not lo <= value <= hi:
            text, value = f"{abs(lo):.17g}", lo
        return (text if value >= 0 else f"-{text}"), value

    def param_decl(self) -> tuple[str, ParamSpec]:
        t = self.pick(PARAM_TYPES)
        name = self.global_name("P")
        n = {F: 1, V2: 2, V3: 3, M3: 9}[t]
        lo = self.pick([-10.0, -1.0, 0.0, 0.5])
        hi = lo + self.pick([0.0, 0.5, 1.0, 10.0, 250.0])
        ranged = self.coin(70)
        comps = [self.num_text(lo, hi) for _ in range(n)]
        values = tuple(v for _, v in comps)
        texts = [s for s, _ in comps]
        if t == F:
            if self.coin(15) and ranged:
                default_text, values, lo, hi = "PI / 4.0", (math.pi / 4.0,), 0.0, math.pi
                rng = " in [0.0, PI]"
                return f"param {name}: float = {default_text}{rng};", ParamSpec(name, t, values, (lo,), (hi,))
            default_text = texts[0]
        elif t == M3:
            form = self.int_in(0, 2)
            if form == 0:
                default_text = f"mat3({', '.join(texts)})"
            elif form == 1:
                default_text = "mat3(" + ", ".join(f"vec3({', '.join(texts[3 * r:3 * r + 3])})" for r in range(3)) + ")"
            else:
                s, v = texts[0], values[0]
                default_text = f"mat3({s})"
                values = (v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v)
                lo, hi = min(lo, 0.0), max(hi, 0.0)
        else:
            if self.coin(20):
                default_text, values = f"{t}({texts[0]})", (values[0],) * n
            else:
                default_text = f"{t}({', '.join(texts)})"
        lo_t, hi_t = f"{lo!r}" if lo >= 0 else f"-{-lo!r}", f"{hi!r}" if hi >= 0 else f"-{-hi!r}"
        if not ranged:
            return f"param {name}: {t} = {default_text};", ParamSpec(name, t, values, None, None)
        if t in (V2, V3) and self.coin(40):
            # a per-component range: one bound per component
            los = tuple(min(v, lo) - self.int_in(0, 2) for v in values)
            his = tuple(max(v, hi) + self.int_in(0, 2) for v in values)
            rng = (f" in [{t}({', '.join(_lit(x) for x in los)}), {t}({', '.join(_lit(x) for x in his)})]")
            return f"param {name}: {t} = {default_text}{rng};", ParamSpec(name, t, values, los, his)
        return (f"param {name}: {t} = {default_text} in [{lo_t}, {hi_t}];",
                ParamSpec(name, t, values, (lo,) * n, (hi,) * n))

    def const_decl(self, consts: dict[str, str]) -> tuple[str, str, str]:
        name = self.global_name("K")
        t = self.pick(ALL_TYPES)
        vt = t
        if t == F and self.coin(30):
            vt = I
        elif t == U and self.coin(30):
            vt = I
        self.budget = 12
        value = self.sub(vt, Scope(vars=dict(consts), const_only=True), self.int_in(0, 2))
        ann = f": {t}" if vt != t or self.coin(40) else ""
        return name, t, f"const {name}{ann} = {value};"

    def fn_decl(self, globals_: dict[str, str], fns: list[Fn]) -> tuple[Fn, str]:
        name = self.fresh("f")
        params = []
        used = set()
        for _ in range(self.int_in(0, 3)):
            pn = self.pick(TRICKY_NAMES) if self.coin(10) else self.fresh("a")
            if pn in used:
                continue
            used.add(pn)
            params.append((pn, self.pick(ALL_TYPES)))
        ret = self.pick([F, F, F, I, U, B, V2, V3, V3, M3])
        body_t = ret
        annotated = self.coin(60)
        if annotated and ret == F and self.coin(20):
            body_t = I
        if body_t != ret:
            annotated = True
        vec3_args = [pn for pn, pt in params if pt == V3]
        sc = Scope(vars={**globals_, **dict(params)}, fns=fns, reductions=1 if self.coin(40) else 0,
                   point=vec3_args[0] if vec3_args else None)
        self.budget = 30
        fn = Fn(name, params, ret)
        body = self.body(body_t, sc, self.int_in(1, 3))
        # calls to it are not made inside reduction bodies (that would nest reductions without bound)
        fn.has_reduction = " in cells" in body or any(f.has_reduction and f"{f.name}(" in body for f in fns)
        head = f"fn {name}({', '.join(f'{pn}: {pt}' for pn, pt in params)})" + (f" -> {ret}" if annotated else "")
        return fn, f"{head} {body}"

    def body(self, t: str, sc: Scope, depth: int) -> str:
        if self.coin(50):
            return self.block(t, sc, depth)[0]
        return f"= {self.sub(t, sc, depth)};"

    def program(self) -> GenProgram:
        lines = []
        fns: list[Fn] = []
        for module in ("shapes", "tpms"):
            if self.coin(25):
                lines.append(f"import {module};")
                fns += [Fn(n, [(f"s{k}", a) for k, a in enumerate(args)], r) for n, (args, r) in STDLIB[module].items()]
        params = []
        globals_: dict[str, str] = {}
        for _ in range(self.int_in(0, 3)):
            text, spec = self.param_decl()
            lines.append(text)
            params.append(spec)
            globals_[spec.name] = spec.type
        consts: dict[str, str] = {}
        for _ in range(self.int_in(0, 2)):
            name, t, text = self.const_decl(consts)
            lines.append(text)
            consts[name] = t
        globals_.update(consts)
        for _ in range(self.int_in(0, 3)):
            fn, text = self.fn_decl(globals_, list(fns))
            lines.append(text)
            fns.append(fn)
        entries = []
        for _ in range(self.int_in(1, 3)):
            name = self.global_name("e")
            point = self.pick(["p", "p", "q", "x", "pos"])
            sc = Scope(vars={**globals_, point: V3}, fns=fns, reductions=2 if self.coin(50) else 0, point=point)
            self.budget = 45
            t = F if self.coin(85) else self.pick([I, U])
            ann = ": vec3" if self.coin(30) else ""
            lines.append(f"sdf {name}({point}{ann}) {self.body(t, sc, self.int_in(1, 4))}")
            entries.append(name)
        sep = self.pick(["\n", "\n\n", " ", "\n// a comment\n", "\n/* block\n comment */\n", "\t\n"])
        return GenProgram(sep.join(lines) + "\n", params, entries)


def _lit(x: float) -> str:
    return f"{x!r}" if x >= 0 else f"-{-x!r}"


@st.composite
def programs(draw) -> GenProgram:
    return Gen(draw).program()


def seeded_programs(n: int, seed: int) -> list[GenProgram]:
    """n programs from a seeded random.Random: the same ones in every run, whatever ran or was imported before.
    (A hypothesis sample is not: derandomize fixes its seed, but hypothesis also mixes in constants that it scrapes
    from every local module in sys.modules, so which test files were collected changes what it draws.)"""
    rng = random.Random(seed)
    return [Gen(rng=rng).program() for _ in range(n)]


finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)
special = st.sampled_from([0.0, -0.0, 0.5, -0.5, 1e-30, 1e30, -1e30, float("nan"), float("inf"), -float("inf")])


@st.composite
def point_arrays(draw):
    n = draw(st.integers(1, 5))
    coords = draw(st.lists(st.one_of(finite, finite, finite, special), min_size=3 * n, max_size=3 * n))
    return np.array(coords, dtype=np.float64).reshape(n, 3)


def param_overrides(draw, params: list[ParamSpec]) -> dict:
    out = {}
    for spec in params:
        if not draw(st.booleans()):
            continue
        vals = []
        for k in range(len(spec.default)):
            if spec.lo is None:
                vals.append(draw(st.floats(-100, 100, allow_nan=False)))
            else:
                vals.append(draw(st.floats(spec.lo[k], spec.hi[k], allow_nan=False)))
        out[spec.name] = vals
    return out


def _check_params(prog: Program, gp: GenProgram) -> None:
    assert [p.name for p in prog.params] == [s.name for s in gp.params]
    for info, spec in zip(prog.params, gp.params):
        assert str(info.type) == spec.type
        assert info.default == pytest.approx(spec.default, rel=1e-15, abs=0)
        if spec.lo is None:
            assert info.lo is None and info.hi is None
        else:
            assert info.lo == pytest.approx(spec.lo) and info.hi == pytest.approx(spec.hi)


@fuzz_settings(300, shrink=False)
@given(gp=programs(), data=st.data())
def test_generated_programs_load_and_evaluate(gp, data):
    note(gp.text)
    try:
        prog = sdflang.loads(gp.text, path="<generated>")
    except sdflang.SdfError as exc:  # the generator makes only valid programs: this is a compiler bug
        pytest.fail(f"a valid generated program was rejected:\n{exc}\n--- program ---\n{gp.text}")
    assert [e.name for e in prog.entries] == gp.entries
    _check_params(prog, gp)
    pts = data.draw(point_arrays(), label="points")
    overrides = param_overrides(data.draw, gp.params)
    note(f"params={overrides}")
    for double, dtype in ((False, np.float32), (True, np.float64)):
        for pts_in in (pts, pts.astype(np.float32)):
            for entry in gp.entries:
                with warnings.catch_warnings():
                    warnings.simplefilter("error")  # the evaluator computes under errstate: no RuntimeWarnings
                    out = prog.evaluate(pts_in, entry=entry, params=overrides, double=double)
                assert isinstance(out, np.ndarray)
                assert out.shape == (len(pts),)
                assert out.dtype == dtype  # any float value is fine: nan, and inf (exp(100) in float32)
    # params given their defaults explicitly change nothing, bit for bit
    defaults = {s.name: list(s.default) for s in gp.params}
    for entry in gp.entries:
        a = prog.evaluate(pts, entry=entry, double=True)
        b = prog.evaluate(pts, entry=entry, params=defaults, double=True)
        np.testing.assert_array_equal(a, b)


def test_the_generator_makes_valid_programs_of_every_kind():
    """A fixed sample of generated programs: all load, and the features we aim at do occur.

    The features are looked for in a seeded sample (seeded_programs), which is the same in every run; a sample
    drawn by hypothesis is loaded too, but what it holds depends on what else pytest imported (see seeded_programs)."""
    drawn = []

    @fuzz_settings(200, shrink=False)
    @given(gp=programs())
    def collect(gp):
        drawn.append(gp.text)

    collect()
    assert len(drawn) >= 0.75 * examples(200)
    texts = [gp.text for gp in seeded_programs(200, seed=1)]
    failures = []
    for text in drawn + texts:
        try:
            sdflang.loads(text, path="<generated>")
        except sdflang.SdfError as exc:
            failures.append((text, str(exc)))
    assert not failures, f"{len(failures)} generated programs rejected; first:\n{failures[0][1]}\n{failures[0][0]}"
    joined = "\n".join(texts)
    for feature in ("param ", ": mat3 = mat3(", ": vec3 = vec3(", "const ", "fn ", " in cells2(", " in cells3(",
                    " where ", " else ", "let ", " ? ", ".rand3(", ".hash", "hash3(", "rnd(", "rotate_", " << ",
                    "transpose(", "cross(", "u ", "import "):
        assert feature in joined, f"the generator never produced {feature!r}"


# Each operator form the generator emits, alone, with the value the language defines (at p = (0.5, -1, 0)).
FORMS = [
    ("float(6 << 2)", 24.0), ("float(-16 >> 2)", -4.0), ("float(0xFFFFFFF0u >> 28)", 15.0), ("float(1 << 33)", 2.0),
    ("float(1u << 31)", 2.0**31), ("float(7 & 3 | 8 ^ 1)", 11.0), ("float(~0)", -1.0), ("float(-7 / 2)", -3.0),
    ("float(-7 % 3)", -1.0), ("float(7u % 4)", 3.0), ("1 < 2 == 3 > 2 ? 1.0 : 0.0", 1.0), ("p.x - -p.y", -0.5),
    ("(p.x > 0.0 && !(p.y > 0.0) || false) ? 1 : 2u", 1.0), ("vec2(p.x, 2).yx.y", 0.5), ("(mat3(2.0) * p).x", 1.0),
    ("(p * rotate_z(0.0)).x", 0.5), ("(mat3(1,2,3, 4,5,6, 7,8,9) * vec3(1, 0, 0)).y", 4.0), ("{ let a: float = 1; a / 2 }", 0.5),
    ("sum c in cells2(p) { 1 }", 8.0), ("min c in cells3(p) where c.ix > 100 { 1.0 } else 0.5", 0.5),
]


@pytest.mark.parametrize("expr, want", FORMS, ids=[f[0] for f in FORMS])
def test_each_operator_form_compiles_alone(expr, want):
    prog = sdflang.loads(f"sdf s(p) = {expr};")
    assert prog.evaluate(np.array([[0.5, -1.0, 0.0]]), double=True)[0] == want


# ==================================================================================================
# b. Random and mutated text and bytes: SdfError with well-formed diagnostics, or success
# ==================================================================================================
TOKEN_RE = re.compile(r'\s+|//[^\n]*|/\*.*?\*/|"[^"\n]*"|[0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?[uU]?|\w+|'
                      r"&&|\|\||==|!=|<=|>=|<<|>>|->|.", re.S)
VOCAB = (
    "import param const fn sdf let in where else true false min max sum cells2 cells3 cells4 c p x y "
    "float int uint bool vec2 vec3 mat3 cell sin length normalize mat3 rotate_y smin hash3 rnd rand rand3 ix hash "
    "PI TAU shapes tpms sd_sphere gyroid"
).split() + [
    "(", ")", "{", "}", "[", "]", ",", ";", ":", ".", "=", "?", "->", "+", "-", "*", "/", "%", "!", "~", "&", "|",
    "^", "<", ">", "<=", ">=", "==", "!=", "&&", "||", "<<", ">>", "0", "1", "1.0", ".5", "1e-3", "1u", "0x1F",
    "0xFFFFFFFFu", "4294967296u", "2147483648", "99999999999999999999", "1e999", "0x", "1e", '"', '"shapes"',
    '"nope.sdf"', '""', '"."', "/*", "*/", "//", "\n", "\t", "\r", "é", "\ufeff", "\u2028", "\x00", "$", "@", "#",
    "`", "\\", "'",
]
WEIRD_CHARS = "(){}[];:,.=?!~+-*/%<>&|^\"'\n\t\r\x00\x0b é\u2028\ufeff#$@\\0123456789eExXuU_aZ"


def _tokens(text: str) -> list[str]:
    return TOKEN_RE.findall(text)


@st.composite
def mutations(draw, base: str) -> str:
    text = base
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["del_char", "ins_char", "swap_char", "del_span", "dup_span", "del_tok", "ins_tok",
                                     "swap_tok", "repl_tok", "dup_tok", "truncate", "name_tok", "name_tok"]))
        if kind.endswith("_tok"):
            toks = _tokens(text) or [""]
            i = draw(st.integers(0, len(toks) - 1))
            if kind == "name_tok":  # a name of the program itself in a new place: self references, wrong kinds
                names = sorted({t for t in toks if re.fullmatch(r"[A-Za-z_]\w*", t)}) or ["p"]
                word = [j for j, t in enumerate(toks) if re.fullmatch(r"[A-Za-z_0-9.]+", t)] or [i]
                toks[draw(st.sampled_from(word))] = draw(st.sampled_from(names))
            elif kind == "del_tok":
                del toks[i]
            elif kind == "ins_tok":
                toks.insert(i, draw(st.sampled_from(VOCAB)) + draw(st.sampled_from(["", " "])))
            elif kind == "swap_tok":
                j = draw(st.integers(0, len(toks) - 1))
                toks[i], toks[j] = toks[j], toks[i]
            elif kind == "repl_tok":
                toks[i] = draw(st.sampled_from(VOCAB))
            else:
                toks.insert(i, toks[i])
            text = "".join(toks)
            continue
        n = len(text)
        i = draw(st.integers(0, max(n - 1, 0)))
        if kind == "del_char":
            text = text[:i] + text[i + 1:]
        elif kind == "ins_char":
            text = text[:i] + draw(st.sampled_from(WEIRD_CHARS)) + text[i:]
        elif kind == "swap_char" and n > 1:
            j = draw(st.integers(0, n - 1))
            chars = list(text)
            chars[i], chars[j] = chars[j], chars[i]
            text = "".join(chars)
        elif kind == "del_span":
            text = text[:i] + text[i + draw(st.integers(1, 40)):]
        elif kind == "dup_span":
            j = min(n, i + draw(st.integers(1, 40)))
            text = text[:j] + text[i:j] + text[j:]
        elif kind == "truncate":
            text = text[:i]
    return text


mutated_examples = st.sampled_from(EXAMPLE_TEXTS).flatmap(mutations)
mutated_generated = programs().map(lambda gp: gp.text).flatmap(mutations)
token_soup = st.lists(st.sampled_from(VOCAB), max_size=40).map(" ".join)
random_text = st.text(max_size=200)
grammar_text = st.text(alphabet=WEIRD_CHARS, max_size=200)
any_text = st.one_of(mutated_examples, mutated_examples, mutated_generated, token_soup, random_text, grammar_text)

HEAD_RE = re.compile(r"^(?P<file>.+):(?P<line>\d+):(?P<col>\d+): error: \S")
# Internals that must never leak into a message: lark terminal and rule names, Python and numpy reprs.
LEAKS = re.compile(r"__ANON|\$END|Token\(|Tree\(|<class |np\.(float|int)\d+\(|Traceback|\bNone\b|\bRULE\b|[A-Z]+_OP\b")


def check_error(exc: sdflang.SdfError) -> None:
    """Every diagnostic of a front-end error is well formed: a located or an unlocated error line."""
    assert isinstance(exc.diagnostics, list) and exc.diagnostics
    assert any(d.severity == "error" for d in exc.diagnostics), exc.diagnostics
    str(exc)
    for d in exc.diagnostics:
        json.dumps(d.to_json())
        assert d.message and "\n" not in d.message, repr(d.message)
        assert not LEAKS.search(re.sub(r"'[^']*'", "''", d.message)), d.message  # quoted user text may say anything
        if d.severity != "error":
            continue
        rendered = d.render()
        head = rendered.split("\n")[0]
        if d.span is None:
            assert head == f"sdfc: error: {d.message}", rendered
            continue
        line, col = d.span.source.line_col(d.span.start)
        assert head == f"{d.span.source.path}:{line}:{col}: error: {d.message}", rendered
        m = HEAD_RE.match(head)
        assert m is not None, head
        n_lines = d.span.source.text.count("\n") + 1
        assert 1 <= line <= n_lines and col >= 1, (line, col, n_lines)
        assert 0 <= d.span.start <= d.span.end <= len(d.span.source.text) + 1, (d.span.start, d.span.end)
        lines = rendered.split("\n")
        assert len(lines) >= 3 and set(lines[2].strip()) == {"^"}, rendered


def front_end(load) -> Program | None:
    try:
        prog = load()
    except sdflang.SdfError as exc:
        check_error(exc)
        return None
    assert isinstance(prog, Program) and prog.entries
    pts = np.array([[0.1, -0.2, 0.3], [1.5, 2.5, -3.5]])
    for e in prog.entries:
        for double in (False, True):
            out = prog.evaluate(pts, entry=e.name, double=double)
            assert out.shape == (2,) and out.dtype == (np.float64 if double else np.float32)
    return prog


@fuzz_settings(800)
@given(text=any_text)
@example(text="")
@example(text="sdf s(p) = length(p) - 1.0;")
@example(text="sdf s(p) = 1 / 0;")
@example(text='import "";\nsdf s(p) = 1.0;')
@example(text="import nope.sdf;\nsdf s(p) = 1.0;")
@example(text="sdf s(p) = 1.0 /* never closed")
@example(text='import "unterminated\nsdf s(p) = 1.0;')
@example(text="sdf s(p) = 99999999999999999999;")
@example(text="sdf s(p) = 1e999;")
@example(text="\ufeffsdf s(p) = 1.0;")
@example(text="sdf s(p) = 1.0;\x00")
@example(text="sdf s(p) = \u00e9;")
def test_front_end_on_random_text(text):
    note(repr(text))
    front_end(lambda: sdflang.loads(text, path="<fuzz>"))


@pytest.mark.parametrize("ch", ["\\", "'", "@", "$", "#", "`", "\u00e9", "\x07", "\u2028", "\ufeff", "\x7f"],
                         ids=lambda c: f"U+{ord(c):04X}")
def test_unexpected_character_is_named_as_typed(ch):
    """`unexpected character 'X'` names the character at the caret as it is (U+XXXX when unprintable)."""
    with pytest.raises(sdflang.SdfError) as info:
        sdflang.loads(f"sdf s(p) = {ch} 1.0;", path="<chars>")
    check_error(info.value)
    (d,) = info.value.diagnostics
    assert (d.span.start, d.span.end) == (11, 12)
    shown = ch if ch.isprintable() else f"U+{ord(ch):04X}"
    assert d.message == f"unexpected character '{shown}'", d.message


def _inject(data: bytes, junk: bytes, at: int) -> bytes:
    at = at % (len(data) + 1)
    return data[:at] + junk + data[at:]


example_bytes = st.sampled_from([t.encode("utf-8") for t in EXAMPLE_TEXTS])
junk_bytes = st.sampled_from([b"\x00", b"\xff", b"\xfe", b"\xc3", b"\xc3(", b"\xed\xa0\x80", b"\xf4\x90\x80\x80",
                              b"\xef\xbb\xbf", b"\x80", b"\xe2\x82", b"\r\n", b"\x1b[31m"])
any_bytes = st.one_of(
    st.binary(max_size=300),
    st.builds(_inject, example_bytes, junk_bytes, st.integers(0, 10**6)),
    st.builds(_inject, example_bytes, st.binary(min_size=1, max_size=8), st.integers(0, 10**6)),
    any_text.map(lambda t: t.encode("utf-8")),
)


@fuzz_settings(500)
@given(data=any_bytes)
@example(data=b"")
@example(data=b"\x00")
@example(data=b"\xef\xbb\xbf")
@example(data=b"\xef\xbb\xbfsdf s(p) = 1.0;")
@example(data=b"sdf s(p) = 1.0;\xff")
@example(data=b"sdf s(p) = \xc3;")
@example(data=b"\xff\xfes\x00d\x00f\x00")  # UTF-16
def test_front_end_on_random_bytes(data):
    note(repr(data))

    def load():
        return load_source(decode_source("<bytes>", data))

    front_end(load)


@fuzz_settings(25)
@given(n=st.integers(1, 1500), op=st.sampled_from(["+", "-", "*", "min", "neg", "not", "paren", "ternary"]))
@example(n=1000, op="+")
@example(n=1000, op="neg")
@example(n=1000, op="min")
def test_long_and_deep_expressions_compile(n, op):
    """Machine-written programs have long operator chains; they compile like short ones."""
    if op in "+-*":
        body, want = f" {op} ".join(["p.x"] * n), {"+": n * 0.5, "-": 0.5 - (n - 1) * 0.5, "*": 0.5**n}[op]
    elif op == "min":
        body, want = "p.x", 0.5
        for k in range(n):
            body = f"min({body}, {k + 1}.0)"
    elif op == "neg":
        body, want = "-" * n + "p.x", 0.5 * (-1) ** n
    elif op == "not":
        body, want = "(" + "!" * n + "(p.x > 0.0)) ? 1.0 : 2.0", 1.0 if n % 2 == 0 else 2.0
    elif op == "paren":
        body, want = "(" * n + "p.x" + ")" * n, 0.5
    else:
        body, want = "p.x", 0.5
        for k in range(n):
            body = f"(p.y > {k}.0 ? 0.0 : {body})"
    text = f"sdf s(p) = {body};"
    try:
        prog = sdflang.loads(text)
    except RecursionError:
        pytest.fail(f"RecursionError on a {n}-long '{op}' expression (expected it to compile)")
    out = prog.evaluate(np.array([[0.5, -1.0, 0.0]]), double=True)
    assert out[0] == pytest.approx(want, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("depth", [20_000])
@pytest.mark.parametrize("shape", ["neg", "paren", "block", "chain"])
def test_absurdly_deep_expressions_fail_cleanly(depth, shape):
    """Beyond any sensible size, the front end may refuse, but with a diagnostic, not a crash."""
    body = {"neg": "-" * depth + "1.0", "paren": "(" * depth + "1.0" + ")" * depth,
            "block": "{" * depth + "1.0" + "}" * depth, "chain": " + ".join(["1.0"] * depth)}[shape]
    text = f"sdf s(p) = {body};"
    try:
        front_end(lambda: sdflang.loads(text, path="<deep>"))
    except RecursionError:
        pytest.fail(f"RecursionError on a {depth}-deep '{shape}' expression (expected a program or an SdfError)")


# Bugs the fuzzers found, kept as plain tests so that each has a precise, named failure.
PARAM_SELF_REFERENCES = {
    "range_refers_to_itself": "param a: float = 1.0 in [a, 2.0];\nsdf s(p) = p.x * a;\n",
    "default_refers_to_itself": "param a: float = a;\nsdf s(p) = p.x * a;\n",
    "range_refers_to_a_later_param": "param a: float = 1.0 in [0.0, b];\nparam b: float = 1.0;\nsdf s(p) = p.x * a * b;\n",
    "default_refers_to_a_later_param": "param a: float = b;\nparam b: float = 1.0;\nsdf s(p) = p.x * a;\n",
    "default_refers_to_an_earlier_param": "param b: float = 1.0;\nparam a: float = b;\nsdf s(p) = p.x * a * b;\n",
}


@pytest.mark.parametrize("text", PARAM_SELF_REFERENCES.values(), ids=PARAM_SELF_REFERENCES.keys())
def test_param_defaults_and_ranges_that_use_params_are_errors(text, tmp_path, capsys):
    """Defaults and ranges are constant expressions; naming a param there is a located error, not a KeyError."""
    with pytest.raises(sdflang.SdfError) as info:
        sdflang.loads(text, path="<params>")
    check_error(info.value)
    assert any("constant expression" in d.message for d in info.value.diagnostics), info.value
    src = tmp_path / "params.sdf"
    src.write_text(text)
    capsys.readouterr()
    rc = sdfc_main(["check", str(src)])
    out, err = capsys.readouterr()
    assert rc == 1 and err.startswith(f"{src}:") and ": error: " in err and "Traceback" not in err


@pytest.mark.parametrize("text", [
    "sdf s(p) = sum c in cells2(p) { float(c.ix.rand(0)) };",
    "sdf s(p) = float((1).x);",
])
def test_messages_say_an_int(text):
    with pytest.raises(sdflang.SdfError) as info:
        sdflang.loads(text)
    (d,) = info.value.diagnostics
    assert d.message.startswith("an int has no"), d.message


# ==================================================================================================
# c. `sdfc check` and `sdfc eval` in-process on random files
# ==================================================================================================
cli_bytes = st.one_of(any_bytes, example_bytes, programs().map(lambda gp: gp.text.encode("utf-8")))


@fuzz_settings(250)
@given(data=cli_bytes)
@example(data=b"")
@example(data=b"\x00\x01\x02")
def test_sdfc_check_on_random_files(data, tmp_path, capsys):
    note(repr(data))
    src = tmp_path / "input.sdf"
    src.write_bytes(data)
    capsys.readouterr()
    rc = sdfc_main(["check", str(src)])
    out, err = capsys.readouterr()
    assert rc in (0, 1)
    assert "Traceback" not in out + err
    if rc == 0:
        assert out.startswith(f"{src}: ok: ")
    else:
        assert err, "exit 1 without a diagnostic"
        first = err.split("\n")[0]
        assert first.startswith(f"{src}:") and ": error: " in first or first.startswith("sdfc: error: "), err

    rc_json = sdfc_main(["check", str(src), "--json"])
    out, err = capsys.readouterr()
    assert rc_json == rc
    assert "Traceback" not in out + err
    report = json.loads(out)
    assert set(report) == {"file", "entries", "diagnostics"}
    assert any(d["severity"] == "error" for d in report["diagnostics"]) == (rc == 1)


@fuzz_settings(100)
@given(data=cli_bytes)
def test_sdfc_eval_on_random_files(data, tmp_path, capsys):
    note(repr(data))
    src = tmp_path / "input.sdf"
    src.write_bytes(data)
    pts = tmp_path / "pts.npy"
    np.save(pts, np.array([[0.0, 0.1, 0.2], [1.0, -2.0, 3.0]], dtype=np.float32))
    out_path = tmp_path / "out.npy"
    if out_path.exists():
        out_path.unlink()
    capsys.readouterr()
    rc = sdfc_main(["eval", str(src), "--points", str(pts), "-o", str(out_path)])
    out, err = capsys.readouterr()
    assert rc in (0, 1)
    assert "Traceback" not in out + err
    assert out_path.exists() == (rc == 0)
    if rc == 0:
        values = np.load(out_path)
        assert values.shape == (2,) and values.dtype == np.float32
    else:
        assert "error: " in err
