"""The Lipschitz bound as generated code: ``P_lipschitz(params)`` and ``P_normalized``.

Two forms (the choice and the numbers come from :mod:`sdflang.bounds`):

- **interval code** for entries built from + - * / neg, sin, cos, min, max, abs, length (the
  trig families): the forward-mode interval gradient of :mod:`sdflang.lipschitz`, with each
  angle of a sin/cos boxed over a grid of [0, 2 pi)^m, run at the param values the caller passes.
  Params are points here, so correlations such as ``eta * (1 / eta)`` cancel exactly;
- a **k-d tree** of bounds over boxes of the declared param ranges for every other entry.

Both start with the bound at the default params (the compile-time analysis, tightest) and return
+infinity where no bound is known.
"""

from __future__ import annotations

import math
import re

from sdflang.bounds import BoundFunction, Boxed, Combine, Leaf, RuntimePlan, Split
from sdflang.ir import Op, Ty
from sdflang.lipschitz import angle_box, multiple_of

# Relative inflation of the runtime result for the rounding of the interval code itself.
RUNTIME_INFLATE = {False: 1e-4, True: 1e-9}
_NAME = re.compile(r"(?<![\w.>])(?:b|best)\d+\b")  # not params->b0 or params.b0


class BoundEmitter:
    def __init__(self, em, fn: BoundFunction):
        self.em = em
        self.fn = fn
        self.lines: list = []  # str, or (pad, name, definition, expression) of a value
        self.n = 0

    # --- spelling --------------------------------------------------------------------------------
    def lit(self, x: float) -> str:
        from .emitter import float_literal

        return float_literal(x, self.em.d, self.em.opts.double)

    def lit_up(self, x: float) -> str:
        """A literal of the target's precision that is not below x (bounds must not round down)."""
        import numpy as np

        if self.em.opts.double or not np.isfinite(x):
            return self.lit(x)
        y = np.float32(x)
        if float(y) < x:
            y = np.nextafter(y, np.float32(np.inf))
        return self.lit(float(y))

    def helper(self, name: str) -> str:
        c_float = self.em.opts.target == "c" and not self.em.opts.double
        return f"sdf_{name}{'f' if c_float else ''}"

    def f(self, op: Op, *args: str) -> str:
        return self.em._apply(op, Ty.F, list(args))

    def mn(self, *xs: str) -> str:
        out = xs[0]
        for x in xs[1:]:
            out = self.f(Op.MIN, out, x)
        return out

    def mx(self, *xs: str) -> str:
        out = xs[0]
        for x in xs[1:]:
            out = self.f(Op.MAX, out, x)
        return out

    def var(self, text: str) -> str:  # noqa: D102
        name = f"b{self.n}"
        self.n += 1
        const = "" if self.em.glsl else "const "
        self.lines.append((self._q, name, f"{const}{self.em.real} {name} = {text};", text))
        return name

    def live_lines(self) -> list[str]:
        """The lines, without the definitions nothing uses (warning-free C, smaller output)."""
        live: set[str] = set()
        for line in self.lines:
            if isinstance(line, str):
                live.update(_NAME.findall(line))
        for line in reversed(self.lines):
            if not isinstance(line, str) and line[1] in live:
                live.update(_NAME.findall(line[3]))
        return [line if isinstance(line, str) else line[0] + line[2] for line in self.lines
                if isinstance(line, str) or line[1] in live]

    # --- the function body -----------------------------------------------------------------------
    def body(self) -> list[str]:
        fn, em = self.fn, self.em
        pad = "    "
        checks = [f"{em.param_access(n, k)} == {self.lit(d)}" for n, k, d in fn.defaults]
        inf = self.lit(math.inf)
        at_def = self.lit_up(fn.at_defaults)
        if checks:
            self.lines.append(f"{pad}if ({' && '.join(checks)}) {{")
            self.lines.append(f"{pad}    return {at_def};  {em._comment('the bound at the default params')}")
            self.lines.append(f"{pad}}}")
        else:
            self.lines.append(f"{pad}return {at_def};")
            return self.live_lines()
        results = []
        if fn.table is not None:
            self.table(pad, inf)
            results.append("tb")
        if fn.plan is not None:
            self.interval_code(fn.plan, pad, inf)
            results.append("best")
        self.lines.append(f"{pad}const {em.real} bound = {self.mn(*results)};" if not em.glsl
                          else f"{pad}float bound = {self.mn(*results)};")
        self.lines.append(f"{pad}return bound >= {self.lit(0.0)} ? bound : {inf};  {em._comment('NaN params: no bound')}")
        return self.live_lines()

    def table(self, pad: str, inf: str) -> None:
        fn, em = self.fn, self.em
        t = fn.table
        self.lines.append(f"{pad}{em.real} tb = {inf};  {em._comment('no bound known outside the declared ranges')}")
        conds = [f"{em.param_access(n, k)} == {self.lit(d)}" for n, k, d in t.fixed]
        for (n, k), (lo, hi) in zip(t.dims, t.domain):
            a = em.param_access(n, k)
            conds.append(f"{a} >= {self.lit(lo)} && {a} <= {self.lit(hi)}")
        if conds:
            self.lines.append(f"{pad}if ({' && '.join(conds)}) {{")

        def walk(node, depth: int) -> None:
            p = pad * depth
            if isinstance(node, Leaf):
                self.lines.append(f"{p}tb = {self.lit_up(node.bound)};")
                return
            assert isinstance(node, Split)
            n, k = t.dims[node.dim]
            self.lines.append(f"{p}if ({em.param_access(n, k)} <= {self.lit(node.at)}) {{")
            walk(node.left, depth + 1)
            self.lines.append(f"{p}}} else {{")
            walk(node.right, depth + 1)
            self.lines.append(f"{p}}}")

        walk(t.tree, 2 if conds else 1)
        if conds:
            self.lines.append(f"{pad}}}")

    def interval_code(self, plan: RuntimePlan, pad: str, inf: str) -> None:
        """``best`` = the plan's bound: each boxed part in its own loop nest, then combined."""
        self._q = pad
        self._rng: dict[int, tuple[str, str]] = {}  # values computed outside every loop
        self._grad: dict[int, list] = {}
        result = self.plan_value(plan, pad, inf)
        infl = self.lit(1.0 + RUNTIME_INFLATE[self.em.opts.double])
        self.lines.append(f"{pad}{self.em.real} best = {result} * {infl};")

    def plan_value(self, plan: RuntimePlan, pad: str, inf: str) -> str:
        zero = self.lit(0.0)
        if isinstance(plan, Combine):
            parts = [self.plan_value(p, pad, inf) for p in plan.parts]
            if plan.kind == "max":
                return self.var(f"({parts[0]} >= {parts[1]} || {parts[1]} != {parts[1]}) ? {parts[0]} : {parts[1]}")
            if plan.kind == "sum":
                return self.var(f"{parts[0]} + {parts[1]}")
            self.emit_nodes([i for i in self.em.g.reachable([plan.k]) if i not in self._rng], self._rng, self._grad, {}, inf)
            k = self._rng[plan.k]
            if plan.kind == "scale":
                m = self.var(self.mag(k))
                return self.var(f"{m} == {zero} ? {zero} : {parts[0]} * {m}")
            m = self.var(self.mig(k))
            return self.var(f"{m} == {zero} ? {inf} : {parts[0]} / {m}")
        return self.boxed(plan, pad, inf)

    def boxed(self, plan: Boxed, pad: str, inf: str) -> str:
        em, g = self.em, self.em.g
        zero = self.lit(0.0)
        width = 2.0 * math.pi / plan.side
        ids = g.reachable([plan.root])
        boxed = {a: (0.0, 0.0) for a in plan.angles}  # (only which angles are boxed matters here)
        varies: set[int] = set()  # nodes that depend on the angle boxes: inside the loops
        for i in ids:
            n = g.nodes[i]
            if (n.op in (Op.SIN, Op.COS) and angle_box(g, n.args[0], boxed) is not None) or any(a in varies for a in n.args):
                varies.add(i)
        var = self.var
        self._q = pad
        self.emit_nodes([i for i in ids if i not in varies and i not in self._rng], self._rng, self._grad, {}, inf)
        best = f"best{self.n}"
        self.n += 1
        self.lines.append(f"{pad}{em.real} {best} = {zero};")
        rng, grad = dict(self._rng), dict(self._grad)  # the loop's own values stay in the loop
        box_of = {}
        depth = 1
        for j, a in enumerate(plan.angles):
            p = pad * depth
            self.lines.append(f"{p}for (int i{j} = 0; i{j} < {plan.side}; ++i{j}) {{")
            depth += 1
            cast = f"{em.real}(i{j})" if em.glsl else f"({em.real})i{j}"
            cast1 = f"{em.real}(i{j} + 1)" if em.glsl else f"({em.real})(i{j} + 1)"
            self._q = pad * depth
            box_of[a] = (var(f"{cast} * {self.lit(width)}"), var(f"{cast1} * {self.lit(width)}"))
        self.emit_nodes([i for i in ids if i in varies], rng, grad, box_of, inf)
        q = self._q
        comps = [self.mag(x) for x in grad[plan.root] if x is not None]
        norm = var(self.f(Op.SQRT, " + ".join(f"({c}) * ({c})" for c in comps)) if comps else zero)
        self.lines.append(f"{q}{best} = ({norm} >= {best}) ? {norm} : (({norm} != {norm}) ? {inf} : {best});")
        for d in range(len(plan.angles), 0, -1):
            self.lines.append(f"{pad * d}}}")
        self._q = pad
        return best

    def mig(self, a: tuple[str, str]) -> str:
        zero = self.lit(0.0)
        if a[0] == a[1]:
            return self.f(Op.ABS, a[0])
        return f"(({a[0]} <= {zero} && {a[1]} >= {zero}) ? {zero} : {self.f(Op.MIN, self.f(Op.ABS, a[0]), self.f(Op.ABS, a[1]))})"

    def mag(self, a: tuple[str, str]) -> str:
        if a[0] == a[1]:
            return self.f(Op.ABS, a[0])
        return self.f(Op.MAX, self.f(Op.ABS, a[0]), self.f(Op.ABS, a[1]))

    def emit_nodes(self, ids: list[int], rng: dict, grad: dict, box_of: dict, inf: str) -> None:
        em, g = self.em, self.em.g
        zero = self.lit(0.0)
        P = self.helper("ivp")
        var = self.var

        def mul(a: tuple[str, str], b: tuple[str, str]) -> tuple[str, str]:
            if a[0] == a[1] and b[0] == b[1]:
                v = var(f"{P}({a[0]}, {b[0]})")
                return v, v
            ps = [var(f"{P}({x}, {y})") for x in dict.fromkeys(a) for y in dict.fromkeys(b)]
            return var(self.mn(*ps)), var(self.mx(*ps))

        def add(a, b):
            if a is None:
                return b
            if b is None:
                return a
            if a[0] == a[1] and b[0] == b[1]:
                v = var(f"{a[0]} + {b[0]}")
                return v, v
            return (var(f"{self.helper('ivlo')}({a[0]} + {b[0]})"), var(f"{self.helper('ivhi')}({a[1]} + {b[1]})"))

        def neg(a):
            if a is None:
                return None
            if a[0] == a[1]:
                v = var(f"-{a[0]}")
                return v, v
            return var(f"-{a[1]}"), var(f"-{a[0]}")

        mag = self.mag

        def mig(a):
            if a[0] == a[1]:
                return self.f(Op.ABS, a[0])
            return f"(({a[0]} <= {zero} && {a[1]} >= {zero}) ? {zero} : {self.f(Op.MIN, self.f(Op.ABS, a[0]), self.f(Op.ABS, a[1]))})"

        def sin_of(lo, hi):
            return (var(f"{self.helper('ivsinlo')}({lo}, {hi})"), var(f"{self.helper('ivsinhi')}({lo}, {hi})"))

        half_pi = self.lit(math.pi / 2)
        for i in ids:
            n = g.nodes[i]
            if n.op is Op.CONST:
                v = em.leaf(n)
                rng[i], grad[i] = (v, v), [None] * 3
                continue
            if n.op is Op.PARAM:
                v = em.param_access(*n.attr)
                rng[i], grad[i] = (v, v), [None] * 3
                continue
            if n.op is Op.POINT:
                one = self.lit(1.0)
                rng[i] = (f"(-{inf})", inf)
                grad[i] = [(one, one) if k == n.attr else None for k in range(3)]
                continue
            ar = [rng[a] for a in n.args]
            ag = [grad[a] for a in n.args]
            if n.op is Op.ADD:
                rng[i] = add(ar[0], ar[1])
                grad[i] = [add(x, y) for x, y in zip(ag[0], ag[1])]
            elif n.op is Op.SUB:
                rng[i] = add(ar[0], neg(ar[1]))
                grad[i] = [add(x, neg(y)) for x, y in zip(ag[0], ag[1])]
            elif n.op is Op.NEG:
                rng[i] = neg(ar[0])
                grad[i] = [neg(x) for x in ag[0]]
            elif n.op is Op.MUL:
                rng[i] = mul(ar[0], ar[1])
                grad[i] = [add(None if gb is None else mul(ar[0], gb), None if ga is None else mul(ar[1], ga))
                           for ga, gb in zip(ag[0], ag[1])]
            elif n.op is Op.DIV:
                lo, hi = ar[1]
                has0 = f"({lo} <= {zero} && {hi} >= {zero})"
                one = self.lit(1.0)
                inv = (var(f"{has0} ? (-{inf}) : {one} / {hi}"), var(f"{has0} ? {inf} : {one} / {lo}"))
                rng[i] = mul(ar[0], inv)
                coef = mul(ar[0], mul(inv, inv))
                grad[i] = [add(None if ga is None else mul(inv, ga), None if gb is None else neg(mul(coef, gb)))
                           for ga, gb in zip(ag[0], ag[1])]
            elif n.op in (Op.SIN, Op.COS):
                boxed = angle_box(g, n.args[0], box_of)
                if boxed is None:
                    lo, hi = ar[0]
                elif n.args[0] in box_of:
                    lo, hi = boxed
                else:  # an integer multiple k of a boxed angle: k times its box
                    k, base = multiple_of(g, n.args[0])
                    blo, bhi = box_of[base]
                    lo, hi = (var(f"{self.lit(float(k))} * {blo}"), var(f"{self.lit(float(k))} * {bhi}")) if k > 0 else (
                        var(f"{self.lit(float(k))} * {bhi}"), var(f"{self.lit(float(k))} * {blo}"))
                if n.op is Op.SIN:
                    rng[i] = sin_of(lo, hi)
                    d = sin_of(f"{lo} + {half_pi}", f"{hi} + {half_pi}")
                else:
                    rng[i] = sin_of(f"{lo} + {half_pi}", f"{hi} + {half_pi}")
                    d = neg(sin_of(lo, hi))
                grad[i] = [None if x is None else mul(d, x) for x in ag[0]]
            elif n.op in (Op.MIN, Op.MAX):
                f = self.mn if n.op is Op.MIN else self.mx
                rng[i] = (var(f(ar[0][0], ar[1][0])), var(f(ar[0][1], ar[1][1])))
                grad[i] = []
                for x, y in zip(ag[0], ag[1]):
                    if x is None and y is None:
                        grad[i].append(None)
                        continue
                    x = x or (zero, zero)
                    y = y or (zero, zero)
                    grad[i].append((var(self.mn(x[0], y[0])), var(self.mx(x[1], y[1]))))
            elif n.op is Op.ABS:
                lo, hi = ar[0]
                rng[i] = (var(mig(ar[0])), var(mag(ar[0])))
                grad[i] = []
                for x in ag[0]:
                    if x is None:
                        grad[i].append(None)
                        continue
                    m = var(mag(x))
                    grad[i].append((var(f"{lo} >= {zero} ? {x[0]} : ({hi} <= {zero} ? -{x[1]} : -{m})"),
                                    var(f"{lo} >= {zero} ? {x[1]} : ({hi} <= {zero} ? -{x[0]} : {m})")))
            elif n.op is Op.LENGTH:
                migs = [var(mig(r)) for r in ar]
                mags = [var(mag(r)) for r in ar]
                rng[i] = (var(self.f(Op.SQRT, " + ".join(f"{x} * {x}" for x in migs))),
                          var(self.f(Op.SQRT, " + ".join(f"{x} * {x}" for x in mags))))
                grad[i] = []
                for j in range(3):
                    parts = [mag(gr[j]) for gr in ag if gr[j] is not None]
                    if not parts:
                        grad[i].append(None)
                        continue
                    m = var(self.f(Op.SQRT, " + ".join(f"({x}) * ({x})" for x in parts)))
                    grad[i].append((var(f"-{m}"), m))
            else:
                raise AssertionError(f"interval code for {n.op}")
