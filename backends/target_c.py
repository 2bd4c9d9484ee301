"""The C target: a header-only C99 file (``static inline``), float or double (spec/abi.md).

The C-like walk is backends/emitter.py's; this file says how C declares and assembles: the
unroll pragma of cell loops, the floating-point contraction pragma around the header's own code,
and the file (prelude, params struct, defaults, the entry, the bound, the grid function
``P_grid``) under an include guard.
"""

from __future__ import annotations

import math

from sdflang.ir import Op

from .dialects import c_dialect
from .emitter import CLikeRenderer, float_literal, symbol


class CRenderer(CLikeRenderer):
    target = "c"
    dialect = staticmethod(c_dialect)
    function_qualifier = "static inline "
    unit_name = "C translation unit"

    def header_kind(self) -> str:
        return "C99 header"

    def interface(self, more: str = ".") -> list[str]:
        return super().interface(", {grid}(); link with -lm.".format(**self.names()))

    def _param_table(self) -> list[str]:
        """P_param_table(&count): a row per param for a host's UI (sliders, file formats): its
        name, field, type, components, offset and per component the default, min and max (NAN
        where it has no range); the same rows as `sdfc check --json` (spec/abi.md)."""
        R, N = self.real, self.names()
        info, table = symbol(self.prefix, "param_info"), symbol(self.prefix, "param_table")

        def lits(values) -> str:
            return "{" + ", ".join(float_literal(v, self.d, self.opts.double) for v in values) + "}"

        rows = []
        for p in self.p.params:
            k = p.type.size
            lo = hi = [math.nan] * k
            if p.lo is not None:
                lo, hi = (list(b) * k if len(b) == 1 else list(b) for b in (p.lo, p.hi))
            f = self.fields[p.name]
            rows.append(f'        {{"{p.name}", "{f}", "{p.type}", {k}, offsetof({N["params"]}, {f}), '
                        f"{lits(p.default)}, {lits(lo)}, {lits(hi)}}},")
        out = ["/* The params, for a host's UI: one row each, in declaration order (spec/abi.md, \"The params table\"). */",
               f"typedef struct {info} {{",
               "    const char *name;        /* as declared in the .sdf file */",
               f"    const char *field;       /* its field in {N['params']} */",
               "    const char *type;        /* float, vec2, vec3 or mat3 */",
               "    int components;          /* 1, 2, 3 or 9 (a mat3 row-major) */",
               f"    size_t offset;           /* offsetof({N['params']}, field), in bytes */",
               f"    {R} defaults[9];       /* per component (the first `components`) */",
               f"    {R} min[9], max[9];    /* per component; NAN where the param has no range */",
               f"}} {info};", "",
               f"static inline const {info} *{table}(int *count) {{"]
        if rows:
            out += [f"    static const {info} table[] = {{", *rows, "    };",
                    f"    *count = {len(rows)};", "    return table;", "}", ""]
        else:
            out += ["    *count = 0;", f"    return (const {info} *)0;", "}", ""]
        return out

    def _warnings_push(self) -> list[str]:
        """The header's own code is C99 that strict C++ builds warn about (C-style casts, float
        to double promotions, implicit conversions): those warnings are off for the header only,
        so a host's -Wall -Wextra -Wpedantic -Wold-style-cast -Wdouble-promotion -Wconversion
        (C or C++17/20, GCC or Clang) stays clean (spec/abi.md, "C")."""
        return ["/* the header's own code is quiet under a strict host's warnings (C++: -Wold-style-cast, ...) */",
                "#if defined(__GNUC__)", "#pragma GCC diagnostic push",
                '#pragma GCC diagnostic ignored "-Wconversion"', '#pragma GCC diagnostic ignored "-Wsign-conversion"',
                '#pragma GCC diagnostic ignored "-Wdouble-promotion"', '#pragma GCC diagnostic ignored "-Wfloat-equal"',
                "#if defined(__cplusplus)", '#pragma GCC diagnostic ignored "-Wold-style-cast"',
                "#if !defined(__clang__)", '#pragma GCC diagnostic ignored "-Wuseless-cast"', "#endif", "#endif",
                "#endif", ""]

    def _bits_check(self) -> list[str]:
        """A note at compile time where the compiler's mode breaks the values' stated bits: GCC
        fuses multiplies and adds in GNU modes (gnu99, g++'s default gnu++17) on CPUs with FMA,
        and -ffast-math reassociates. Nothing under --math native, which allows both."""
        if self.contracts():
            return []
        e = self.names()["eval"]
        return ["/* the values are the other targets' bits only when evaluated as written (spec/abi.md, \"Math modes\"):",
                " * a note where the compiler's mode breaks that; define SDFLANG_NO_BITS_CHECK to silence it (say,",
                " * after passing GCC -ffp-contract=off in a GNU mode) */",
                "#if !defined(SDFLANG_NO_BITS_CHECK)",
                "#if defined(__FAST_MATH__)",
                f'#pragma message("sdflang: -ffast-math changes the values of {e}: they are no longer the bits of '
                'the other targets")',
                "#elif defined(__GNUC__) && !defined(__clang__) && !defined(__STRICT_ANSI__) && "
                "(defined(__FP_FAST_FMAF) || defined(__FP_FAST_FMA))",
                f'#pragma message("sdflang: GCC in a GNU mode fuses multiplies and adds, which changes the values of '
                f'{e} in the last bits: compile with -std=c99, -std=c++17 (ISO modes) or -ffp-contract=off")',
                "#endif", "#endif", ""]

    def prelude(self) -> str:
        return self.d.prelude

    def kernels(self) -> list[str]:
        """What a target adds after the grid function (CUDA: its __global__ kernels)."""
        return []

    def unroll_pragma(self, cells: int) -> list[str]:
        return ["#if defined(__GNUC__)", f"#pragma GCC unroll {cells}", "#endif"]

    def render_file(self, body: list[str]) -> str:
        R, N = self.real, self.names()
        out = self._warnings_push() + self._bits_check() + self._c_contract_push()
        out += [self.prelude().rstrip(), ""]
        out += [f"typedef struct {N['params']} {{"] + self.struct_fields() + [f"}} {N['params']};", ""]
        out += [f"{self.function_qualifier}{N['params']} {N['defaults']}(void) {{",
                f"    {N['params']} params = {{ {self.defaults_initializer()} }};", "    return params;", "}", ""]
        out += self._param_table()
        out += [f"{self.function_qualifier}{R} {N['eval']}({R} px, {R} py, {R} pz, const {N['params']} *params) {{",
                "    (void)px; (void)py; (void)pz; (void)params;"] + body + ["}", ""]
        out += self.bound_functions()
        out += ["/* Evaluates the grid origin + spacing * (i, j, k) into values[(k * ny + j) * nx + i]: no points",
                " * array, an inner loop over i that compilers vectorize, rows in parallel under OpenMP (spec/abi.md). */",
                "#if defined(__GNUC__) && !defined(__clang__) && !defined(__INTEL_COMPILER)",
                "/* GCC's partial redundancy elimination would specialize the loop on the constant arms of selects",
                " * (saturating conversions, clamps) and so keep it from vectorizing. */",
                "__attribute__((optimize(\"no-tree-pre\")))",
                "#endif",
                f"static inline void {N['grid']}({R} *values, const {N['params']} *params, {R} ox, {R} oy, {R} oz,",
                f"                               {R} sx, {R} sy, {R} sz, long nx, long ny, long nz) {{",
                f"    const {N['params']} local = *params;  /* no aliasing with values: invariants leave the loop */",
                "#ifdef _OPENMP",
                "#pragma omp parallel for collapse(2) schedule(static)",
                "#endif",
                "    for (long k = 0; k < nz; ++k) {",
                "        for (long j = 0; j < ny; ++j) {",
                f"            {R} *row = values + (k * ny + j) * nx;",
                f"            const {R} py = oy + sy * ({R})j, pz = oz + sz * ({R})k;"]
        prefix, point, result = self.grid_body(3)
        leaves = [self.g.nodes[n] for n in self.g.reachable([self.entry.root])]
        used = {n.attr for n in leaves if n.op is Op.POINT}
        unused = [f"(void)p{'xyz'[a]};" for a in (1, 2) if a not in used]
        if not any(n.op is Op.PARAM for n in leaves):
            unused.insert(0, "(void)local;")
        out += (["            " + " ".join(unused)] if unused else [])
        out += ["            /* the row prefix: what does not depend on px, once per row */"] if prefix else []
        out += prefix
        out += ["            /* an int index (int to float converts in one vector instruction); rows of 2^31 points",
                "             * or more end in the loop after it */",
                "            const int32_t n32 = nx < 2147483647L ? (int32_t)nx : 2147483647;",
                "            for (int32_t i = 0; i < n32; ++i) {", f"                const {R} px = ox + sx * ({R})i;"]
        out += [] if 0 in used else ["                (void)px;"]
        out += point + [f"                row[i] = {result};", "            }",
                        "            for (long i = n32; i < nx; ++i) {",
                        f"                row[i] = {N['eval']}(ox + sx * ({R})i, py, pz, &local);",
                        "            }", "        }", "    }", "}", ""]
        out += self.kernels()
        out += ["#if defined(__clang__) && __clang_major__ >= 13", "#pragma float_control(pop)", "#endif"]
        out += ["#if defined(__GNUC__)", "#pragma GCC diagnostic pop", "#endif"]
        return self._guarded(out, "H")

    def _c_contract_push(self) -> list[str]:
        """The C header's floating-point contraction setting under Clang, for the header's own code
        (popped at its end): Clang fuses multiplies and adds within statements by default, which
        would change `fast`'s bits. GCC does not contract in ISO modes (-std=c99) and gets no
        pragma: a function under `#pragma GCC optimize` is not inlined into callers without it, so
        a user's loop around the entry would no longer vectorize (spec/abi.md, "Math modes")."""
        if self.contracts():
            return ["/* --math native: fused multiplies and adds allowed (Clang here; GCC with -ffp-contract=fast) */",
                    "#if defined(__clang__) && __clang_major__ >= 13", "#pragma float_control(push)",
                    "#pragma clang fp contract(fast)", "#endif", ""]
        return ["/* evaluated as written: no fused multiplies and adds (Clang here; GCC in ISO modes, -std=c99) */",
                "#if defined(__clang__) && __clang_major__ >= 13", "#pragma float_control(push)",
                "#pragma STDC FP_CONTRACT OFF", "#endif", ""]

