"""Running the generated ``P_box`` (backends/box.py) on arrays of boxes: C by the system compiler and
ctypes, OpenCL by pyopencl, GLSL as a compute shader by moderngl, WGSL by wgpu; the tests check it
against the reference evaluator's values and slopes at points sampled in each box."""

from __future__ import annotations

import ctypes

import numpy as np

from sdflang.program import Program

from .emitter import Options, default_prefix, emit, symbol
from .runners import (
    DEFAULT_MATH,
    build_opencl,
    c_flags,
    compile_c_source,
    flat_params,
    gl_context,
    opencl_context,
    set_uniforms,
)

BOX_BACKENDS = ("c", "opencl", "glsl", "wgsl")

_GLSL_MAIN = """
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer SdfBoxes {{ float sdf_boxes[]; }};
layout(std430, binding = 1) writeonly buffer SdfOut {{ float sdf_out[]; }};
uniform uint sdf_count;
void main() {{
    uint i = gl_GlobalInvocationID.x;
    if (i >= sdf_count) {{
        return;
    }}
    vec3 r = {box}(vec3(sdf_boxes[6u * i], sdf_boxes[6u * i + 1u], sdf_boxes[6u * i + 2u]),
                   vec3(sdf_boxes[6u * i + 3u], sdf_boxes[6u * i + 4u], sdf_boxes[6u * i + 5u]), {u});
    sdf_out[3u * i] = r.x;
    sdf_out[3u * i + 1u] = r.y;
    sdf_out[3u * i + 2u] = r.z;
}}
"""

_LIBS: dict = {}


def run_box(backend: str, program: Program, entry: str | None, boxes, values: dict, double: bool = False,
            math: str = DEFAULT_MATH) -> np.ndarray:
    """P_box over each box (rows lo.x, lo.y, lo.z, hi.x, hi.y, hi.z) at the params ``values`` (flat
    tuples per param): rows (fmin, fmax, Lmax)."""
    e = program.entry(entry)
    prefix = default_prefix(e.name)
    dtype = np.float64 if double else np.float32
    b = np.ascontiguousarray(np.asarray(boxes).reshape(-1, 6), dtype=dtype)
    out = np.empty((len(b), 3), dtype=dtype)
    if backend == "c":
        key = ("c", id(program), e.name, double, math)
        if key not in _LIBS:
            real = "double" if double else "float"
            P = symbol(prefix, "params")
            src = emit(program, e.name, Options("c", double=double, math=math)) + (
                f"\nvoid sdf_boxes(const {real} *b, {real} *out, long n, const {P} *params);\n"
                f"void sdf_boxes(const {real} *b, {real} *out, long n, const {P} *params) {{\n"
                f"    for (long i = 0; i < n; ++i) {{\n"
                f"        {symbol(prefix, 'box')}(b[6 * i], b[6 * i + 1], b[6 * i + 2], b[6 * i + 3], b[6 * i + 4], "
                f"b[6 * i + 5], params, out + 3 * i);\n    }}\n}}\n")
            # -O0 under the default math (the same arithmetic: no flag here changes it): a big P_box,
            # the rock piles', takes GCC 1 s to compile at -O0, 7 s at -O1
            flags = c_flags(math) if math == "native" else tuple("-O0" if f == "-O1" else f for f in c_flags(math))
            _LIBS[key] = compile_c_source(src, flags).sdf_boxes
        fn = _LIBS[key]
        struct = flat_params(program, values, dtype)
        ptr = ctypes.c_void_p
        fn.argtypes, fn.restype = [ptr, ptr, ctypes.c_long, ptr], None
        fn(b.ctypes.data, out.ctypes.data, len(b), struct.ctypes.data)
        return out
    if backend == "opencl":
        import pyopencl as cl

        ctx, queue = opencl_context()
        key = ("opencl", id(program), e.name, double, math)
        if key not in _LIBS:
            real = "double" if double else "float"
            src = emit(program, e.name, Options("opencl", double=double, math=math)) + (
                f"__kernel void sdf_box_kernel(__global const {real} *b, __global {real} *out,\n"
                f"    const {symbol(prefix, 'params')} params, const uint n) {{\n"
                f"    const uint i = (uint)get_global_id(0);\n    if (i >= n) {{ return; }}\n"
                f"    {real} r[3];\n"
                f"    {symbol(prefix, 'box')}(b[6 * i], b[6 * i + 1], b[6 * i + 2], b[6 * i + 3], b[6 * i + 4], b[6 * i + 5], "
                f"&params, r);\n"
                f"    out[3 * i] = r[0]; out[3 * i + 1] = r[1]; out[3 * i + 2] = r[2];\n}}\n")
            _LIBS[key] = cl.Kernel(build_opencl(src), "sdf_box_kernel")
        if len(b) == 0:
            return out
        mf = cl.mem_flags
        bbuf = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=b)
        obuf = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
        struct = flat_params(program, values, dtype) if program.params else np.zeros(1, dtype=np.int32)
        _LIBS[key].set_args(bbuf, obuf, struct.tobytes(), np.uint32(len(b)))
        cl.enqueue_nd_range_kernel(queue, _LIBS[key], (len(b),), None)
        cl.enqueue_copy(queue, out, obuf)
        queue.finish()
        return out
    if backend == "glsl":
        if double:
            raise ValueError("GLSL is float only")
        ctx = gl_context()
        key = ("glsl", id(program), e.name, math)
        if key not in _LIBS:
            src = emit(program, e.name, Options("glsl", glsl_version="450", math=math)) + _GLSL_MAIN.format(
                box=symbol(prefix, "box"), u=symbol(prefix, "u"))
            _LIBS[key] = ctx.compute_shader(src)
        shader = _LIBS[key]
        if len(b) == 0:
            return out
        set_uniforms(shader, program, prefix, values)
        shader["sdf_count"].value = len(b)
        bbuf, obuf = ctx.buffer(b.tobytes()), ctx.buffer(reserve=out.nbytes)
        bbuf.bind_to_storage_buffer(0)
        obuf.bind_to_storage_buffer(1)
        shader.run(group_x=(len(b) + 63) // 64)
        ctx.finish()
        out[:] = np.frombuffer(obuf.read(), dtype=np.float32).reshape(-1, 3)
        bbuf.release()
        obuf.release()
        return out
    if backend == "wgsl":
        from .runner_wgsl import run_wgsl_kernel

        if double:
            raise ValueError("WGSL is float only")
        if len(b) == 0:
            return out
        pts, vals = symbol(prefix, "points"), symbol(prefix, "values")
        src = emit(program, e.name, Options("wgsl", math=math)) + (
            "\n@compute @workgroup_size(64)\nfn sdf_boxes(@builtin(global_invocation_id) id: vec3<u32>, "
            "@builtin(num_workgroups) groups: vec3<u32>) {\n"
            f"    let i = id.x + id.y * groups.x * 64u;\n    if (3u * i >= arrayLength(&{vals})) {{\n        return;\n    }}\n"
            f"    let r = {symbol(prefix, 'box')}(vec3<f32>({pts}[6u * i], {pts}[6u * i + 1u], {pts}[6u * i + 2u]), "
            f"vec3<f32>({pts}[6u * i + 3u], {pts}[6u * i + 4u], {pts}[6u * i + 5u]), {symbol(prefix, 'u')});\n"
            f"    {vals}[3u * i] = r.x;\n    {vals}[3u * i + 1u] = r.y;\n    {vals}[3u * i + 2u] = r.z;\n}}\n")
        return run_wgsl_kernel(program, values, src, "sdf_boxes", b, len(b), 3).reshape(-1, 3)
    raise ValueError(f"no P_box runner for {backend!r}")
