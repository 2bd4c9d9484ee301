"""A cell reduction in ``P_box`` (backends/box_walk.py): a loop over the cells the box can reach.

The reduction's neighbourhood is ``size`` cells per axis from its base coordinate; over the box,
the base ranges over [blo, bhi] per axis (box_walk's int ranges), so the loop visits the cells
[blo, bhi + size - 1] (at most ``MAX_CELLS`` of them: a larger box gets the whole line and an
unbounded slope). A cell c is in every point's neighbourhood where bhi <= c <= blo + size - 1 on
every axis ("sure"); every visited cell may be in some point's.
"""

from __future__ import annotations

from sdflang.ir import Ty

from .box_walk import MAX_CELLS


def _and(a: str, b: str) -> str:
    if a == "true":
        return b
    if b == "true":
        return a
    return f"({a} && {b})"


def _named(w, c: str) -> str:
    """A condition as a name (or the literal true)."""
    return c if c == "true" or c.isidentifier() else w.tvar(Ty.B, c)


def emit_reduction(w, i: int, rng: dict, grad: dict, active, want_grad: bool) -> None:
    g, b, D = w.g, w.b, w.D
    n = g.nodes[i]
    kind, rid, size = n.attr
    value, cond, fallback = n.args
    B = Ty.B
    cells = w.cells.get(rid, {})
    bases, ends = [], []
    for axis in range(3):
        r = rng[g.nodes[cells[axis]].args[0]] if axis in cells else ("0", "0")
        if r is None:  # a base of unknown range: the symbolic cell alone
            break
        bases.append(r)
        ends.append((r[0], w.tvar(Ty.I, f"{r[1]} + {size - 1}")))
    if len(bases) == 3:
        spans = [w.tvar(Ty.I, f"{hi} - {lo}") for lo, hi in ends]
        small = " && ".join(f"{s} < {MAX_CELLS}" for s in spans)
        count = " * ".join(f"({s} + 1)" for s in spans)
        ok = w.tvar(B, f"({small}) && {count} <= {MAX_CELLS}")
    else:
        ok = "false"
    zero = b.lit(0.0)
    sym_r, sym_g = _symbolic(w, i, rng, grad, active, want_grad, ok)
    if ok == "false":
        rng[i], grad[i] = sym_r, sym_g
        return

    def merged(r, gr):
        """The loops' result where they ran, else the symbolic cell's."""
        out_r = tuple(D.bind(D.select(ok, x, y)) for x, y in zip(r, sym_r))
        out_g = [None if x is None and y is None else
                 tuple(D.bind(D.select(ok, p, q)) for p, q in zip(x or (zero, zero), y or (zero, zero)))
                 for x, y in zip(gr, sym_g)]
        return out_r, out_g

    def loops(body):
        """Opens `if (ok)` and the three loops (x innermost), runs body(local rng, local grad), closes."""
        pad = b._q
        w.line(f"if ({ok}) {{")
        names = []
        for axis in (2, 1, 0):
            c = w.fresh(f"c{rid}_{'xyz'[axis]}")
            w.loop_var[(rid, axis)] = c
            names.append(c)
            b._q += "    "
            w.line(f"for (int {c} = {ends[axis][0]}; {c} <= {ends[axis][1]}; ++{c}) {{")
        b._q += "    "
        inc = " && ".join(f"{c} >= {bases[axis][1]} && {c} <= {bases[axis][0]} + {size - 1}"
                          for axis, c in zip((2, 1, 0), names) if axis in cells)
        sure_here = w.tvar(B, f"({inc})") if inc else "true"
        local_r, local_g = dict(rng), dict(grad)
        body(local_r, local_g, sure_here)
        for _ in range(4):
            b._q = b._q[:-4]
            w.line("}")
        assert b._q == pad

    def decl(ty, init: str, stem: str) -> str:
        name = w.fresh(stem)
        w.mutable(ty, name, init)
        return name

    def upd(name: str, c: str, new: str) -> None:
        w.line(f"{name} = {c} ? {new} : {name};" if c != "true" else f"{name} = {new};")

    if kind == "sum":
        r, gr = _sum(w, value, cond, fallback, loops, decl, upd, ok, want_grad, rng, grad, i, active)
        rng[i], grad[i] = merged(r, gr)
        return
    r, gr = _extreme(w, i, rng, grad, active, want_grad, loops, decl, upd, ok)
    if r is None:
        rng[i], grad[i] = merged(gr, [None] * 3)
    else:
        rng[i], grad[i] = merged(r, gr)


def _extreme(w, i: int, rng: dict, grad: dict, active, want_grad: bool, loops, decl, upd, ok: str):
    """A min or max over the loops: (range, slopes), or (None, range) without slopes."""
    g, b, D = w.g, w.b, w.D
    kind, rid, size = g.nodes[i].attr
    value, cond, fallback = g.nodes[i].args
    B, F = Ty.B, Ty.F
    fb_r, fb_g = rng[fallback], grad[fallback]
    inf, ninf = D.inf, D.ninf
    zero = b.lit(0.0)
    lo_side = kind == "min"  # min: the sure cells bound the result from above; max: from below
    near, far = (D.min, D.max) if lo_side else (D.max, D.min)
    start_near, start_far = (inf, ninf) if lo_side else (ninf, inf)
    acc = decl(F, start_near, "r")    # min: the least lower end of the possible cells
    spread = decl(F, start_far, "m")  # min: the largest upper end of the possible cells
    best = decl(F, start_near, "s")   # min: the least upper end of the sure cells
    sure = decl(B, "false", "q")

    def first(lr, lg, here):
        vlo, vhi = lr[value]
        vnear, vfar = (vlo, vhi) if lo_side else (vhi, vlo)
        cs, cm = lr[cond]
        upd(acc, cm, near(acc, vnear))
        upd(spread, cm, far(spread, vfar))
        s = _named(w, _and(here, cs))
        upd(best, s, near(best, vfar))
        w.line(f"{sure} = {sure} || {s};" if s != "true" else f"{sure} = true;")

    loops(lambda lr, lg, here: (w.scope(lr, lg, active | {rid}, rid, want_grad=False), first(lr, lg, here)))
    fb_near, fb_far = (fb_r[0], fb_r[1]) if lo_side else (fb_r[1], fb_r[0])
    # min: result <= the sure cells' least upper end, else <= the largest upper end or the fallback's
    bound_far = D.bind(D.select(sure, near(best, spread), far(spread, fb_far)))
    bound_near = D.bind(D.select(sure, acc, near(acc, fb_near)))
    loop_r = (bound_near, bound_far) if lo_side else (bound_far, bound_near)
    if not want_grad:
        return None, loop_r
    # the slopes of the cells that can be chosen: whose near end passes the far bound
    at = len(b.lines)
    hull: dict[int, tuple[str, str]] = {}
    comps: list = [None]

    def second(lr, lg, here):
        vlo, vhi = lr[value]
        cs, cm = lr[cond]
        vnear = vlo if lo_side else vhi
        passes = f"!({vnear} > {bound_far})" if lo_side else f"!({vnear} < {bound_far})"
        cand = w.tvar(B, _and(cm, passes))
        comps[0] = [j for j in range(3) if lg[value][j] is not None or fb_g[j] is not None]
        for j in comps[0]:
            x = lg[value][j] or (zero, zero)
            if j not in hull:
                hull[j] = (w.fresh("gl"), w.fresh("gh"))
            upd(hull[j][0], cand, D.min(hull[j][0], x[0]))
            upd(hull[j][1], cand, D.max(hull[j][1], x[1]))

    loops(lambda lr, lg, here: (w.scope(lr, lg, active | {rid}, rid, want_grad=True), second(lr, lg, here)))
    decls = [b._q + f"{w.em.real} {name} = {init};" for j in sorted(hull) for name, init in zip(hull[j], (inf, ninf))]
    b.lines[at:at] = decls
    fb_cand = w.tvar(B, f"!{sure} && !({fb_near} > {bound_far})" if lo_side else f"!{sure} && !({fb_near} < {bound_far})")
    out = [None] * 3
    for j, (gl, gh) in hull.items():
        x = fb_g[j] or (zero, zero)
        out[j] = (D.bind(D.select(fb_cand, D.min(gl, x[0]), gl)), D.bind(D.select(fb_cand, D.max(gh, x[1]), gh)))
    return loop_r, out


def _sum(w, value, cond, fallback, loops, decl, upd, ok, want_grad, rng, grad, i, active) -> None:
    """A sum: each sure cell's range and slope, a possible one's hull with 0; the fallback's hull
    where no cell is sure."""
    b, D = w.b, w.D
    B, F = Ty.B, Ty.F
    zero = b.lit(0.0)
    parts = {"v": (decl(F, zero, "sl"), decl(F, zero, "sh"))}
    sure = decl(B, "false", "q")
    at = len(b.lines)
    comps: set = set()

    def add(name_lo, name_hi, x, s, cm):
        lo, hi = x
        upd(name_lo, s, D.down(f"{name_lo} + {lo}"))
        upd(name_hi, s, D.up(f"{name_hi} + {hi}"))
        maybe = w.tvar(B, f"!{s} && {cm}") if s != "true" else None
        if maybe is not None:
            upd(name_lo, maybe, D.down(f"{name_lo} + {D.min(lo, zero)}"))
            upd(name_hi, maybe, D.up(f"{name_hi} + {D.max(hi, zero)}"))

    def body(lr, lg, here):
        w.scope(lr, lg, set_active[0], set_active[1], want_grad=want_grad)
        cs, cm = lr[cond]
        s = _named(w, _and(here, cs))
        add(*parts["v"], lr[value], s, cm)
        if want_grad:
            for j in range(3):
                x = lg[value][j]
                if x is None:
                    continue
                comps.add(j)
                if ("g", j) not in parts:
                    parts[("g", j)] = (w.fresh("gl"), w.fresh("gh"))
                add(*parts[("g", j)], x, s, cm)
        w.line(f"{sure} = {sure} || {s};" if s != "true" else f"{sure} = true;")

    rid = w.g.nodes[i].attr[1]
    set_active = (active | {rid}, rid)
    loops(body)
    b.lines[at:at] = [b._q + f"{w.em.real} {name} = {zero};" for j in sorted(comps) for name in parts[("g", j)]]
    fb_r, fb_g = rng[fallback], grad[fallback]

    def close(lo, hi, fb):
        return D.bind(D.select(sure, lo, D.min(lo, fb[0]))), D.bind(D.select(sure, hi, D.max(hi, fb[1])))

    r = close(*parts["v"], fb_r)
    out = [None] * 3
    if want_grad:
        for j in range(3):
            if j in comps or fb_g[j] is not None:
                lo, hi = parts.get(("g", j), (zero, zero))
                out[j] = close(lo, hi, fb_g[j] or (zero, zero))
    return r, out


def _symbolic(w, i: int, rng: dict, grad: dict, active, want_grad: bool, ok: str):
    """The reduction over a box with too many cells: its body once, every cell coordinate taken as
    the range of the cells the box can reach (box_walk's int ranges: hashes become their type's
    range, a shifted or masked hash less), the condition three-valued. Each point's result is its
    own cells' min, max or sum (size^3 cells, each within the body's range where the condition
    surely holds, else within its hull with 0), or the fallback where no cell may hold. Emitted
    under `if (!ok)` (the loops did not run), into names declared before it."""
    g, b, D = w.g, w.b, w.D
    n = g.nodes[i]
    kind, rid, size = n.attr
    value, cond, fallback = n.args
    zero = b.lit(0.0)
    at = len(b.lines)
    pad = b._q
    guarded = ok != "false"
    if guarded:
        w.line(f"if (!{ok}) {{")
        b._q += "    "
    w.symbolic.add(rid)
    lr, lg = dict(rng), dict(grad)
    w.scope(lr, lg, active | {rid}, rid, want_grad=want_grad)
    w.symbolic.discard(rid)
    cs, cm = lr[cond]
    (vlo, vhi), vg = lr[value], (lg[value] if want_grad else [None] * 3)
    if kind == "sum":  # size^3 cells: each in [v] where surely counted, [v] with 0 where possibly
        cells = b.lit(float(size ** 3))
        lo = D.select(cs, vlo, D.group(D.select(cm, D.min(vlo, zero), zero)))
        hi = D.select(cs, vhi, D.group(D.select(cm, D.max(vhi, zero), zero)))
        vlo, vhi = D.bind(D.down(f"{cells} * ({lo})")), D.bind(D.up(f"{cells} * ({hi})"))
        vg = [None if x is None else
              (D.bind(D.down(f"{cells} * ({D.select(cs, x[0], D.min(x[0], zero))})")),
               D.bind(D.up(f"{cells} * ({D.select(cs, x[1], D.max(x[1], zero))})"))) for x in vg]
    fb_r, fb_g = rng[fallback], (grad[fallback] if want_grad else [None] * 3)
    ends = [(vlo, fb_r[0], D.min), (vhi, fb_r[1], D.max)]
    out_r = tuple(D.bind(D.select(cs, v, f(v, f_))) for v, f_, f in ends)
    out_g = []
    for x, y in zip(vg, fb_g):
        if x is None and y is None:
            out_g.append(None)
            continue
        x, y = x or (zero, zero), y or (zero, zero)
        out_g.append((D.bind(D.select(cs, x[0], D.min(x[0], y[0]))), D.bind(D.select(cs, x[1], D.max(x[1], y[1])))))
    if not guarded:
        return out_r, out_g
    names_r = [w.fresh("y") for _ in range(2)]
    for name, v in zip(names_r, out_r):
        w.line(f"{name} = {v};")
    names_g = []
    for x in out_g:
        if x is None:
            names_g.append(None)
            continue
        pair = (w.fresh("yg"), w.fresh("yg"))
        for name, v in zip(pair, x):
            w.line(f"{name} = {v};")
        names_g.append(pair)
    b._q = pad
    w.line("}")
    decls = [f"{pad}{w.em.real} {name} = {zero};" for name in names_r]
    decls += [f"{pad}{w.em.real} {name} = {zero};" for pair in names_g if pair for name in pair]
    b.lines[at:at] = decls
    return tuple(names_r), names_g
