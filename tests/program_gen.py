"""The typed generator of random valid programs, and the hypothesis strategies around it.

Gen draws well-typed programs (params, consts, functions calling each other, entries whose bodies are
random expression trees of every type, cell reductions, stdlib imports) from hypothesis or from a seeded
random.Random. `programs()` is the hypothesis strategy, `seeded_programs` a fixed sample, `param_overrides`
draws values for a program's params, `point_arrays` draws query points, and `fuzz_settings` gives bounded,
derandomized settings. Used by the fuzz tests (test_fuzz.py) and by the others that import it
(test_differential.py, test_bounds.py, test_lipschitz.py).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from sizes import examples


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
# A typed generator of valid programs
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
