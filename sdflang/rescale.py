"""Scale structure for bounds over boxes of params: ``h(s p) / s`` keeps ``h``'s bound for every s.

The runtime bound's table (:mod:`sdflang.bounds`) analyses an entry with its params as intervals.
Interval arithmetic forgets that the ``eta`` of ``x = eta p`` and the one of ``f / eta`` are one
value: spheres_2d, ``(min c in cells2(eta p) {...} - r) / eta``, gets ``eta_hi / eta_lo`` times its
bound over a box of ``eta``. A change of variables keeps it: with ``p' = sigma p`` for a param
monomial ``sigma`` (a product of powers of params and a constant, nonzero over the box),
``f(p) = m(theta) h(p') + k(theta)`` has ``grad_p f = m sigma (grad h)(p')``, so

    sup_p |grad_p f| <= sup_box |m sigma| * sup_p' |grad h(p')|

and with ``sigma = 1 / m`` (the factor that divides the field) the first factor is exactly 1.
``h`` is the entry's expression with every use of the point rewritten in ``p'``: it must reach
the point only through *monomial-linear forms*, ``Z = sum_j c_j mu_j p_j`` (built from the point
by +, -, negation and products or quotients by param monomials ``mu_j``), each of which becomes
``sum_j c_j (mu_j / sigma) p'_j``: in spheres_2d ``eta p`` is ``p'``, and ``h`` no longer reads
``eta``. The factor ``m`` is peeled off the top of the entry (products and quotients by
monomials; negation, ``abs`` and adding terms constant in ``p`` keep the slope), through
``min`` and ``max`` of varying operands, whose bound is the larger of theirs, so each operand gets
its own ``m`` (hello.sdf's shell: ``max(sd_sphere(p, radius), abs(gyroid(k p)) / k - wall)``).
Operands without such a factor are analysed as they are.

Where ``h`` reaches the point through a warp instead, ``Z = K Y(p)`` (or ``Y / K``) with ``K`` a
monomial holding ``m``'s powers and ``Y`` any node (the rock pile's twisted point times its cells
per unit, noise_pile's ``pile_point``, the multiphase cloud's ``p T(p)``), ``u = Y / m`` becomes the
point: ``f = c h(u)`` with ``grad_p f = c J_Y^T (grad h)(u)``, bounded by ``|c| |J_Y| sup |grad h|``
(:meth:`Rescaled.bound`), for at most 3 such ``Y``.

The rewritten ``h`` lives in a graph of its own (a copy of the nodes it reaches), which
:func:`sdflang.lipschitz.analyze_box` analyses like any entry: every rule, cell reduction and
refinement applies to it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from .intervals import Interval
from .ir import Graph, Op, Ty

MAX_DEPTH = 16  # min/max operands split at most this deep (deeper ones are analysed whole)
Mono = tuple[float, tuple[tuple[tuple[str, int], int], ...]]  # (coefficient, sorted (param component, exponent))


def _mono_mul(a: Mono, b: Mono, sign: int = 1) -> Mono:
    exps = dict(a[1])
    for k, e in b[1]:
        exps[k] = exps.get(k, 0) + sign * e
    coef = a[0] * b[0] if sign > 0 else a[0] / b[0]
    return coef, tuple(sorted((k, e) for k, e in exps.items() if e != 0))


ONE: Mono = (1.0, ())


@dataclass(frozen=True)
class Part:
    """One operand of the entry's top-level min/max tree: ``program`` (a graph and a root, as
    analyze_box takes them) analysed over the box, times ``sup |coef * prod theta^e|`` over it."""

    program: object
    coef: float
    exps: tuple  # ((param name, component), exponent), ...
    nonzero: tuple = ()  # the param components of sigma: p' = sigma p needs sigma != 0
    chain: object = None  # for u' = sigma Y(p): a program whose root bounds |J_Y| (see Rescaled.bound)
    ys: tuple = ()  # the nodes of Y's components in chain's graph


@dataclass(frozen=True)
class Rescaled:
    parts: tuple[Part, ...]
    # analyses by (program, the intervals of the params it reads): a table's boxes differ in a few
    # components, and each part reads only some (spheres_2d's rewritten part no longer reads eta)
    memo: dict = field(default_factory=dict, compare=False, repr=False)

    def _analyse(self, sub, intervals):
        from .lipschitz import analyze_box

        reads = self.memo.get(id(sub))
        if reads is None:
            g, root = sub.graph, sub.entry().root
            reads = self.memo[id(sub)] = sorted({g.nodes[i].attr for i in g.reachable([root]) if g.nodes[i].op is Op.PARAM})
        key = (id(sub), tuple((intervals[n][k].lo, intervals[n][k].hi) for n, k in reads))
        hit = self.memo.get(key)
        if hit is None:
            if len(self.memo) > 4096:
                self.memo.clear()
            b = analyze_box(sub, None, intervals, sum_pieces=False)
            hit = self.memo[key] = (b, b.work)
            return b, b.work
        return hit[0], 0

    def factor(self, part: Part, intervals: dict[str, tuple[Interval, ...]]) -> float:
        """sup |coef * prod theta^e| over the box; inf where a param with a negative exponent may be 0."""
        if any(intervals[name][k].mig == 0.0 for name, k in part.nonzero):
            return math.inf
        lo, hi = abs(part.coef), abs(part.coef)
        for (name, k), e in part.exps:
            r = intervals[name][k]
            m, g = r.mag, r.mig
            if e < 0 and g == 0.0:
                return math.inf
            lo, hi = (lo * g ** e, hi * m ** e) if e > 0 else (lo * m ** e, hi * g ** e)
        return hi * (1.0 + 1e-15)

    def bound(self, intervals: dict[str, tuple[Interval, ...]]) -> tuple[float, int]:
        """The larger of the parts' bounds over the box (each its analysis times its factor, and for
        a composition h(sigma Y(p)) times a bound of Y's Jacobian), and the nodes evaluated."""
        from .lipschitz import spectral

        out, work = 0.0, 0
        for part in self.parts:
            k = self.factor(part, intervals)
            if part.chain is not None and k != 0.0:
                j, w = self._analyse(part.chain, intervals)
                work += w
                # |J_Y| <= the spectral norm of its entries' bounds, and <= the analysis's bound of
                # |Y| (every rule for a length bounds the norm of its argument's Jacobian)
                # (a Y that may jump, or has no bound, makes h(sigma Y) no better: no bound here)
                mags = np.array([[g.mag for g in j.nodes[y].grad] for y in part.ys])
                jac = math.inf if j.lipschitz is None or not np.all(np.isfinite(mags)) else min(spectral(mags), j.lipschitz)
                k *= jac
            if k == 0.0:
                continue
            b, w = self._analyse(part.program, intervals)
            work += w
            out = max(out, math.inf if b.lipschitz is None else k * b.lipschitz)
        return out, work


class _Sub:
    """A program-like view of one root of a graph (what analyze_box reads)."""

    def __init__(self, graph: Graph, root: int, name: str):
        self.graph = graph
        self._entry = SimpleNamespace(root=root, name=name)

    def entry(self, name=None):
        return self._entry


class _Scan:
    """Which nodes read the point, which are param monomials and which monomial-linear forms, for
    every node under root (computed once, in id order: ids are a topological order, so no
    recursion however deep the graph)."""

    def __init__(self, g: Graph, root: int):
        self.g = g
        self._dep: dict[int, bool] = {}
        self._mono: dict[int, Mono | None] = {}
        self._lin: dict[int, dict | None] = {}
        for i in g.reachable([root]):
            n = g.nodes[i]
            self._dep[i] = n.op is Op.POINT or any(self._dep[a] for a in n.args)
            self._mono[i] = self._mono_of(n)
            self._lin[i] = self._lin_of(n)

    def depends(self, i: int) -> bool:
        """Whether node i reads the point."""
        return self._dep[i]

    def mono(self, i: int) -> Mono | None:
        """Node i as coef * prod param^e (float params and constants, *, /, negation), or None."""
        return self._mono[i]

    def lin(self, i: int) -> dict | None:
        """Node i as sum_j c_j mu_j p_j: {axis: (c_j, exps of mu_j)}, or None."""
        return self._lin[i]

    def _mono_of(self, n) -> Mono | None:
        if n.ty is not Ty.F:
            return None
        if n.op is Op.CONST:
            return (float(n.attr), ()) if math.isfinite(n.attr) else None
        if n.op is Op.PARAM:
            return (1.0, ((n.attr, 1),))
        if n.op is Op.NEG:
            a = self._mono[n.args[0]]
            return None if a is None else (-a[0], a[1])
        if n.op in (Op.MUL, Op.DIV):
            a, b = self._mono[n.args[0]], self._mono[n.args[1]]
            if a is not None and b is not None and (n.op is Op.MUL or b[0] != 0.0):
                return _mono_mul(a, b, 1 if n.op is Op.MUL else -1)
        return None

    def _lin_of(self, n) -> dict | None:
        if n.ty is not Ty.F:
            return None
        if n.op is Op.POINT:
            return {n.attr: ONE}
        if n.op is Op.NEG:
            a = self._lin[n.args[0]]
            return None if a is None else {j: (-c, e) for j, (c, e) in a.items()}
        if n.op in (Op.ADD, Op.SUB):
            a, b = (self._lin[x] for x in n.args)
            zero = [self.g.nodes[x].op is Op.CONST and self.g.nodes[x].attr == 0.0 for x in n.args]
            if a is not None and zero[1]:
                return a
            if b is not None and zero[0] and n.op is Op.ADD:
                return b
            if a is None or b is None:
                return None
            out = dict(a)
            s = 1.0 if n.op is Op.ADD else -1.0
            for j, (c, e) in b.items():
                if j not in out:
                    out[j] = (s * c, e)
                elif out[j][1] == e:
                    out[j] = (out[j][0] + s * c, e)
                else:
                    return None
            return out
        if n.op in (Op.MUL, Op.DIV):
            for y, k in ((0, 1), (1, 0)) if n.op is Op.MUL else ((0, 1),):
                a, m = self._lin[n.args[y]], self._mono[n.args[k]]
                if a is not None and m is not None and (n.op is Op.MUL or m[0] != 0.0):
                    return {j: _mono_mul((c, e), m, 1 if n.op is Op.MUL else -1) for j, (c, e) in a.items()}
        return None

    def forms(self, root: int) -> list[int] | None:
        """The maximal monomial-linear nodes through which root reaches the point, or None where
        it reaches the point otherwise."""
        found: list[int] = []
        seen: set[int] = set()
        stack = [root]
        while stack:
            i = stack.pop()
            if i in seen or not self.depends(i):
                continue
            seen.add(i)
            if self.lin(i) is not None:
                found.append(i)
                continue
            n = self.g.nodes[i]
            if n.op is Op.POINT:
                return None
            stack.extend(n.args)
        return sorted(found)


class _NotCancelled(Exception):
    pass


def _shared(k: Mono, r: tuple) -> tuple:
    """The factors of r whose params the monomial k holds."""
    held = {name for name, _ in k[1]}
    return tuple((name, e) for name, e in r if name in held)


def _chain_forms(g: Graph, scan: _Scan, root: int, rho: tuple) -> dict[int, tuple[int, Mono]] | None:
    """The nodes Z = K Y, Y K or Y / K (K a param monomial holding every power of rho, Y any node
    that reads the point) through which root reaches the point: Z -> (Y, the coefficient of
    u = Y / rho in Z, free of rho's params), for at most 3 distinct Y; None otherwise."""
    found: dict[int, tuple[int, Mono]] = {}
    seen: set[int] = set()
    stack = [root]
    names = {k for k, _ in rho}
    while stack:
        i = stack.pop()
        if i in seen or not scan.depends(i):
            continue
        seen.add(i)
        n = g.nodes[i]
        if n.op in (Op.MUL, Op.DIV) and n.ty is Ty.F:
            for y, k in ((0, 1), (1, 0)) if n.op is Op.MUL else ((0, 1),):
                K = None if scan.depends(n.args[k]) else scan.mono(n.args[k])
                if K is None or K[0] == 0.0 or not scan.depends(n.args[y]):
                    continue
                coef = _mono_mul(K, (1.0, rho)) if n.op is Op.MUL else _mono_mul((1.0, rho), K, -1)
                if not any(name in names for name, _ in coef[1]):  # Z = coef * (Y / rho)
                    found[i] = (n.args[y], coef)
                    break
            if i in found:
                continue
        if n.op is Op.POINT:
            return None
        stack.extend(n.args)
    if not found or len({y for y, _ in found.values()}) > 3:
        return None
    return found


def _copy(g: Graph, root: int, replace: dict[int, int], out: Graph, params: dict, done: dict) -> int:
    """root copied into out, with the nodes in replace (old id -> new id) taken as given."""
    todo: set[int] = set()
    stack = [root]
    while stack:
        i = stack.pop()
        if i not in todo and i not in done:
            todo.add(i)
            if i not in replace:
                stack.extend(g.nodes[i].args)
    for i in sorted(todo):  # (ids are a topological order)
        n, span = g.nodes[i], g.spans[i]
        if i in replace:
            done[i] = replace[i]
        elif n.op is Op.CONST:
            done[i] = out.const(n.ty, n.attr, span=span)
        elif n.op is Op.PARAM:
            if n.attr not in params:
                params[n.attr] = out.add(Op.PARAM, Ty.F, (), n.attr)
            done[i] = params[n.attr]
        else:
            done[i] = out.add(n.op, n.ty, tuple(done[a] for a in n.args), n.attr, span=span)
    return done[root]


def _chain(g: Graph, scan: _Scan, root: int, rho: tuple, name: str):
    """For root = h(K Y(p), ...) with every use of the point inside such products: the rewritten
    h(coef u) in a graph whose point is u = Y / rho, and a program bounding |J_Y| (a length of
    Y's components), with Y's ids in it. None where root does not have that form."""
    found = _chain_forms(g, scan, root, rho)
    if found is None:
        return None
    ys = sorted({y for y, _ in found.values()})
    out, params, done = Graph(), {}, {}

    def monomial(m: Mono) -> int:
        node = None
        for k, e in m[1]:
            if k not in params:
                params[k] = out.add(Op.PARAM, Ty.F, (), k)
            for _ in range(abs(e)):
                if e > 0:
                    node = params[k] if node is None else out.add(Op.MUL, Ty.F, (node, params[k]))
                else:
                    node = out.add(Op.DIV, Ty.F, (out.const(Ty.F, 1.0) if node is None else node, params[k]))
        if node is None:
            return out.const(Ty.F, m[0])
        return node if m[0] == 1.0 else out.add(Op.MUL, Ty.F, (out.const(Ty.F, m[0]), node))

    replace = {}
    for z, (y, coef) in found.items():
        u = out.add(Op.POINT, Ty.F, (), ys.index(y), span=g.spans[z])
        replace[z] = out.add(Op.MUL, Ty.F, (monomial(coef), u), span=g.spans[z])
    h = _copy(g, root, replace, out, params, done)
    jg, jparams, jdone = Graph(), {}, {}
    copies = [_copy(g, y, {}, jg, jparams, jdone) for y in ys]
    jroot = copies[0] if len(copies) == 1 else jg.add(Op.LENGTH, Ty.F, tuple(copies))
    return _Sub(out, h, name), _Sub(jg, jroot, name), tuple(copies)


def _rebuild(g: Graph, scan: _Scan, root: int, forms: set[int], rho: tuple) -> tuple[Graph, int]:
    """A new graph holding root as a function of p' = p / rho: each form Z(p) becomes Z(rho p'),
    written with Z's own structure (shared nodes stay shared, cos(2 x) stays a multiple of x's
    angle), rho's powers moved into the coefficients of Z's tree that hold their params (p * eta
    with rho = 1 / eta: p' * 1). _NotCancelled where some power reaches the point: the params
    would stay (p' / eta), and nothing is gained."""
    out = Graph()
    params: dict[tuple, int] = {}
    done: dict[tuple, int] = {}

    def param(k) -> int:
        if k not in params:
            params[k] = out.add(Op.PARAM, Ty.F, (), k)
        return params[k]

    def monomial(m: Mono, span) -> int:
        node = None
        for k, e in m[1]:
            for _ in range(abs(e)):
                if e > 0:
                    node = param(k) if node is None else out.add(Op.MUL, Ty.F, (node, param(k)), span=span)
                else:
                    node = out.add(Op.DIV, Ty.F, (out.const(Ty.F, 1.0) if node is None else node, param(k)), span=span)
        if node is None:
            return out.const(Ty.F, m[0])
        return node if m[0] == 1.0 else out.add(Op.MUL, Ty.F, (out.const(Ty.F, m[0]), node), span=span)

    def build(i: int, r: tuple | None) -> int:
        """Node i rebuilt: r None above the forms, else inside a form, which computes Z(r p')."""
        key = (i, r)
        if key in done:
            return done[key]
        n, span = g.nodes[i], g.spans[i]
        if r is None and i in forms:
            out_id = build(i, rho)
        elif r is None or not r or not scan.depends(i):
            if n.op is Op.CONST:
                out_id = out.const(n.ty, n.attr, span=span)
            elif n.op is Op.PARAM:
                out_id = param(n.attr)
            else:
                args = tuple(build(a, None if r is None else ()) for a in n.args)
                out_id = out.add(n.op, n.ty, args, n.attr, span=span)
        elif n.op is Op.POINT:  # r reaches the point: not cancelled (the caller keeps the operand as it is)
            raise _NotCancelled
        elif n.op in (Op.MUL, Op.DIV) and _shared(scan.mono(n.args[1 if scan.depends(n.args[0]) else 0]), r):
            # the powers of r's params that this coefficient holds move into it (eta p with r = 1 / eta:
            # p' * 1); the rest goes on down: Y(r p') K = Y(s p') (K r / s), Y(r p') / K = Y(s p') / (K s / r)
            y = 0 if scan.depends(n.args[0]) else 1
            k = scan.mono(n.args[1 - y])
            into = _shared(k, r)
            rest = _mono_mul((1.0, r), (1.0, into), -1)[1]
            coef = _mono_mul(k, (1.0, into), 1 if n.op is Op.MUL else -1)
            args = [0, 0]
            args[y], args[1 - y] = build(n.args[y], rest), monomial(coef, span)
            out_id = out.add(n.op, n.ty, tuple(args), span=span)
        else:  # +, -, negation, products by constants: r goes down to each operand
            out_id = out.add(n.op, n.ty, tuple(build(a, r) for a in n.args), n.attr, span=span)
        done[key] = out_id
        return out_id

    return out, build(root, None)


def rescaled(program, entry: str | None = None) -> Rescaled | None:
    """The entry's top-level operands with their scale factors changed into variables (see the
    module's docstring), or None where no operand has a factor to cancel."""
    e = program.entry(entry)
    g = program.graph
    if g.nodes[e.root].ty is not Ty.F:
        return None
    scan = _Scan(g, e.root)

    def varying(i: int) -> bool:
        return scan.depends(i)

    def clamp(i: int, depth: int = 0) -> bool:
        """Part of a min reduction's clamp, MIN(MIN(REDUCE, REACH), FALLBACK), which is continuous only
        as a whole: never split."""
        n = g.nodes[i]
        return n.op in (Op.REDUCE, Op.REACH) or (n.op is Op.MIN and depth < 2 and any(clamp(a, depth + 1) for a in n.args))

    def factor(i: int) -> Mono | None:
        k = None if varying(i) else scan.mono(i)
        return k if k is not None and k[0] != 0.0 else None

    def descend(i: int, m: Mono, top: int, above: Mono, depth: int = 0) -> list:
        """The parts of node i, whose field is m times i's plus terms constant in p. Where i's factor
        does not cancel, the part is top (where m's peeling began) times the factor above it."""
        while True:  # the peeling (a loop: a long sum of constants is a long chain)
            n = g.nodes[i]
            if n.op in (Op.NEG, Op.ABS):
                i = n.args[0]
            elif n.op in (Op.ADD, Op.SUB) and not all(varying(a) for a in n.args):
                i = n.args[0] if varying(n.args[0]) else n.args[1]
            elif n.op in (Op.MUL, Op.DIV) and factor(n.args[1]) is not None:
                m, i = _mono_mul(m, factor(n.args[1]), 1 if n.op is Op.MUL else -1), n.args[0]
            elif n.op is Op.MUL and factor(n.args[0]) is not None:
                m, i = _mono_mul(m, factor(n.args[0])), n.args[1]
            else:
                break
        plain = [Part(_Sub(g, top, e.name), above[0], above[1])]
        if (n.op in (Op.MIN, Op.MAX) and all(varying(a) for a in n.args) and not any(clamp(a) for a in n.args)
                and depth < MAX_DEPTH):
            below = [x for a in n.args for x in descend(a, m, a, m, depth + 1)]  # the larger of the operands' bounds
            return below if any(x.nonzero for x in below) else plain
        forms = scan.forms(i) if m[1] else None
        nonzero = tuple(k for k, _ in m[1])
        if forms:
            try:
                graph, root = _rebuild(g, scan, i, set(forms), m[1])
                return [Part(_Sub(graph, root, e.name), m[0], (), nonzero)]
            except (_NotCancelled, RecursionError):  # (a form nested deeper than Python's stack: as it is)
                pass
        chain = _chain(g, scan, i, m[1], e.name) if m[1] else None
        if chain is not None:
            return [Part(chain[0], m[0], (), nonzero, chain[1], chain[2])]
        return plain

    if not varying(e.root):
        return None
    parts = descend(e.root, ONE, e.root, ONE)
    if not any(x.nonzero for x in parts):
        return None
    return Rescaled(tuple(parts))


def jacobian(rs: Rescaled, sub: _Sub, ys: tuple, intervals: dict) -> tuple[float, int]:
    """A bound of |J_Y| over the box for Y's components ys in sub's graph (sub's root bounds
    their length), and the nodes evaluated: as in Rescaled.bound."""
    from .lipschitz import spectral

    j, w = rs._analyse(sub, intervals)
    mags = np.array([[g.mag for g in j.nodes[y].grad] for y in ys])
    if j.lipschitz is None or not np.all(np.isfinite(mags)):
        return math.inf, w
    return min(spectral(mags), j.lipschitz), w


def _jac_sub(out: Graph, ys: list[int], name: str) -> tuple[_Sub, tuple]:
    root = ys[0] if len(ys) == 1 else out.add(Op.LENGTH, Ty.F, tuple(ys))
    return _Sub(out, root, name), tuple(ys)


def _degrees(g: Graph, nodes: list[int], tids: set[int]) -> dict[int, int | None]:
    """The degree of each node in the params tids (0, 1, or None: not affine), in id order."""
    deg: dict[int, int | None] = {}
    for i in nodes:
        n = g.nodes[i]
        ds = [deg[a] for a in n.args]
        if i in tids:
            deg[i] = 1
        elif all(d == 0 for d in ds):
            deg[i] = 0
        elif None in ds or n.ty is not Ty.F:
            deg[i] = None
        elif n.op in (Op.ADD, Op.SUB):
            deg[i] = max(ds)
        elif n.op is Op.NEG:
            deg[i] = ds[0]
        elif n.op is Op.MUL:
            deg[i] = 1 if sum(ds) == 1 else None
        elif n.op is Op.DIV:
            deg[i] = ds[0] if ds[1] == 0 else None
        else:
            deg[i] = None
    return deg


def affine_split(sub: _Sub, ys: tuple, ranged: set) -> tuple | None:
    """For a warp Y(p) affine in ranged param components theta_t, Y = A(p) + sum_t theta_t B_t(p)
    (the thetas reached only through +, -, negation, products by theta-free nodes and quotients
    of such, no product of two): (the thetas, A's Jacobian program and ys, [B_t's]). |J_Y| <=
    |J_A| + sum_t |theta_t| |J_B_t|, each bounded over a box of the components it reads
    (noise_pile's pile_point, level control(p) N(p): |J_A| = |R|, |J_B| grows with freq alone; the
    multiphase warp q A D(q) is linear in A's 9 entries). The thetas: every component in which Y
    is affine where Y is jointly affine in all of them, else the first. None where there is none."""
    g = sub.graph
    nodes = g.reachable(list(ys))
    comps = sorted({g.nodes[i].attr for i in nodes if g.nodes[i].op is Op.PARAM and g.nodes[i].attr[0] in ranged})

    def ids(thetas) -> set[int]:
        return {i for i in nodes if g.nodes[i].op is Op.PARAM and g.nodes[i].attr in thetas}

    def affine(deg) -> bool:
        return all(deg[y] in (0, 1) for y in ys) and any(deg[y] == 1 for y in ys)

    single = [t for t in comps if affine(_degrees(g, nodes, ids({t})))]
    if not single:
        return None
    thetas = single if affine(_degrees(g, nodes, ids(set(single)))) else single[:1]
    tids = ids(set(thetas))
    deg = _degrees(g, nodes, tids)
    name = sub.entry().name
    ga, pa, da = Graph(), {}, {}
    zero = ga.const(Ty.F, 0.0)
    a_ys = [_copy(g, y, {t: zero for t in tids}, ga, pa, da) for y in ys]
    subs = []
    for theta in thetas:
        gb, pb, db = Graph(), {}, {}
        dm: dict[int, int | None] = {}  # d/dtheta of the degree-1 nodes (None: 0), in id order
        for i in nodes:
            if deg[i] != 1:
                continue
            n = g.nodes[i]
            if i in tids:
                dm[i] = gb.const(Ty.F, 1.0) if n.attr == theta else None
            elif n.op in (Op.ADD, Op.SUB):
                x, y = (dm[a] if deg[a] == 1 else None for a in n.args)
                if y is None:
                    dm[i] = x
                elif x is None:
                    dm[i] = y if n.op is Op.ADD else gb.add(Op.NEG, Ty.F, (y,))
                else:
                    dm[i] = gb.add(n.op, Ty.F, (x, y))
            elif n.op is Op.NEG:
                dm[i] = None if dm[n.args[0]] is None else gb.add(Op.NEG, Ty.F, (dm[n.args[0]],))
            else:  # a product by, or a quotient by, a theta-free node
                y = 0 if deg[n.args[0]] == 1 else 1
                d = dm[n.args[y]]
                dm[i] = None if d is None else gb.add(n.op, Ty.F, (d, _copy(g, n.args[1 - y], {}, gb, pb, db)) if y == 0
                                                      else (_copy(g, n.args[0], {}, gb, pb, db), d))
        b_ys = [dm[y] if deg[y] == 1 and dm[y] is not None else gb.const(Ty.F, 0.0) for y in ys]
        subs.append(_jac_sub(gb, b_ys, name))
    return tuple(thetas), *_jac_sub(ga, a_ys, name), subs
