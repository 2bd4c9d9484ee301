"""The GLSL target: ``#version 450 core`` or ``#version 300 es`` (WebGL2), float only: the
entry, a params struct and a uniform of it, the bound (spec/abi.md).

The C-like walk is backends/emitter.py's; this file says how GLSL differs: vectors and
matrices for params (a mat3 is indexed [column][row] and constructed from columns), `precise`
float variables, out-parameters for sincos, `//` comments, no reciprocal divisions under
``--math native`` (GLSL's native is its precise), and the file.
"""

from __future__ import annotations

from sdflang.checker import ParamInfo
from sdflang.diagnostics import error
from sdflang.ir import Ty
from sdflang.tables import GLSL_MODES, GLSL_VERSIONS
from sdflang.types import Type

from .dialects import glsl_dialect
from .emitter import CLikeRenderer, Options, float_literal


class GLSLRenderer(CLikeRenderer):
    target = "glsl"
    dialect = staticmethod(glsl_dialect)
    glsl = True
    sincos_ref = ""
    reciprocal_division = False

    def check_options(self, opts: Options) -> None:
        if opts.double:
            raise error("--double is not available for GLSL: its output is float only (GLSL ES has no double)")
        if opts.glsl_version not in GLSL_VERSIONS:
            raise error(f"--glsl-version '{opts.glsl_version}': choose 450 or 300es")
        if opts.glsl_mode not in GLSL_MODES:
            raise error(f"--glsl-mode '{opts.glsl_mode}': choose one of {', '.join(GLSL_MODES)}")

    @property
    def include(self) -> bool:
        """--glsl-mode include: no #version, no precision and no uniform; the host has its own."""
        return self.opts.glsl_mode == "include"

    def header_kind(self) -> str:
        if self.include:
            return "GLSL to include after a host's #version (4.50 or 3.00 es)"
        return f"GLSL {self.opts.glsl_version}"

    def interface(self, more: str = ".") -> list[str]:
        if self.include:
            return super().interface("; no uniform: pass your own {params} to them.".format(**self.names()))
        return super().interface("; the uniform {u} and {sdf}(p), the entry at it.".format(**self.names()))

    def header_lines(self, text: list[str]) -> list[str]:
        return ["// " + t for t in text]

    def _comment(self, text: str) -> str:
        return f"// {text}"

    def point(self, axis: int) -> str:
        return f"p.{'xyz'[axis]}"

    def var_qualifier(self, ty: Ty) -> str:
        """Float variables are `precise` where the version has it (SDF_PRECISE, from the prelude:
        4.00 and later), so drivers compute them as written, without fusing multiplies and adds
        (spec/abi.md, "Math modes")."""
        return "SDF_PRECISE " if ty is Ty.F else ""

    def const_qualifier(self, ty: Ty) -> str:
        return self.var_qualifier(ty)

    def param_access(self, name: str, k: int) -> str:
        info = self.p.param(name)
        f = self.fields[name]
        if info.type is Type.FLOAT:
            return f"params.{f}"
        if info.type is Type.MAT3:
            return f"params.{f}[{k % 3}][{k // 3}]"  # GLSL matrices are indexed [column][row]
        return f"params.{f}.{'xyz'[k]}"

    def field_decl(self, p: ParamInfo, f: str) -> tuple[str, str]:
        return f"{p.type} {f};", ""

    def default_value(self, p: ParamInfo, lits: list[str]) -> str:
        if p.type is Type.FLOAT:
            return lits[0]
        if p.type is Type.MAT3:  # the GLSL constructor takes columns
            cols = [lits[r * 3 + c] for c in range(3) for r in range(3)]
            return f"mat3({', '.join(cols)})"
        return f"{p.type}({', '.join(lits)})"

    def bound_functions(self) -> list[str]:
        N, zero = self.names(), float_literal(0.0, self.d, self.opts.double)
        doc, norm_doc = self.bound_docs()
        sig = f"float {N['lipschitz']}({N['params']} params)"
        out = doc + [sig + " {"] + self.bound_body() + ["}", ""]
        out += norm_doc + [f"float {N['normalized']}(vec3 p, {N['params']} params) {{",
                           f"    float L = {N['lipschitz']}(params);",
                           f"    float d = {N['eval']}(p, params);",
                           f"    return L > {zero} ? d / L : d;", "}", ""]
        return out

    def render_file(self, body: list[str]) -> str:
        N = self.names()
        version = [] if self.include else ["#version 450 core"] if self.opts.glsl_version == "450" else [
            "#version 300 es", "precision highp float;", "precision highp int;"]
        out = version + self.header() + ["", self.d.prelude.rstrip(), ""]
        out += [f"struct {N['params']} {{"] + self.struct_fields() + ["};", ""]
        out += self.param_table_comment(offsets=False)
        out += [f"{N['params']} {N['defaults']}() {{", f"    return {N['params']}({self.defaults_initializer()});", "}", ""]
        out += [] if self.include else [f"uniform {N['params']} {N['u']};", ""]
        out += [f"float {N['eval']}(vec3 p, {N['params']} params) {{"] + body + ["}", ""]
        out += self.bound_functions()
        if not self.include:
            out += [f"float {N['sdf']}(vec3 p) {{", f"    return {N['eval']}(p, {N['u']});", "}", ""]
        return "\n".join(out)
