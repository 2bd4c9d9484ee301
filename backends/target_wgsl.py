"""The WGSL target (WebGPU): float only: the entry, a params struct, the bound and a storage-buffer
compute kernel (spec/abi.md, "WGSL hosts").

The C-like walk is backends/emitter.py's; WGSL declares with `let` and `var` (types after the
name), has `select(f, t, c)` for `?:`, pointers for out-parameters and no preprocessor. The
bound's code is GLSL's (backends/bound.py with GLSL's spellings), whose few statement forms
(declarations, loops, `mix(x, y, bool)`, `bvecN`) `wgsl_statement` rewrites.
"""

from __future__ import annotations

import re

from sdflang.checker import ParamInfo
from sdflang.diagnostics import error
from sdflang.ir import Ty
from sdflang.types import Type

from .dialects import wgsl_dialect
from .emitter import CLikeRenderer, Options, float_literal, symbol
from .target_glsl import GLSLRenderer, std140_offsets

_TYPES = {Type.FLOAT: "f32", Type.VEC2: "vec2<f32>", Type.VEC3: "vec3<f32>", Type.MAT3: "mat3x3<f32>"}
_DECL = re.compile(r"^(\s*)(?:float|f32|int|i32|uint|u32|bool) (\w+) = (.*);(\s*//.*)?$")
_DECL_TYPE = {"float": "f32", "f32": "f32", "int": "i32", "i32": "i32", "uint": "u32", "u32": "u32", "bool": "bool"}
_FOR = re.compile(r"^(\s*)for \((?:int|i32) (\w+) = (.*?); (.*?); \+\+(\w+)\) \{$")


def wgsl_statement(line: str) -> str:
    """One line of the bound's GLSL-spelled code in WGSL."""
    m = _DECL.match(line)
    if m:
        kind = re.match(r"\s*(\w+)", line).group(1)
        line = f"{m.group(1)}var {m.group(2)}: {_DECL_TYPE[kind]} = {m.group(3)};{m.group(4) or ''}"
    m = _FOR.match(line)
    if m:
        line = f"{m.group(1)}for (var {m.group(2)}: i32 = {m.group(3)}; {m.group(4)}; {m.group(5)}++) {{"
    line = re.sub(r"\bmix\(", "select(", line)  # mix(x, y, bool) is GLSL's select(x, y, bool)
    line = re.sub(r"\bbvec([234])\(", r"vec\1<bool>(", line)
    return re.sub(r"\bfloat\(", "f32(", line)


class WGSLRenderer(CLikeRenderer):
    target = "wgsl"
    dialect = staticmethod(wgsl_dialect)
    glsl = True  # the bound's code in GLSL's spellings, rewritten by wgsl_statement
    reciprocal_division = False

    def check_options(self, opts: Options) -> None:
        if opts.double:
            raise error("--double is not available for WGSL: its output is float only (WGSL has no f64)")

    def header_kind(self) -> str:
        return "WGSL (WebGPU)"

    def interface(self, more: str = ".") -> list[str]:
        return super().interface("; {sdf}(p) and the compute kernel {kernel} over".format(**self.names())) + [
            "the bindings {u}, {points} and {values} of @group(0).".format(**self.names())]

    def names(self) -> dict[str, str]:
        return {**super().names(), "points": symbol(self.prefix, "points"), "values": symbol(self.prefix, "values")}

    # GLSL's: `//` comments, the point as p.x, params as params.f, params.v.x, params.m[col][row]
    header_lines = GLSLRenderer.header_lines
    _comment = GLSLRenderer._comment
    point = GLSLRenderer.point
    param_access = GLSLRenderer.param_access

    def declare(self, ty: Ty, type_name: str, name: str, init: str, mutable: bool = False) -> str:
        return f"{'var' if mutable else 'let'} {name}: {type_name} = {init};"

    def ternary(self, cond: str, a: str, b: str) -> str:
        return f"select({b}, {a}, {cond})"

    def loop_header(self, k: str, count: int) -> str:
        return f"for (var {k}: i32 = 0; {k} < {count}; {k}++) {{"

    def _sincos(self, pair: tuple[int, int], out: list[str], pad: str) -> None:
        s, c = pair
        arg = self.expr[self.g.nodes[s].args[0]]
        out.append(f"{pad}var v{s}: f32;")
        out.append(f"{pad}var v{c}: f32;")
        out.append(f"{pad}sdf_fast_sincos({arg}, &v{s}, &v{c});")
        self.expr[s], self.expr[c] = f"v{s}", f"v{c}"

    def field_decl(self, p: ParamInfo, f: str) -> tuple[str, str]:
        return f"{f}: {_TYPES[p.type]},", ""

    def struct_fields(self) -> list[str]:
        if not self.p.params:
            return [f"    sdf_unused_: i32,  {self._comment('this entry has no params')}"]
        return super().struct_fields()

    def default_value(self, p: ParamInfo, lits: list[str]) -> str:
        if p.type is Type.FLOAT:
            return lits[0]
        if p.type is Type.MAT3:  # the constructor takes columns
            cols = [lits[r * 3 + c] for c in range(3) for r in range(3)]
            return f"mat3x3<f32>({', '.join(cols)})"
        return f"{_TYPES[p.type]}({', '.join(lits)})"

    def param_rows(self, offsets: bool = True) -> list[dict]:
        """The rows with each field's offset in the uniform buffer (WGSL's uniform layout: a vec3
        aligns to 16, a mat3x3 is three columns of 16 bytes, std140's)."""
        rows = super().param_rows(offsets=False)
        for row, at in zip(rows, std140_offsets(self.p.params)[0]):
            row["offset"] = at
        return rows

    def param_grad_signature(self, n: int) -> tuple[list[str], str, list[str]]:
        N = self.names()
        return ([f"fn {N['param_grad']}(p: vec3<f32>, params: {N['params']}) -> array<f32, {n}> {{",
                 f"    var result: array<f32, {n}>;"], "result[{0}] = {1};", ["    return result;", "}"])

    def bound_functions(self) -> list[str]:
        N, zero = self.names(), float_literal(0.0, self.d, False)
        doc, norm_doc = self.bound_docs()
        out = doc + [f"fn {N['lipschitz']}(params: {N['params']}) -> f32 {{"]
        out += [wgsl_statement(line) for line in self.bound_body()] + ["}", ""]
        out += norm_doc + [f"fn {N['normalized']}(p: vec3<f32>, params: {N['params']}) -> f32 {{",
                           f"    let L = {N['lipschitz']}(params);",
                           f"    let d = {N['eval']}(p, params);",
                           f"    return select(d, d / L, L > {zero});", "}", ""]
        if self.has_box():
            from .box import box_code, box_lines

            b, res = box_code(self, ["lo.x", "lo.y", "lo.z"], ["hi.x", "hi.y", "hi.z"])
            out += self.box_doc() + [f"fn {N['box']}(lo: vec3<f32>, hi: vec3<f32>, params: {N['params']}) -> vec3<f32> {{"]
            lines = box_lines(b, [f"    return vec3<f32>({', '.join(res)});"])
            out += [wgsl_statement(line) for line in lines[:-1]] + lines[-1:] + ["}", ""]
        if self.opts.param_grad:
            out += self.param_grad_function()
        return out

    def render_file(self, body: list[str]) -> str:
        N = self.names()
        size = std140_offsets(self.p.params)[1]
        out = self.header() + ["", self.d.prelude.rstrip(), ""]
        out += [f"struct {N['params']} {{"] + self.struct_fields() + ["}", ""]
        out += self.param_table_comment(offsets=True)
        out += [f"fn {N['defaults']}() -> {N['params']} {{", f"    return {N['params']}({self.defaults_initializer()});",
                "}", ""]
        out += [f"fn {N['eval']}(p: vec3<f32>, params: {N['params']}) -> f32 {{"] + body + ["}", ""]
        out += self.bound_functions()
        out += [self._comment(f"The kernel's bindings: the params ({size} bytes, the table's offsets), the points"),
                self._comment("(x, y, z interleaved: stride 3) and one value per point."),
                f"@group(0) @binding(0) var<uniform> {N['u']}: {N['params']};",
                f"@group(0) @binding(1) var<storage, read> {N['points']}: array<f32>;",
                f"@group(0) @binding(2) var<storage, read_write> {N['values']}: array<f32>;", "",
                f"fn {N['sdf']}(p: vec3<f32>) -> f32 {{", f"    return {N['eval']}(p, {N['u']});", "}", "",
                self._comment(f"values[i] = {N['eval']}(point i) for i = x + 64 y (workgroups along x) below arrayLength(values):"),
                self._comment("dispatch (ceil(n / 64), 1), or beyond 65535 workgroups (65535, ceil(n / (64 * 65535))); "
                              "rounded up is safe."),
                "@compute @workgroup_size(64)",
                f"fn {N['kernel']}(@builtin(global_invocation_id) id: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {{",
                "    let i = id.x + id.y * groups.x * 64u;",
                f"    if (i >= arrayLength(&{N['values']})) {{", "        return;", "    }",
                f"    let q = vec3<f32>({N['points']}[3u * i], {N['points']}[3u * i + 1u], {N['points']}[3u * i + 2u]);",
                f"    {N['values']}[i] = {N['eval']}(q, {N['u']});", "}", ""]
        return "\n".join(out)
