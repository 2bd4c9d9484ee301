"""The Lipschitz bound as generated code: ``P_lipschitz(params)`` and ``P_normalized``.

Two forms (the choice and the numbers come from :mod:`sdflang.bounds`):

- **interval code** for entries built from + - * / neg, sin, cos, min, max, abs, length (the
  trig families): the forward-mode interval gradient of :mod:`sdflang.lipschitz`, with each
  angle of a sin/cos boxed over a grid of [0, 2 pi)^m, run at the param values the caller passes.
  Params are points here, so correlations such as ``eta * (1 / eta)`` cancel exactly;
- a **k-d tree** of bounds over boxes of the declared param ranges for every other entry (or one
  per operand of its top min/max, the larger of their bounds; or, for a composition ``c h(Y / m)``
  through a warp ``Y`` (sdflang.chain), a table of ``h``'s bound times ``|J_Y|``: the interval code
  of the warp's Jacobian at the values with a bound of its spectral norm, or the smaller of that
  and a table of ``|J_Y|``, where the warp's ops allow it, else ``|J_A| + |theta| |J_B|`` from
  tables of a warp affine in a param).

Both start with the bound at the default params (the compile-time analysis, tightest) and return
+infinity where no bound is known.
"""

from __future__ import annotations

import math
import re

from sdflang.bounds import BoundFunction, Boxed, Combine, Conditioned, Leaf, RuntimePlan, Split
from sdflang.chain import CHAIN_INFLATE, CW_STEPS, Jacobian, TableChain, spectral_rules
from sdflang.ir import Op, Ty
from sdflang.lipschitz import (
    COND_PIECES,
    COND_RATIO,
    SUM_PIECES,
    Domain,
    angle_box,
    cond_bound,
    multiple_of,
    narrow,
    part_ranges,
)

# Relative inflation of the runtime result for the rounding of the interval code itself.
RUNTIME_INFLATE = {False: 1e-4, True: 1e-9}
_NAME = re.compile(r"(?<![\w.>])(?:b|best)\d+\b")  # not params->b0 or params.b0


def _hide(text: str) -> tuple[str, list[str]]:
    """``text`` with each top-level parenthesized group replaced by a placeholder ``\0N\0``, and the
    groups' contents, converted (_glsl_expr)."""
    flat, groups, depth, start = [], [], 0, 0
    for i, c in enumerate(text):
        if c == "(":
            if depth == 0:
                start = i + 1
            depth += 1
        elif c == ")":
            depth -= 1
            if depth == 0:
                flat.append(f"\0{len(groups)}\0")
                groups.append(_glsl_expr(text[start:i]))
            continue
        if depth == 0 and c != "(":
            flat.append(c)
    assert depth == 0, f"unbalanced parentheses in {text!r}"
    return "".join(flat), groups


def _bools(fn: str, parts: list[str]) -> str:
    """``fn`` (all, any) of the bools: GLSL's bvecN go up to 4."""
    if len(parts) > 4:
        parts = parts[:3] + [_bools(fn, parts[3:])]
    return f"{fn}(bvec{len(parts)}({', '.join(parts)}))"


def _top(flat: str) -> str:
    """One operand (no top-level comma) of placeholders: ``?:`` as mix, ``&&`` / ``||`` as all / any."""
    q = flat.find("?")
    if q >= 0:
        nest = 0
        for k in range(q + 1, len(flat)):  # the ':' of this '?' (a ternary may nest in its middle)
            if flat[k] == "?":
                nest += 1
            elif flat[k] == ":":
                if nest == 0:
                    break
                nest -= 1
        else:
            raise AssertionError(f"'?' without ':' in {flat!r}")
        return f"mix({_top(flat[k + 1:])}, {_top(flat[q + 1:k])}, {_top(flat[:q])})"
    if "||" in flat:
        return _bools("any", [_top(x) for x in flat.split("||")])
    if "&&" in flat:
        return _bools("all", [_top(x) for x in flat.split("&&")])
    return flat.strip()


def _glsl_expr(text: str) -> str:
    flat, groups = _hide(text)
    out = ", ".join(_top(x) for x in flat.split(","))
    return re.sub("\0(\\d+)\0", lambda m: f"({groups[int(m.group(1))]})", out)


_STATEMENT = re.compile(r"^(\s*)(return |(?:\w+ )?\w+ = )(.*);(\s*//.*)?$")


def glsl_selects(line: str) -> str:
    """A bound's statement without short-circuit operators: ``c ? a : b`` as ``mix(b, a, c)`` (GLSL's
    select: mix with a bool picks one operand, without arithmetic), ``a && b`` as
    ``all(bvec2(a, b))`` and ``a || b`` as ``any(bvec2(a, b))``.

    SwiftShader (Chromium's WebGL without a GPU) compiles ``?:``, ``&&`` and ``||`` as branches
    (ANGLE keeps GLSL's rule that only the chosen operand is evaluated), and the branches in the
    bound's loops took it minutes to compile (spec/abi.md, "The bound in GLSL"). The same values,
    with no control flow: the bound's operands have no side effects, so evaluating all of them
    changes nothing. Other lines (``if``, ``for``, braces) are left as they are."""
    m = _STATEMENT.match(line)
    if m is None or not any(op in m.group(3) for op in ("?", "&&", "||")):
        assert m is not None or "?" not in line, f"a conditional outside a statement: {line!r}"
        return line
    return f"{m.group(1)}{m.group(2)}{_glsl_expr(m.group(3))};{m.group(4) or ''}"


class TextDomain(Domain):
    """sdflang.lipschitz.Domain's elementwise operations spelled as the target's expressions: an end
    is a name or a literal (bind makes a named value), a point's two ends are one name."""

    def __init__(self, b: BoundEmitter, inf: str, points: bool = True):
        super().__init__(points)
        self.b = b
        self.zero = b.lit(0.0)
        self.inf = inf
        self.ninf = f"(-{self.inf})"
        self.P = b.helper("ivp")
        self.lo, self.hi = b.helper("ivlo"), b.helper("ivhi")

    @staticmethod
    def point(a) -> bool:
        return a[0] == a[1]

    def bind(self, x: str) -> str:
        return self.b.var(x)

    def num(self, x: float) -> str:
        return self.b.lit(x)

    def add(self, x: str, y: str) -> str:
        return f"{x} + {y}"

    def neg(self, x: str) -> str:
        return f"-{x}"

    def sub(self, x: str, y: str) -> str:
        return f"{x} - {y}"

    def le(self, x: str, y: str) -> str:
        return f"{x} <= {y}"

    def lt(self, x: str, y: str) -> str:
        return f"{x} < {y}"

    def gt0(self, x: str) -> str:
        return f"{x} > {self.zero}"

    def eq0(self, x: str) -> str:
        return f"{x} == {self.zero}"

    @staticmethod
    def isnan(x: str) -> str:
        return f"{x} != {x}"

    @staticmethod
    def both(*cs: str) -> str:
        return f"({' && '.join(cs)})"

    @staticmethod
    def either(a: str, b: str) -> str:
        return f"({a} || {b})"

    def flag_and(self, flag: str, c: str) -> str:
        return self.b.var(f"({flag} > {self.zero} && {c}) ? {self.b.lit(1.0)} : {self.zero}")

    def mul(self, x: str, y: str) -> str:
        return f"{x} * {y}"

    def div(self, x: str, y: str) -> str:
        return f"{x} / {y}"

    def prod(self, x: str, y: str) -> str:
        return f"{self.P}({x}, {y})"

    def sqrt(self, x: str) -> str:
        return self.b.f(Op.SQRT, x)

    def abs(self, x: str) -> str:
        return self.b.f(Op.ABS, x)

    def min(self, *xs: str) -> str:
        return self.b.mn(*xs)

    def max(self, *xs: str) -> str:
        return self.b.mx(*xs)

    def lo_end(self, x: str) -> str:
        return f"{self.lo}({x})"

    def hi_end(self, x: str) -> str:
        return f"{self.hi}({x})"

    def le0(self, x: str) -> str:
        return f"{x} <= {self.zero}"

    def ge0(self, x: str) -> str:
        return f"{x} >= {self.zero}"

    def has0(self, lo: str, hi: str) -> str:
        return f"({lo} <= {self.zero} && {hi} >= {self.zero})"

    def select(self, c: str, a: str, b: str) -> str:
        return f"{c} ? {a} : {b}"

    @staticmethod
    def group(x: str) -> str:
        return f"({x})"


class _TextSinCos:
    """The sin and cos ranges of [lo, hi] as code, each made where a rule first reads it (cos as
    the sine a quarter turn on)."""

    def __init__(self, b: BoundEmitter, lo: str, hi: str):
        self.b, self.lo, self.hi = b, lo, hi
        self._sin = self._cos = None

    def _range(self, lo: str, hi: str) -> tuple[str, str]:
        b = self.b
        return b.var(f"{b.helper('ivsinlo')}({lo}, {hi})"), b.var(f"{b.helper('ivsinhi')}({lo}, {hi})")

    @property
    def sin(self) -> tuple[str, str]:
        if self._sin is None:
            self._sin = self._range(self.lo, self.hi)
        return self._sin

    @property
    def cos(self) -> tuple[str, str]:
        if self._cos is None:
            q = self.b.lit(math.pi / 2)
            self._cos = self._range(f"{self.lo} + {q}", f"{self.hi} + {q}")
        return self._cos


class BoundEmitter:
    def __init__(self, em, fn: BoundFunction):
        self.em = em
        self.fn = fn
        self.g = em.g  # the graph the interval code reads (a warp's own, for a TableChain's Jacobian)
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
        with np.errstate(over="ignore"):  # beyond float32: +inf, still not below x
            y = np.float32(x)
        if float(y) < x:
            y = np.nextafter(y, np.float32(np.inf))
        return self.lit(float(y))

    def helper(self, name: str) -> str:
        return f"sdf_{name}{self.em.helper_suffix()}"

    def f(self, op: Op, *args: str) -> str:
        # the bound keeps fmin's NaN rule under every math mode (native's min drops it)
        return self.em._apply(op, Ty.F, list(args), exact=True)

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
        out = [line if isinstance(line, str) else line[0] + line[2] for line in self.lines
               if isinstance(line, str) or line[1] in live]
        return [glsl_selects(line) for line in out] if self.em.glsl else out

    # --- the function body -----------------------------------------------------------------------
    def body(self) -> list[str]:
        fn, em = self.fn, self.em
        pad = "    "
        checks = [f"{em.param_access(n, k)} == {self.lit(d)}" for n, k, d in fn.defaults]
        inf = self.lit(math.inf)
        if em.opts.target == "opencl" and em.opts.double:  # OpenCL's INFINITY is a float: fmax(INFINITY, 1.0) is ambiguous
            inf = f"((double){inf})"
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
        t = self.fn.table
        if isinstance(t, TableChain):  # |c| h J, +inf outside the guards or for NaN (0 * inf)
            em = self.em
            for name, sub in [("tbh", t.h), ("tba", t.a)] + [(f"tbb{i}", b) for i, b in enumerate(t.b)]:
                self.one_table(sub, name, pad, inf)
            if t.jac is not None:  # J: the smaller of the interval code's Jacobian bound and a's
                terms = self.mn(f"{self.jacobian_code(t, pad, inf)} * {self.lit(1.0 + RUNTIME_INFLATE[em.opts.double])}", "tba")
            else:  # J = a + sum |theta| b
                terms = " + ".join(["tba"] + [f"{self.f(Op.ABS, em.param_access(*th))} * tbb{i}" for i, th in enumerate(t.thetas)])
            infl = self.lit(1.0 + 2.0 * CHAIN_INFLATE)
            self.lines.append(f"{pad}{em.real} tb = {self.lit_up(t.coef)} * tbh * ({terms}) * {infl};")
            conds = [f"{em.param_access(n, k)} >= {self.lit(lo)} && {em.param_access(n, k)} <= {self.lit(hi)}"
                     for n, k, lo, hi in t.guards]
            self.lines.append(f"{pad}if (!({' && '.join(conds + [f'tb >= {self.lit(0.0)}'])})) {{")
            self.lines.append(f"{pad}    tb = {inf};")
            self.lines.append(f"{pad}}}")
            if t.floor > 0:  # (after the NaN check: fmax drops a NaN)
                self.lines.append(f"{pad}tb = {self.mx('tb', self.lit_up(t.floor))};")
            return
        tables = getattr(t, "tables", None)
        if tables is None:
            self.one_table(self.fn.table, "tb", pad, inf)
            return
        for i, t in enumerate(tables):  # the operands' tables (bounds.TableMax): the larger
            self.one_table(t, f"tb{i}", pad, inf)
        self.lines.append(f"{pad}{self.em.real} tb = {self.mx(*(f'tb{i}' for i in range(len(tables))))};")

    def one_table(self, t, tb: str, pad: str, inf: str) -> None:
        em = self.em
        self.lines.append(f"{pad}{em.real} {tb} = {inf};  {em._comment('no bound known outside the declared ranges')}")
        conds = [f"{em.param_access(n, k)} == {self.lit(d)}" for n, k, d in t.fixed]
        for (n, k), (lo, hi) in zip(t.dims, t.domain):
            a = em.param_access(n, k)
            conds.append(f"{a} >= {self.lit(lo)} && {a} <= {self.lit(hi)}")
        if conds:
            self.lines.append(f"{pad}if ({' && '.join(conds)}) {{")

        def walk(node, depth: int) -> None:
            p = pad * depth
            if isinstance(node, Leaf):
                self.lines.append(f"{p}{tb} = {self.lit_up(node.bound)};")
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
        self._ranges: dict = {}  # a ranged Boxed plan -> its largest |value| (a name)
        self._grad: dict[int, list] = {}
        result = self.plan_value(plan, pad, inf)
        infl = self.lit(1.0 + RUNTIME_INFLATE[self.em.opts.double])
        self.lines.append(f"{pad}{self.em.real} best = {result} * {infl};")

    def plan_value(self, plan: RuntimePlan, pad: str, inf: str) -> str:
        zero = self.lit(0.0)
        if isinstance(plan, Conditioned):
            return self.conditioned(plan, pad, inf)
        if isinstance(plan, Combine):
            parts = [self.plan_value(p, pad, inf) for p in plan.parts]
            if plan.kind == "max":
                return self.var(f"({parts[0]} >= {parts[1]} || {parts[1]} != {parts[1]}) ? {parts[0]} : {parts[1]}")
            if plan.kind == "sum":
                return self.var(f"{parts[0]} + {parts[1]}")
            self.emit_nodes([i for i in self.g.reachable([plan.k]) if i not in self._rng], self._rng, self._grad, {}, inf)
            k = self._rng[plan.k]
            if plan.kind == "scale":
                m = self.var(self.mag(k))
                return self.var(f"{m} == {zero} ? {zero} : {parts[0]} * {m}")
            m = self.var(self.mig(k))
            return self.var(f"{m} == {zero} ? {inf} : {parts[0]} / {m}")
        return self.boxed(plan, pad, inf)

    def conditioned(self, plan: Conditioned, pad: str, inf: str) -> str:
        """lipschitz.conditioned_eval at the params, in straight-line code with a loop over the cases
        of the split factor, inside one over those of the split summand (the same sweep, rules and
        pieces; ranges and gradients from emit_nodes)."""
        em, g, st = self.em, self.g, plan.st
        zero, one = self.lit(0.0), self.lit(1.0)
        var, mn, mx = self.var, self.mn, self.mx
        parts = [self.plan_value(p, pad, inf) for p in plan.parts]
        self._q = pad
        self.emit_nodes([i for i in g.reachable([st.node]) if i not in self._rng], self._rng, self._grad, {}, inf)
        D = TextDomain(self, inf, points=False)  # (the cases' loops take every range by its two ends)
        R = dict(self._rng)
        for x, part in zip(st.leaves, plan.parts):  # a leaf's range from its boxes (bounds.Boxed.ranged)
            if isinstance(part, Boxed) and part.ranged:
                m = self._ranges[part]
                R[x] = D.meet_or(R[x], (f"-{m}", m))

        def norm(z: int) -> str:
            comps = [self.mag(x) for x in self._grad[z] if x is not None]
            if not comps:
                return zero
            v = var(self.f(Op.SQRT, " + ".join(f"({c}) * ({c})" for c in comps)))
            return var(f"{v} != {v} ? {inf} : {v}")

        meet = D.meet
        order = list(st.struct)
        inside = set(st.struct) | set(st.leaves)
        part_ranges(D, g, R, order)
        leaf = {x: var(mn(b, norm(x))) for x, b in zip(st.leaves, parts)}
        plain = {y: norm(y) for y in order}

        def sweep(tgt: dict, feas: str) -> tuple[dict, str]:
            return narrow(D, g, R, order, inside, tgt, feas)

        def bound(tgt: dict) -> str:
            return cond_bound(D, g, R, order, inside, tgt, leaf, plain)

        c, xr = R[st.const], R[st.x]
        target = (xr[0], var(mn(xr[1], c[1]))) if g.nodes[st.node].op is Op.MIN else (var(mx(xr[0], c[0])), xr[1])
        first, feas0 = sweep({st.x: meet(xr, target)}, one)

        def loop(name: str, K: int, indent: str) -> str:
            """Opens a loop over K cases (counter ``name``) at ``indent``; the counter as a real."""
            self.lines.append(f"{indent}for (int {name} = 0; {name} < {K}; ++{name}) {{")
            self._q = indent + "    "
            return f"{em.real}({name})" if em.glsl else f"({em.real}){name}"

        def factor_cases(first: dict, feas0: str, indent: str) -> str:
            """The bound over the cases of the split factor (lipschitz.cond_pieces) below ``first``,
            or first's own where there is no split factor (or it is not >= 0 here)."""
            result = var(f"{feas0} > {zero} ? {bound(first)} : {zero}")
            if st.split is None:
                return result
            best = f"best{self.n}"
            self.n += 1
            base = first.get(st.split, R[st.split])
            split_ok = var(f"({base[0]} >= {zero} && {base[1]} >= {zero} && {base[1]} < {inf}) ? {one} : {zero}")
            K = COND_PIECES
            self.lines.append(f"{indent}{em.real} {best} = {zero};")
            cast = loop("j", K, indent)
            # the edges of lipschitz.cond_pieces: 0, hi r^-(K-1), ..., hi r^-1, hi
            ratio = self.lit(COND_RATIO)
            lo = var(f"j == 0 ? {zero} : {base[1]} * {self.f(Op.POW, ratio, f'{cast} - {self.lit(float(K))}')}")
            hi = var(f"j == {K - 1} ? {base[1]} : {base[1]} * {self.f(Op.POW, ratio, f'{cast} + {self.lit(1.0 - K)}')}")
            piece, feas = sweep({**first, st.split: meet(base, (lo, hi))}, feas0)
            v = bound(piece)
            self.lines.append(f"{self._q}{best} = ({feas} > {zero} && {v} > {best}) ? {v} : {best};")
            self.lines.append(f"{indent}}}")
            self._q = indent
            return var(f"{split_ok} > {zero} ? {best} : {result}")

        if st.sum_split is None:
            return factor_cases(first, feas0, pad)
        # the cases of the split summand (lipschitz.sum_edges), each with the factor's cases inside
        whole = factor_cases(first, feas0, pad)
        base = first.get(st.sum_split, R[st.sum_split])
        sum_ok = var(f"({base[0]} >= {zero} && {base[1]} < {inf}) ? {one} : {zero}")
        best = f"best{self.n}"
        self.n += 1
        K = SUM_PIECES
        self.lines.append(f"{pad}{em.real} {best} = {zero};")
        cast = loop("i", K, pad)
        inner = self._q
        t = var(f"{cast} / {self.lit(float(K))}")
        q = var(f"{one} + {t} * {t}")
        e0 = var(f"{base[1]} * ({self.lit(4.0)} * ({t} * {t}) / ({q} * {q}))")
        t1 = var(f"({cast} + {one}) / {self.lit(float(K))}")
        q1 = var(f"{one} + {t1} * {t1}")
        e1 = var(f"i == {K - 1} ? {base[1]} : {base[1]} * ({self.lit(4.0)} * ({t1} * {t1}) / ({q1} * {q1}))")
        piece, feas = sweep({**first, st.sum_split: meet(base, (e0, e1))}, feas0)
        v = factor_cases(piece, feas, inner)
        self.lines.append(f"{inner}{best} = ({feas} > {zero} && {v} > {best}) ? {v} : {best};")
        self.lines.append(f"{pad}}}")
        self._q = pad
        return var(f"{sum_ok} > {zero} ? {best} : {whole}")

    def boxed(self, plan: Boxed, pad: str, inf: str) -> str:
        var = self.var
        zero = self.lit(0.0)

        def per_box(rng: dict, grad: dict, q: str, acc: list[str]) -> None:
            best = acc[0]
            comps = [self.mag(x) for x in grad[plan.root] if x is not None]
            norm = var(self.f(Op.SQRT, " + ".join(f"({c}) * ({c})" for c in comps)) if comps else zero)
            self.lines.append(f"{q}{best} = ({norm} >= {best}) ? {norm} : (({norm} != {norm}) ? {inf} : {best});")
            if plan.ranged:
                top = acc[1]
                v = var(self.mag(rng[plan.root]))
                self.lines.append(f"{q}{top} = ({v} >= {top}) ? {v} : (({v} != {v}) ? {inf} : {top});")

        acc = self.box_loops([plan.root], plan.angles, plan.side, pad, inf, 2 if plan.ranged else 1, per_box)
        if plan.ranged:
            self._ranges[plan] = acc[1]
        return acc[0]

    def jacobian(self, plan: Jacobian, pad: str, inf: str) -> str:
        """chain.jacobian_bound: per box, the magnitudes M of the interval gradients of Y's
        components, S = M^T M, CW_STEPS normalized power iterations x <- S x / max(S x) from
        (1, 1, 1), and sqrt(min(max_i (S x)_i / x_i, trace S)) (chain.spectral_rules, the arithmetic
        chain.spectral_bound runs in numpy, here in text); the largest."""
        zero, one = self.lit(0.0), self.lit(1.0)

        def per_box(rng: dict, grad: dict, q: str, acc: list[str]) -> None:
            best = acc[0]
            M = [[zero if x is None else self.var(self.mag(x)) for x in grad[y]] for y in plan.ys]

            def iterate(step, tr: str) -> list[str]:
                x = [f"b{self.n + j}" for j in range(3)]
                self.n += 3
                self.lines += [f"{q}{self.em.real} {v} = {one};" for v in x]
                self.lines.append(f"{q}for (int cw = 0; cw < {CW_STEPS}; ++cw) {{")
                self._q = q + "    "
                self.lines += [f"{self._q}{v} = {w};" for v, w in zip(x, step(x))]
                self.lines.append(f"{q}}}")
                self._q = q
                return x

            norm = spectral_rules(TextDomain(self, inf), M, iterate)
            self.lines.append(f"{q}{best} = ({norm} >= {best}) ? {norm} : (({norm} != {norm}) ? {inf} : {best});")

        return self.box_loops(list(plan.ys), plan.angles, plan.side, pad, inf, 1, per_box)[0]

    def jacobian_code(self, t: TableChain, pad: str, inf: str) -> str:
        """The TableChain's Jacobian plan, on the warp's own graph (its params are the entry's)."""
        self._q, self._rng, self._grad, self._ranges = pad, {}, {}, {}
        self.g = t.jprog.graph
        try:
            return self.jacobian(t.jac, pad, inf)
        finally:
            self.g = self.em.g

    def box_loops(self, roots: list[int], angles: tuple, side: int, pad: str, inf: str, count: int, per_box) -> list[str]:
        """The nodes under roots, those that depend on the angle boxes inside loops over ``side``
        boxes per angle; ``count`` accumulators, declared as 0 before the loops, which
        ``per_box(rng, grad, indent, accumulators)`` updates in each box. Returns their names."""
        em, g = self.em, self.g
        zero = self.lit(0.0)
        width = 2.0 * math.pi / side
        ids = g.reachable(roots)
        boxed = {a: (0.0, 0.0) for a in angles}  # (only which angles are boxed matters here)
        varies: set[int] = set()  # nodes that depend on the angle boxes: inside the loops
        for i in ids:
            n = g.nodes[i]
            if (n.op in (Op.SIN, Op.COS) and angle_box(g, n.args[0], boxed) is not None) or any(a in varies for a in n.args):
                varies.add(i)
        var = self.var
        self._q = pad
        self.emit_nodes([i for i in ids if i not in varies and i not in self._rng], self._rng, self._grad, {}, inf)
        acc = []
        for _ in range(count):
            acc.append(f"best{self.n}")
            self.n += 1
            self.lines.append(f"{pad}{em.real} {acc[-1]} = {zero};")
        rng, grad = dict(self._rng), dict(self._grad)  # the loop's own values stay in the loop
        box_of = {}
        depth = 1
        for j, a in enumerate(angles):
            p = pad * depth
            self.lines.append(f"{p}for (int i{j} = 0; i{j} < {side}; ++i{j}) {{")
            depth += 1
            cast = f"{em.real}(i{j})" if em.glsl else f"({em.real})i{j}"
            cast1 = f"{em.real}(i{j} + 1)" if em.glsl else f"({em.real})(i{j} + 1)"
            self._q = pad * depth
            box_of[a] = (var(f"{cast} * {self.lit(width)}"), var(f"{cast1} * {self.lit(width)}"))
        self.emit_nodes([i for i in ids if i in varies], rng, grad, box_of, inf)
        per_box(rng, grad, self._q, acc)
        for d in range(len(angles), 0, -1):
            self.lines.append(f"{pad * d}}}")
        self._q = pad
        return acc

    def mig(self, a: tuple[str, str]) -> str:
        return TextDomain(self, "").mig(a)  # (neither reads the infinity)

    def mag(self, a: tuple[str, str]) -> str:
        return TextDomain(self, "").mag(a)

    def emit_nodes(self, ids: list[int], rng: dict, grad: dict, box_of: dict, inf: str) -> None:
        """The forward interval ranges and gradients of the nodes ids, as code: the rules of
        sdflang.lipschitz.Domain spelled in the target's text (TextDomain), the point over the
        whole line (P_box's walk over a box is backends/box_walk.py)."""
        em, g = self.em, self.g
        D = TextDomain(self, inf)
        var = self.var
        for i in ids:
            n = g.nodes[i]
            if n.op in (Op.CONST, Op.PARAM):
                v = em.leaf(n) if n.op is Op.CONST else em.param_access(*n.attr)
                rng[i], grad[i] = (v, v), [None] * 3
                continue
            if n.op is Op.POINT:
                one = self.lit(1.0)
                rng[i] = (f"(-{inf})", inf)
                grad[i] = [(one, one) if k == n.attr else None for k in range(3)]
                continue
            sc = None
            if n.op in (Op.SIN, Op.COS):
                boxed = angle_box(g, n.args[0], box_of)
                if boxed is None:
                    lo, hi = rng[n.args[0]]
                elif n.args[0] in box_of:
                    lo, hi = boxed
                else:  # an integer multiple k of a boxed angle: k times its box
                    k, base = multiple_of(g, n.args[0])
                    blo, bhi = box_of[base]
                    lo, hi = (var(f"{self.lit(float(k))} * {blo}"), var(f"{self.lit(float(k))} * {bhi}")) if k > 0 else (
                        var(f"{self.lit(float(k))} * {bhi}"), var(f"{self.lit(float(k))} * {blo}"))
                sc = _TextSinCos(self, lo, hi)
            rng[i], grad[i] = D.forward(n.op, [rng[a] for a in n.args], [grad[a] for a in n.args], sc)
