"""The OpenCL C 1.2 target: the entry, its params struct, a points kernel, the grid kernel
``P_grid`` (one point per work-item) and, in float, ``P_gridv`` (128 points of a row per
work-item in 16-lane values) (spec/abi.md, "Grids").

The C-like walk is backends/emitter.py's; this file says how OpenCL declares and assembles: the
unroll pragma, the contraction pragma, the double-precision extension, the kernels.
"""

from __future__ import annotations

from sdflang.ir import Op

from .dialects import opencl_dialect
from .emitter import GRIDV_RUN, VECTOR_WIDTH, CLikeRenderer


class OpenCLRenderer(CLikeRenderer):
    target = "opencl"
    dialect = staticmethod(opencl_dialect)
    unit_name = "OpenCL program"

    def header_kind(self) -> str:
        return "OpenCL C 1.2"

    def interface(self, more: str = ".") -> list[str]:
        kernels = "{kernel}, {kernel}_soa, {kernel}4, {grid}".format(**self.names()) + ("" if self.opts.double else ", {grid}v".format(**self.names()))
        lanes = "" if self.opts.double else ", {eval}v()".format(**self.names())
        return super().interface(f"{lanes}; kernels {kernels}.")

    def unroll_pragma(self, cells: int) -> list[str]:
        return ["#pragma unroll"]

    def param_grad_qualifier(self) -> str:
        return "SDF_INLINE "

    def render_file(self, body: list[str]) -> str:
        from .dialects import opencl_real_prelude

        R, N = self.real, self.names()
        out = ["#pragma OPENCL EXTENSION cl_khr_fp64 : enable"] if self.opts.double else []
        out += [f"#pragma OPENCL FP_CONTRACT {'ON' if self.contracts() else 'OFF'}", "", self.d.prelude.rstrip(), "",
                opencl_real_prelude(self.opts.double).rstrip(), ""]
        out += ["typedef struct {"] + self.struct_fields() + [f"}} {N['params']};", ""]
        out += self.param_table_comment()
        out += [f"{N['params']} {N['defaults']}(void) {{", f"    {N['params']} params = {{ {self.defaults_initializer()} }};",
                "    return params;", "}", ""]
        out += [f"SDF_INLINE {R} {N['eval']}({R} px, {R} py, {R} pz, const {N['params']} *params) {{"] + body + ["}", ""]
        out += self.bound_functions()
        out += self._points_kernels()
        out += ["/* Evaluates the grid origin + spacing * (i, j, k), one work-item each (global size nx, ny, nz),",
                " * into values[(k * ny + j) * nx + i]: no points buffer. */",
                f"__kernel void {N['grid']}(__global {R} *values, const {N['params']} params, const {R} ox, const {R} oy,",
                f"                          const {R} oz, const {R} sx, const {R} sy, const {R} sz, const uint nx,",
                "                          const uint ny, const uint nz) {",
                "    const uint i = (uint)get_global_id(0), j = (uint)get_global_id(1), k = (uint)get_global_id(2);",
                "    if (i >= nx || j >= ny || k >= nz) {", "        return;", "    }",
                f"    values[((size_t)k * ny + j) * nx + i] = {N['eval']}(ox + sx * ({R})i, oy + sy * ({R})j, oz + sz * ({R})k, &params);",
                "}", ""]
        if not self.opts.double:
            out += self._render_gridv()
        return self._guarded(out[:-1] if out[-1] == "" else out, "CL")

    def _points_kernels(self) -> list[str]:
        """The points kernels, one point per work-item, each returning where i >= n (so a global
        size rounded up to a work-group multiple is safe): points interleaved x, y, z (stride
        3), as three arrays (x[], y[], z[]: the fastest on CPUs, coalesced on GPUs), or as
        4-vectors (w ignored)."""
        R, N = self.real, self.names()
        tail = f"__global {R} *values, const {N['params']} params, const uint n) {{"
        guard = ["    const uint i = (uint)get_global_id(0);", "    if (i >= n) {", "        return;", "    }"]
        return (["/* Evaluates n points (x, y, z interleaved: points[3 i], points[3 i + 1], points[3 i + 2]) into n values. */",
                 f"__kernel void {N['kernel']}(__global const {R} *points, __global {R} *values,",
                 f"                         const {N['params']} params, const uint n) {{", *guard,
                 f"    values[i] = {N['eval']}(points[3 * i], points[3 * i + 1], points[3 * i + 2], &params);", "}", "",
                 "/* Evaluates n points given as three arrays (x[i], y[i], z[i]) into n values. */",
                 f"__kernel void {N['kernel']}_soa(__global const {R} *x, __global const {R} *y, __global const {R} *z,",
                 f"                             {tail}", *guard,
                 f"    values[i] = {N['eval']}(x[i], y[i], z[i], &params);", "}", "",
                 f"/* Evaluates n points given as {R}4 (x, y, z; w ignored) into n values. */",
                 f"__kernel void {N['kernel']}4(__global const {R}4 *points,",
                 f"                          {tail}", *guard,
                 f"    const {R}4 q = points[i];",
                 f"    values[i] = {N['eval']}(q.x, q.y, q.z, &params);", "}", ""])

    def _point_axes(self) -> set[int]:
        """The point coordinates the entry reads (0 x, 1 y, 2 z)."""
        return {self.g.nodes[n].attr for n in self.g.reachable([self.entry.root]) if self.g.nodes[n].op is Op.POINT}

    def _render_evalv(self) -> list[str]:
        """P_evalv: P_eval at 16 points at once, every node that depends on the point in 16-lane
        values and the rest (what depends on the params only, per-cell arrays included) once per
        call: P_eval's bits in every lane (spec/abi.md, "P_evalv"). The CPU tracer's packets call it."""
        N = self.names()
        prefix, point, result = self.grid_body(1, lanes=True, axes=frozenset({0, 1, 2}), param_base="params->")
        used = self._point_axes()
        unused = [f"(void)p{'xyz'[a]};" for a in range(3) if a not in used]
        out = [f"/* {N['eval']} at 16 points (px[l], py[l], pz[l]) in 16-lane values: {N['eval']}'s value in every lane, bit",
               " * for bit. */",
               f"SDF_INLINE sdfv_float {N['eval']}v(sdfv_float px, sdfv_float py, sdfv_float pz, const {N['params']} *params) {{",
               "    (void)params;" + "".join(" " + u for u in unused)]
        out += prefix
        out += [line[4:] if line.startswith("        ") else line for line in point]
        return out + [f"    return {result};", "}", ""]

    def _render_gridv(self) -> list[str]:
        """The OpenCL P_gridv kernel: P_grid's grid with GRIDV_RUN consecutive points along x per
        work-item, the row prefix once and the rest in 16-lane values (float only; spec/abi.md,
        "Grids")."""
        from .dialects import read_prelude

        N, W, run = self.names(), VECTOR_WIDTH, GRIDV_RUN
        prefix, point, result = self.grid_body(1, lanes=True)
        used = self._point_axes()
        unused = " ".join(f"(void)p{'xyz'[a]};" for a in (1, 2) if a not in used)
        lane_ids = ", ".join(f"{i}u" for i in range(W))
        # Clang warns that 16-lane arguments "change the ABI" on CPUs without AVX-512 (-Wpsabi): a
        # concern for calls between separately compiled files, which one OpenCL program never makes.
        out = ["#if defined(__clang__)", "#pragma clang diagnostic push", '#pragma clang diagnostic ignored "-Wpsabi"',
               "#endif", read_prelude("opencl/prelude_vec.cl").rstrip(), ""]
        out += self._render_evalv()
        out += [f"/* The grid of {N['grid']}, {run} consecutive points along x per work-item (global size",
               f" * (ceil(nx / {run}), ny, nz)): what does not depend on x once, the rest {W} points at a time in",
               f" * {W}-lane values, vectorized by construction (CPU compilers do not always vectorize",
               f" * across work-items). The values are {N['grid']}'s bit for bit. */",
               f"__kernel void {N['grid']}v(__global float *values, const {N['params']} params, const float ox, const float oy,",
               "                           const float oz, const float sx, const float sy, const float sz, const uint nx,",
               "                           const uint ny, const uint nz) {",
               f"    const uint start = (uint)get_global_id(0) * {run}u, j = (uint)get_global_id(1), k = (uint)get_global_id(2);",
               "    if (start >= nx || j >= ny || k >= nz) {", "        return;", "    }",
               "    const float py = oy + sy * (float)j, pz = oz + sz * (float)k;",
               "    (void)params;" + (" " + unused if unused else "")]
        out += ["    /* what does not depend on px */"] if prefix else []
        out += prefix
        out += [f"    const uint end = nx - start > {run}u ? start + {run}u : nx;",
                "    __global float *row = values + ((size_t)k * ny + j) * nx;",
                f"    for (uint i0 = start; i0 < end; i0 += {W}u) {{",
                f"        const sdfv_float px = ox + sx * convert_float{W}((uint{W})(i0) + (uint{W})({lane_ids}));"]
        out += [] if 0 in used else ["        (void)px;"]
        out += point
        out += [f"        const sdfv_float v = {result};",
                f"        if (end - i0 >= {W}u) {{", "            vstore16(v, 0, row + i0);", "        } else {",
                f"            float tail[{W}];", "            vstore16(v, 0, tail);",
                "            for (uint l = 0; l < end - i0; ++l) {", "                row[i0 + l] = tail[l];", "            }",
                "        }", "    }", "}", "#if defined(__clang__)", "#pragma clang diagnostic pop", "#endif", ""]
        return out
