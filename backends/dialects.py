"""The per-target tables of the C-like emitter: how each target spells types, literals and ops.

A dialect is data: the emitter in :mod:`sdflang.backends.emitter` is shared. Each op maps to a
template over its argument expressions; a template may depend on the node's scalar type
(float/int/uint/bool) and, for float functions, on the precision (C spells ``sinf`` and ``sin``).
Everything a target lacks natively lives in its prelude file, written in that language.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from sdflang.ir import Op, Ty
from sdflang.tables import DEFAULT_MATH, MATH_MODES  # noqa: F401 (re-exported)

HERE = Path(__file__).resolve().parent

# Float functions with the same name in every target (C adds an `f` suffix in float precision).
_MATH = {
    Op.SIN: "sin", Op.COS: "cos", Op.TAN: "tan", Op.ASIN: "asin", Op.ACOS: "acos", Op.ATAN: "atan",
    Op.EXP: "exp", Op.LOG: "log", Op.SQRT: "sqrt", Op.FLOOR: "floor", Op.CEIL: "ceil",
}
_INFIX = {
    Op.ADD: "+", Op.SUB: "-", Op.MUL: "*", Op.DIV: "/", Op.LT: "<", Op.LE: "<=", Op.GT: ">",
    Op.GE: ">=", Op.EQ: "==", Op.NE: "!=", Op.AND: "&&", Op.OR: "||", Op.BAND: "&", Op.BOR: "|",
    Op.BXOR: "^",
}


# The float functions that `--math` chooses an implementation for (spec/abi.md, "Math modes").
MATH_OPS = (Op.SIN, Op.COS, Op.TAN, Op.ASIN, Op.ACOS, Op.ATAN, Op.ATAN2, Op.EXP, Op.LOG, Op.POW)
_FAST = {op: f"sdf_fast_{op.value}({{0}})" for op in MATH_OPS}
_FAST[Op.ATAN2] = "sdf_fast_atan2({0}, {1})"
_FAST[Op.POW] = "sdf_fast_pow({0}, {1})"


@dataclass
class Dialect:
    """What differs between targets. `ops[(op, scalar type)]` or `ops[op]` is a format template."""

    name: str
    prelude: str
    types: dict[Ty, str]
    double_types: dict[Ty, str]
    ops: dict
    float_suffix: str = "f"
    math_suffix_float: str = ""
    infinity: str = "INFINITY"
    nan: str = "NAN"
    keywords: frozenset[str] = field(default_factory=frozenset)
    native: dict = field(default_factory=dict)  # `--math native` spellings; the rest are `precise`
    native_ops: dict = field(default_factory=dict)  # `--math native`, float precision: (op, type) -> spelling
    helper_suffix_double: str = ""  # appended to float helpers' names ($d) in double precision (OpenCL: "_d")

    def math_template(self, op: Op, mode: str, double: bool) -> str | None:
        """The spelling of a float function under a math mode, or None for the library's
        (`precise`). sdflang's own math is float32: with double precision every mode is the
        library's."""
        if double or op not in MATH_OPS or mode == "precise":
            return None
        if mode == "fast":
            return _FAST[op]
        return self.native.get(op)

    def type_name(self, ty: Ty, double: bool) -> str:
        return (self.double_types if double else self.types)[ty]

    def template(self, op: Op, ty: Ty, arg_ty: Ty | None, double: bool) -> str:
        """The format template of an op at a node type (and, for casts, the argument type)."""
        for key in ((op, ty, arg_ty), (op, ty), op):
            if key in self.ops:
                t = self.ops[key]
                break
        else:
            raise AssertionError(f"{self.name}: no spelling for {op} at {ty}")
        sfx = "" if double else self.math_suffix_float
        t = t.replace("$d", self.helper_suffix_double if double else "")
        return t.replace("$f", sfx).replace("$real", self.type_name(Ty.F, double))


def _common_ops(math_fmt: str) -> dict:
    ops: dict = {}
    for op, name in _MATH.items():
        ops[op] = math_fmt.format(name=name)
    for op, sym in _INFIX.items():
        ops[op] = "({0} " + sym + " {1})"
    ops[Op.NOT] = "(!{0})"
    ops[Op.BNOT] = "(~{0})"
    ops[Op.SELECT] = "({0} ? {1} : {2})"
    ops[Op.NEG] = "(-{0})"
    return ops


def _c_like_int_ops(prefix: str) -> dict:
    """Integer ops through prelude helpers that give wrap-around and zero-divisor semantics."""
    ops = {}
    for op, name in [(Op.ADD, "add"), (Op.SUB, "sub"), (Op.MUL, "mul"), (Op.DIV, "div"), (Op.REM, "rem"),
                     (Op.MIN, "min"), (Op.MAX, "max"), (Op.SHL, "shl"), (Op.SHR, "shr")]:
        ops[(op, Ty.I)] = f"{prefix}i{name}({{0}}, {{1}})"
        ops[(op, Ty.U)] = f"{prefix}u{name}({{0}}, {{1}})"
    for op in (Op.ADD, Op.SUB, Op.MUL):  # unsigned arithmetic wraps natively
        ops[(op, Ty.U)] = "({0} " + _INFIX[op] + " {1})"
    ops[(Op.NEG, Ty.I)] = f"{prefix}ineg({{0}})"
    ops[(Op.NEG, Ty.U)] = "(0u - {0})"
    ops[(Op.ABS, Ty.I)] = f"{prefix}iabs({{0}})"
    ops[(Op.SIGN, Ty.I)] = f"{prefix}isign({{0}})"
    return ops


_C_KEYWORDS = """auto break case char const continue default do double else enum extern float for goto if
inline int long register restrict return short signed sizeof static struct switch typedef union unsigned
void volatile while bool true false _Bool _Complex _Imaginary alignas alignof and and_eq asm bitand bitor
catch char8_t char16_t char32_t class compl concept consteval constexpr constinit const_cast co_await
co_return co_yield decltype delete dynamic_cast explicit export friend mutable namespace new noexcept not
not_eq nullptr operator or or_eq private protected public reinterpret_cast requires static_assert
static_cast template this thread_local throw try typeid typename using virtual wchar_t xor xor_eq
NULL INFINITY NAN int8_t int16_t int32_t int64_t uint8_t uint16_t uint32_t uint64_t size_t main"""
_CL_KEYWORDS = """kernel __kernel global __global local __local constant __constant private __private
read_only write_only read_write __read_only __write_only __read_write half uchar ushort uint ulong
float2 float3 float4 float8 float16 double2 double3 double4 int2 int3 int4 uint2 uint3 uint4 image2d_t
image3d_t sampler_t event_t bool2 vector"""
_GLSL_KEYWORDS = """attribute const uniform varying buffer shared coherent volatile restrict readonly writeonly
atomic_uint layout centroid flat smooth noperspective patch sample break continue do for while switch
case default if else subroutine in out inout float double int void bool true false invariant precise
discard return mat2 mat3 mat4 dmat2 dmat3 dmat4 mat2x2 mat2x3 mat2x4 mat3x2 mat3x3 mat3x4 mat4x2 mat4x3
mat4x4 vec2 vec3 vec4 ivec2 ivec3 ivec4 bvec2 bvec3 bvec4 dvec2 dvec3 dvec4 uint uvec2 uvec3 uvec4 lowp
mediump highp precision sampler1D sampler2D sampler3D samplerCube sampler2DShadow struct common partition
active asm class union enum typedef template this resource goto inline noinline public static extern
external interface long short half fixed unsigned superp input output hvec2 hvec3 hvec4 fvec2 fvec3
fvec4 sampler3DRect filter image1D image2D image3D imageCube iimage1D iimage2D iimage3D uimage1D uimage2D
uimage3D sizeof cast namespace using texture main"""

_WGSL_KEYWORDS = """alias break case const const_assert continue continuing default diagnostic discard else
enable false fn for if let loop override requires return struct switch true var while f16 f32 i32 u32 bool
vec2 vec3 vec4 mat2x2 mat2x3 mat2x4 mat3x2 mat3x3 mat3x4 mat4x2 mat4x3 mat4x4 array atomic ptr sampler
NULL Self abstract active alignas alignof as asm asm_fragment async attribute auto await become
binding_array cast catch class co_await co_return co_yield coherent column_major common compile
compile_fragment concept const_cast consteval constexpr constinit crate debugger decltype delete demote
demote_to_helper do dynamic_cast enum explicit export extends extern external fallthrough filter final
finally friend from fxgroup get goto groupshared highp impl implements import inline instanceof interface
layout lowp macro macro_rules match mediump meta mod module move mut mutable namespace new nil noexcept
noinline nointerpolation noperspective null nullptr of operator package packoffset partition pass patch
pixelfragment precise precision premerge priv protected pub public readonly ref regardless register
reinterpret_cast require resource restrict self set shared sizeof smooth snorm static static_assert
static_cast std subroutine super target template this thread_local throw trait try type typedef typeid
typename typeof union unless unorm unsafe unsized use using varying virtual volatile wgsl where with
writeonly yield"""
WGSL_KEYWORDS = frozenset(_WGSL_KEYWORDS.split())

# every target's reserved words: a param so named gets one struct field name in all of them
KEYWORDS = frozenset((_C_KEYWORDS + " " + _CL_KEYWORDS + " " + _GLSL_KEYWORDS + " " + _WGSL_KEYWORDS).split())


def _read(rel: str) -> str:
    return (HERE / rel).read_text(encoding="utf-8")


def read_prelude(rel: str) -> str:
    """A prelude file of this package (e.g. "opencl/prelude_vec.cl")."""
    return _read(rel)


_CL_SIN_ROUNDING = {  # sdf_ivsinhi's limit and widening at each precision (spec/lipschitz.md)
    False: ("1048576.0f", "1e-5f + 8.0f * FLT_EPSILON * m"),
    True: ("1099511627776.0", "1e-12 + 8.0 * DBL_EPSILON * m"),
}
_CL_REAL_DEF = re.compile(r"SDF_INLINE \w+ (sdf_\w+)\(")


def opencl_real_prelude(double: bool) -> str:
    """opencl/prelude_real.cl at one precision: `sdf_real` spelled out, and in double every helper
    it defines renamed with `_d` appended, under a guard of its own, so that float and double
    files can be concatenated into one program in either order."""
    text = _read("opencl/prelude_real.cl")
    limit, widen = _CL_SIN_ROUNDING[double]
    text = text.replace("$PREC", "DOUBLE" if double else "FLOAT").replace("$SIN_LIMIT", limit)
    text = text.replace("$SIN_WIDEN", widen)
    if double:
        for name in sorted(set(_CL_REAL_DEF.findall(text)), key=len, reverse=True):
            text = re.sub(rf"\b{name}\b", name + "_d", text)
    return text.replace("sdf_real", "double" if double else "float")


def c_dialect() -> Dialect:
    ops = _common_ops("{name}$f({{0}})")
    ops.update(_c_like_int_ops("sdf_"))
    ops.update({
        (Op.MIN, Ty.F): "sdf_fmin$f({0}, {1})", (Op.MAX, Ty.F): "sdf_fmax$f({0}, {1})",
        (Op.ABS, Ty.F): "fabs$f({0})", (Op.SIGN, Ty.F): "sdf_sign$f({0})",
        Op.ATAN2: "atan2$f({0}, {1})", Op.POW: "pow$f({0}, {1})", Op.MOD: "sdf_mod$f({0}, {1})",
        Op.FMOD: "fmod$f({0}, {1})", Op.SMIN: "sdf_smin$f({0}, {1}, {2})",
        (Op.CAST, Ty.F, Ty.B): "({0} ? ($real)1 : ($real)0)",
        (Op.CAST, Ty.F): "(($real){0})",
        (Op.CAST, Ty.I, Ty.F): "sdf_f2i$f({0})", (Op.CAST, Ty.U, Ty.F): "sdf_f2u$f({0})",
        (Op.CAST, Ty.I): "((int32_t){0})", (Op.CAST, Ty.U): "((uint32_t){0})",
        (Op.CAST, Ty.B): "({0} != 0)",
    })
    return Dialect(
        name="c", prelude=_read("c/prelude.h"),
        types={Ty.F: "float", Ty.I: "int32_t", Ty.U: "uint32_t", Ty.B: "bool"},
        double_types={Ty.F: "double", Ty.I: "int32_t", Ty.U: "uint32_t", Ty.B: "bool"},
        ops=ops, math_suffix_float="f", keywords=KEYWORDS,
        # C has no hardware approximations of its own: sdflang's own math, with fused multiply-adds
        native=dict(_FAST),
        # min and max without fmin's NaN rule: one instruction each (spec/abi.md, "Math modes")
        native_ops={(Op.MIN, Ty.F): "sdf_nminf({0}, {1})", (Op.MAX, Ty.F): "sdf_nmaxf({0}, {1})"},
    )


def opencl_dialect() -> Dialect:
    ops = _common_ops("{name}({{0}})")
    ops.update(_c_like_int_ops("sdf_"))
    ops.update({
        (Op.MIN, Ty.F): "fmin({0}, {1})", (Op.MAX, Ty.F): "fmax({0}, {1})",
        (Op.ABS, Ty.F): "fabs({0})", (Op.SIGN, Ty.F): "sdf_sign$d({0})",
        Op.ATAN2: "atan2({0}, {1})", Op.POW: "pow({0}, {1})", Op.MOD: "sdf_mod$d({0}, {1})",
        Op.FMOD: "fmod({0}, {1})", Op.SMIN: "sdf_smin$d({0}, {1}, {2})",
        (Op.CAST, Ty.F, Ty.B): "({0} ? ($real)1 : ($real)0)",
        (Op.CAST, Ty.F): "(($real){0})",
        (Op.CAST, Ty.I, Ty.F): "sdf_f2i$d({0})", (Op.CAST, Ty.U, Ty.F): "sdf_f2u$d({0})",
        (Op.CAST, Ty.I): "((int){0})", (Op.CAST, Ty.U): "((uint){0})",
        (Op.CAST, Ty.B): "({0} != 0)",
    })
    return Dialect(
        name="opencl", prelude=_read("opencl/prelude.cl"),
        types={Ty.F: "float", Ty.I: "int", Ty.U: "uint", Ty.B: "bool"},
        double_types={Ty.F: "double", Ty.I: "int", Ty.U: "uint", Ty.B: "bool"},
        ops=ops, keywords=KEYWORDS, helper_suffix_double="_d",
        # hardware approximations where OpenCL has them, sdflang's own math elsewhere
        native={**_FAST, Op.SIN: "native_sin({0})", Op.COS: "native_cos({0})", Op.TAN: "native_tan({0})",
                Op.EXP: "native_exp({0})", Op.LOG: "native_log({0})"},
    )


def glsl_dialect() -> Dialect:
    ops = _common_ops("{name}({{0}})")
    ops.update({
        (Op.MIN, Ty.F): "min({0}, {1})", (Op.MAX, Ty.F): "max({0}, {1})",
        (Op.MIN, Ty.I): "min({0}, {1})", (Op.MAX, Ty.I): "max({0}, {1})",
        (Op.MIN, Ty.U): "min({0}, {1})", (Op.MAX, Ty.U): "max({0}, {1})",
        (Op.ABS, Ty.F): "abs({0})", (Op.SIGN, Ty.F): "sdf_sign({0})",
        (Op.ABS, Ty.I): "sdf_iabs({0})", (Op.SIGN, Ty.I): "sign({0})",
        (Op.ADD, Ty.I): "int(uint({0}) + uint({1}))", (Op.SUB, Ty.I): "int(uint({0}) - uint({1}))",
        (Op.MUL, Ty.I): "int(uint({0}) * uint({1}))", (Op.NEG, Ty.I): "int(0u - uint({0}))",
        (Op.NEG, Ty.U): "(0u - {0})",
        (Op.DIV, Ty.I): "sdf_idiv({0}, {1})", (Op.DIV, Ty.U): "sdf_udiv({0}, {1})",
        (Op.REM, Ty.I): "sdf_irem({0}, {1})", (Op.REM, Ty.U): "sdf_urem({0}, {1})",
        (Op.SHL, Ty.I): "({0} << ({1} & 31))", (Op.SHL, Ty.U): "({0} << ({1} & 31u))",
        (Op.SHR, Ty.I): "({0} >> ({1} & 31))", (Op.SHR, Ty.U): "({0} >> ({1} & 31u))",
        Op.ATAN2: "sdf_atan2({0}, {1})", Op.ATAN: "sdf_atan({0})", Op.ASIN: "sdf_asin({0})",
        Op.ACOS: "sdf_acos({0})", Op.POW: "sdf_pow({0}, {1})", Op.MOD: "sdf_mod({0}, {1})",
        Op.FMOD: "sdf_fmod({0}, {1})", Op.SMIN: "sdf_smin({0}, {1}, {2})",
        (Op.CAST, Ty.F): "float({0})", (Op.CAST, Ty.I, Ty.F): "sdf_f2i({0})", (Op.CAST, Ty.I): "int({0})",
        (Op.CAST, Ty.U, Ty.F): "sdf_f2u({0})", (Op.CAST, Ty.U): "uint({0})",
        (Op.CAST, Ty.B, Ty.F): "({0} != 0.0)", (Op.CAST, Ty.B, Ty.I): "({0} != 0)",
        (Op.CAST, Ty.B, Ty.U): "({0} != 0u)",
    })
    return Dialect(
        name="glsl", prelude=_read("glsl/prelude.glsl"),
        types={Ty.F: "float", Ty.I: "int", Ty.U: "uint", Ty.B: "bool"},
        double_types={},
        ops=ops, float_suffix="", infinity="uintBitsToFloat(0x7F800000u)", nan="uintBitsToFloat(0x7FC00000u)",
        keywords=KEYWORDS,
    )




def wgsl_dialect() -> Dialect:
    """WGSL: GLSL's functions, select() for ?:, bit tests for NaN, wrapping i32 arithmetic."""
    ops = _common_ops("{name}({{0}})")
    ops.update({
        Op.SELECT: "select({2}, {1}, {0})",
        (Op.MIN, Ty.F): "min({0}, {1})", (Op.MAX, Ty.F): "max({0}, {1})",
        (Op.MIN, Ty.I): "min({0}, {1})", (Op.MAX, Ty.I): "max({0}, {1})",
        (Op.MIN, Ty.U): "min({0}, {1})", (Op.MAX, Ty.U): "max({0}, {1})",
        (Op.ABS, Ty.F): "abs({0})", (Op.SIGN, Ty.F): "sdf_sign({0})",
        (Op.ABS, Ty.I): "sdf_iabs({0})", (Op.SIGN, Ty.I): "sdf_isign({0})",
        (Op.NEG, Ty.I): "i32(0u - u32({0}))", (Op.NEG, Ty.U): "(0u - {0})",
        (Op.DIV, Ty.I): "sdf_idiv({0}, {1})", (Op.DIV, Ty.U): "sdf_udiv({0}, {1})",
        (Op.REM, Ty.I): "sdf_irem({0}, {1})", (Op.REM, Ty.U): "sdf_urem({0}, {1})",
        (Op.SHL, Ty.I): "({0} << (u32({1}) & 31u))", (Op.SHL, Ty.U): "({0} << ({1} & 31u))",
        (Op.SHR, Ty.I): "({0} >> (u32({1}) & 31u))", (Op.SHR, Ty.U): "({0} >> ({1} & 31u))",
        Op.ATAN2: "sdf_atan2({0}, {1})", Op.ATAN: "sdf_atan({0})", Op.ASIN: "sdf_asin({0})",
        Op.ACOS: "sdf_acos({0})", Op.POW: "sdf_pow({0}, {1})", Op.MOD: "sdf_mod({0}, {1})",
        Op.FMOD: "sdf_fmod({0}, {1})", Op.SMIN: "sdf_smin({0}, {1}, {2})",
        (Op.CAST, Ty.F, Ty.B): "select(0.0f, 1.0f, {0})", (Op.CAST, Ty.F): "f32({0})",
        (Op.CAST, Ty.I, Ty.F): "sdf_f2i({0})", (Op.CAST, Ty.I, Ty.B): "select(0i, 1i, {0})", (Op.CAST, Ty.I): "i32({0})",
        (Op.CAST, Ty.U, Ty.F): "sdf_f2u({0})", (Op.CAST, Ty.U, Ty.B): "select(0u, 1u, {0})", (Op.CAST, Ty.U): "u32({0})",
        (Op.CAST, Ty.B, Ty.F): "({0} != 0.0f)", (Op.CAST, Ty.B, Ty.I): "({0} != 0i)",
        (Op.CAST, Ty.B, Ty.U): "({0} != 0u)",
    })
    return Dialect(
        name="wgsl", prelude=_read("wgsl/prelude.wgsl"),
        types={Ty.F: "f32", Ty.I: "i32", Ty.U: "u32", Ty.B: "bool"},
        double_types={},
        ops=ops, float_suffix="f", infinity="sdf_inf()", nan="sdf_nan()", keywords=KEYWORDS,
    )
