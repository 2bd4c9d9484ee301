"""The GLSL target: ``#version 450 core`` or ``#version 300 es`` (WebGL2), float only: the
entry, a params struct and a uniform of it, the bound (spec/abi.md).

The C-like walk is backends/emitter.py's; this file says how GLSL differs: vectors and
matrices for params (a mat3 is indexed [column][row] and constructed from columns), `precise`
float variables, out-parameters for sincos, `//` comments, no reciprocal divisions under
``--math native`` (GLSL's native is its precise), and the file in each host mode (--glsl-mode):
standalone, include (no #version, no uniform), shadertoy (params as constants and a mainImage
sphere tracer, glsl/shadertoy.glsl) and vulkan (a std140 uniform block or push constants).
"""

from __future__ import annotations

import math

import numpy as np

from sdflang.checker import ParamInfo
from sdflang.diagnostics import error
from sdflang.ir import Ty
from sdflang.tables import GLSL_MODES, GLSL_VERSIONS
from sdflang.types import Type

from .dialects import glsl_dialect, read_prelude
from .emitter import CLikeRenderer, Options, float_literal, symbol

_STD140 = {Type.FLOAT: (4, 4), Type.VEC2: (8, 8), Type.VEC3: (16, 12), Type.MAT3: (16, 48)}  # (align, size)


def std140_offsets(params: list[ParamInfo]) -> tuple[list[int], int]:
    """The byte offset of each param's field in a std140 block's struct, and the struct's size: a
    float aligns to 4, a vec2 to 8, a vec3 to 16 (12 bytes), a mat3 is three columns of 16 bytes;
    the struct's size rounds up to 16 (GLSL 4.50, 7.6.2.2)."""
    at, out = 0, []
    for p in params:
        align, size = _STD140[p.type]
        at = -(-at // align) * align
        out.append(at)
        at += size
    return out, max(16, -(-at // 16) * 16)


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
        vk = (opts.glsl_set, opts.glsl_binding, opts.glsl_push_constants) != (0, 0, False)
        if vk and opts.glsl_mode != "vulkan":
            raise error("--glsl-set, --glsl-binding, --glsl-push-constants: only with --glsl-mode vulkan")
        if opts.glsl_mode == "vulkan" and opts.glsl_version != "450":
            raise error("--glsl-mode vulkan: Vulkan GLSL is #version 450 (leave out --glsl-version)")
        if opts.glsl_push_constants and (opts.glsl_set, opts.glsl_binding) != (0, 0):
            raise error("--glsl-push-constants: push constants have no set or binding")
        for name, v in (("--glsl-set", opts.glsl_set), ("--glsl-binding", opts.glsl_binding)):
            if not 0 <= v <= 65535:
                raise error(f"{name} {v}: choose from 0 to 65535")

    @property
    def include(self) -> bool:
        """--glsl-mode include: no #version, no precision and no uniform; the host has its own."""
        return self.opts.glsl_mode == "include"

    @property
    def mode(self) -> str:
        return self.opts.glsl_mode

    def header_kind(self) -> str:
        if self.include:
            return "GLSL to include after a host's #version (4.50 or 3.00 es)"
        if self.mode == "shadertoy":
            return "GLSL ES 3.00 for Shadertoy (paste into an Image tab)"
        if self.mode == "vulkan":
            return "Vulkan GLSL 450 (glslangValidator -V)"
        return f"GLSL {self.opts.glsl_version}"

    def interface(self, more: str = ".") -> list[str]:
        N = self.names()
        if self.include:
            return super().interface("; no uniform: pass your own {params} to them.".format(**N))
        if self.mode == "shadertoy":
            return super().interface("; the constants {u} (the defaults) and {L}, {sdf}(p), mainImage.".format(**N))
        if self.mode == "vulkan":
            where = ("push constants" if self.opts.glsl_push_constants else
                     f"a uniform block at set {self.opts.glsl_set}, binding {self.opts.glsl_binding}")
            return super().interface(f"; {where}, std140: {N['u']}.params;".format(**N)) + [
                "{sdf}(p), the entry at it.".format(**N)]
        return super().interface("; the uniform {u} and {sdf}(p), the entry at it.".format(**N))

    def names(self) -> dict[str, str]:
        return {**super().names(), "L": symbol(self.prefix, "L"), "block": symbol(self.prefix, "block")}

    def param_rows(self, offsets: bool = True) -> list[dict]:
        """Vulkan: the rows give each field's std140 offset in the block (a mat3's three columns
        take 16 bytes each); other modes have no byte layout (the host sets uniforms by name)."""
        rows = super().param_rows(offsets=False)
        if self.mode == "vulkan":
            for row, at in zip(rows, std140_offsets(self.p.params)[0]):
                row["offset"] = at
        return rows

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

    def param_grad_signature(self, n: int) -> tuple[list[str], str, list[str]]:
        N = self.names()
        return ([f"void {N['param_grad']}(vec3 p, {N['params']} params, out float result[{n}]) {{"],
                "result[{0}] = {1};", ["}"])

    def bound_functions(self) -> list[str]:
        N, zero = self.names(), float_literal(0.0, self.d, self.opts.double)
        doc, norm_doc = self.bound_docs()
        sig = f"float {N['lipschitz']}({N['params']} params)"
        out = doc + [sig + " {"] + self.bound_body() + ["}", ""]
        out += norm_doc + [f"float {N['normalized']}(vec3 p, {N['params']} params) {{",
                           f"    float L = {N['lipschitz']}(params);",
                           f"    float d = {N['eval']}(p, params);",
                           f"    return L > {zero} ? d / L : d;", "}", ""]
        if self.has_box():
            from .box import box_code, box_lines

            b, res = box_code(self, ["lo.x", "lo.y", "lo.z"], ["hi.x", "hi.y", "hi.z"])
            out += self.box_doc() + [f"vec3 {N['box']}(vec3 lo, vec3 hi, {N['params']} params) {{"]
            out += box_lines(b, [f"    return vec3({', '.join(res)});"]) + ["}", ""]
        if self.opts.param_grad:
            out += self.param_grad_function()
        return out

    def _version(self) -> list[str]:
        if self.include or self.mode == "shadertoy":
            return []
        if self.mode == "vulkan":
            return ["#version 450"]
        if self.opts.glsl_version == "450":
            return ["#version 450 core"]
        return ["#version 300 es", "precision highp float;", "precision highp int;"]

    def _params_decl(self) -> list[str]:
        """How the file holds its params: a uniform (standalone), constants at the defaults
        (shadertoy), a std140 block or push constants (vulkan), nothing (include)."""
        N, o = self.names(), self.opts
        if self.mode == "shadertoy":
            return [self._comment(f"The params: edit the defaults here (then define {symbol(self.prefix, 'BOUND_AT_RUNTIME')}, "
                                  "see below)."),
                    f"const {N['params']} {N['u']} = {N['params']}({self.defaults_initializer()});", ""]
        if self.mode == "vulkan":
            size = std140_offsets(self.p.params)[1]
            layout = "push_constant, std140" if o.glsl_push_constants else f"std140, set = {o.glsl_set}, binding = {o.glsl_binding}"
            note = ([self._comment(f"{size} bytes of push constants: above the 128 that every Vulkan device offers "
                                   "(maxPushConstantsSize); a uniform block has no such limit.")]
                    if o.glsl_push_constants and size > 128 else [])
            return note + [self._comment(f"The params: the block's one member, {size} bytes at offset 0 (std140: the table's offsets)."),
                    f"layout({layout}) uniform {N['block']} {{", f"    {N['params']} params;", f"}} {N['u']};", ""]
        if o.glsl_version == "450":  # desktop GLSL's uniforms take initializers: the defaults until set
            return [self._comment("The params: the defaults until the host sets them."),
                    f"uniform {N['params']} {N['u']} = {N['params']}({self.defaults_initializer()});", ""]
        return [self._comment("The params: GLSL ES uniforms start at 0; set each (the table's defaults)."),
                f"uniform {N['params']} {N['u']};", ""]

    def _shadertoy_tracer(self) -> list[str]:
        """glsl/shadertoy.glsl with the view and shading of `sdfc render`'s defaults and the bound
        at the defaults (rounded up to float)."""
        from sdflang import bounds
        from sdflang.render import Camera, RenderOptions

        ro, cam = RenderOptions(), Camera()
        def lit(x: float) -> str:
            return float_literal(x, self.d, False)

        def vec(v) -> str:
            return f"vec3({', '.join(lit(x) for x in v)})"

        L = bounds.build(self.p, self.entry.name, self.opts.bound_leaves).at_defaults
        if not math.isfinite(L):
            raise error(f"--glsl-mode shadertoy: entry '{self.entry.name}' has no Lipschitz bound at its defaults, "
                        "which the sphere tracer needs (sdfc check --explain says why)")
        with np.errstate(over="ignore"):
            up = np.float32(L)
        if math.isfinite(L) and float(up) < L:
            up = np.nextafter(up, np.float32(np.inf))
        fields = {"$EYE": vec(cam.eye), "$TARGET": vec(cam.target), "$UP": vec(cam.up), "$FOV": lit(cam.fov),
                  "$BOX_LO": vec(ro.box[:3]), "$BOX_HI": vec(ro.box[3:]), "$PRECISION": lit(ro.precision),
                  "$MAX_STEPS": str(ro.max_steps), "$LIGHT": vec(ro.light), "$AMBIENT": lit(ro.ambient),
                  "$ALBEDO": vec(ro.albedo), "$BACKGROUND": vec(ro.background),
                  "$BOUND": lit(float(up))}
        text = read_prelude("glsl/shadertoy.glsl").replace("$P_", symbol(self.prefix, ""))
        for key, value in fields.items():
            text = text.replace(key, value)
        return text.rstrip().split("\n") + [""]

    def render_file(self, body: list[str]) -> str:
        N = self.names()
        out = self._version() + self.header() + ["", self.d.prelude.rstrip(), ""]
        out += [f"struct {N['params']} {{"] + self.struct_fields() + ["};", ""]
        out += self.param_table_comment(offsets=self.mode == "vulkan")
        out += [f"{N['params']} {N['defaults']}() {{", f"    return {N['params']}({self.defaults_initializer()});", "}", ""]
        out += [] if self.include else self._params_decl()
        out += [f"float {N['eval']}(vec3 p, {N['params']} params) {{"] + body + ["}", ""]
        out += self.bound_functions()
        if not self.include:
            arg = f"{N['u']}.params" if self.mode == "vulkan" else N["u"]
            out += [f"float {N['sdf']}(vec3 p) {{", f"    return {N['eval']}(p, {arg});", "}", ""]
        if self.mode == "shadertoy":
            out += self._shadertoy_tracer()
        return "\n".join(out)
