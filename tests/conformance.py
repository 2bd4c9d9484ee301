"""Conformance vectors of the language: program snippets with independent numpy references.

A plain module (no tests in it) so that every evaluator -- the numpy reference evaluator now,
generated backends later -- can run the same table. Each :class:`Case` is a complete program,
the name of a point set, optional param overrides, and a reference function that takes the
points as an (N, 3) float64 array and returns the expected values: an (N,) array for a program
with one entry, or an (N, K) array for a program whose K entries are checked in order
(:func:`vec` and :func:`mat` build those for vector and matrix results).

The references are written from the language description (spec/language.md, the builtins table,
the integer and hashing rules) with plain numpy; nothing here imports sdflang except the hash
constants of sdflang.hashing. All point sets are float32-representable, so float32 and float64
evaluation see the same inputs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sdflang.hashing import GOLDEN, MULTILINEAR_A, MULTILINEAR_M, PCG_INC, PCG_MUL, PCG_WORD

Ref = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Case:
    """One conformance vector."""

    name: str
    source: str
    ref: Ref
    points: str = "unit"
    params: dict | None = None
    entries: tuple[str, ...] | None = None  # None: the default entry; else one per ref column
    rtol64: float = 1e-12
    atol64: float = 1e-12
    rtol32: float = 2e-5
    atol32: float = 2e-5


# --- point sets ------------------------------------------------------------------------------------
def _f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def _point_sets() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(20240917)
    unit = rng.uniform(-1.0, 1.0, (120, 3))
    unit[0] = (0.5, -0.25, 0.75)
    unit[1] = (1.0, 1.0, 1.0)
    unit[2] = (-1.0, 0.0, 0.5)
    # multiples of 1/8 in [-3, 3]: exact in float32, hit integers, halves and zeros
    grid = rng.integers(-24, 25, (150, 3)) / 8.0
    grid[:8] = [(0, 0, 0), (0.5, -0.5, 1.5), (-0.5, 0.5, -1.5), (1, -1, 2), (-2.5, 2.5, 0),
                (0, -1, 1), (-1, 0, 0.125), (3, -3, 0.5)]
    # few distinct values: many ties for the comparisons
    ties = rng.choice([-1.0, -0.5, 0.0, 0.5, 1.0], (150, 3))
    ints = rng.integers(-12, 13, (200, 3)).astype(np.float64)
    ints[:6] = [(0, 0, 0), (7, 0, -1), (-7, 2, 3), (7, -2, -3), (-7, -2, 1), (-1, -1, 12)]
    big = rng.integers(-(2**23), 2**23, (150, 3)).astype(np.float64)
    big[:3] = [(2**23, -(2**23), 46341), (65536, 65536, -1), (-(2**23), 3, 2**22)]
    return {
        "unit": _f32(unit),
        "wide": _f32(rng.uniform(-4.0, 4.0, (120, 3))),
        "pos": _f32(rng.uniform(0.05, 3.0, (120, 3))),
        "grid": _f32(grid),
        "ties": _f32(ties),
        "ints": _f32(ints),
        "big": _f32(big),
    }


POINTS = _point_sets()

# --- reference helpers ---------------------------------------------------------------------------


def X(P):
    return P[:, 0]


def Y(P):
    return P[:, 1]


def Z(P):
    return P[:, 2]


def wrap_i32(a) -> np.ndarray:
    """Two's-complement wrap of exact integers (int64 arrays) to int32 values."""
    a = np.asarray(a, dtype=np.int64)
    return ((a + 2**31) % 2**32) - 2**31


def wrap_u32(a) -> np.ndarray:
    """Wrap exact integers (int64 arrays) to uint32 values, as int64."""
    return np.asarray(a, dtype=np.int64) % 2**32


def trunc_int(a) -> np.ndarray:
    """int(x) of in-range floats: truncation toward zero, as int64."""
    return np.trunc(np.asarray(a, dtype=np.float64)).astype(np.int64)


def c_div(a, b) -> np.ndarray:
    """C integer division (truncating) of exact int64 arrays; a zero divisor gives 0."""
    a, b = np.broadcast_arrays(np.asarray(a, np.int64), np.asarray(b, np.int64))
    safe = np.where(b == 0, 1, b)
    return np.where(b == 0, 0, np.trunc(a / safe).astype(np.int64))


def c_rem(a, b) -> np.ndarray:
    """C remainder (sign of the dividend) of exact int64 arrays; a zero divisor gives 0."""
    a, b = np.broadcast_arrays(np.asarray(a, np.int64), np.asarray(b, np.int64))
    safe = np.where(b == 0, 1, b)
    return np.where(b == 0, 0, np.fmod(a, safe))


def shl32(a, n) -> np.ndarray:
    """a << (n mod 32) on 32 bits, as an unsigned bit pattern (int64)."""
    return (wrap_u32(a) * (2 ** (np.asarray(n, np.int64) % 32))) % 2**32


def u32(a) -> np.ndarray:
    """Exact integers as uint32 (two's complement reinterpretation)."""
    return np.atleast_1d(wrap_u32(a)).astype(np.uint32)


def np_hash3(ix, iy, iz) -> np.ndarray:
    """The multilinear hash (seed eq. 21): M * sum a_ijk qx^i qy^j qz^k mod 2^32, in uint32."""
    qx, qy, qz = np.broadcast_arrays(u32(ix), u32(iy), u32(iz))
    a = [np.uint32(c) for c in MULTILINEAR_A]
    with np.errstate(over="ignore"):
        t = (a[0] + a[1] * qx + a[2] * qy + a[3] * qz
             + a[4] * (qx * qy) + a[5] * (qx * qz) + a[6] * (qy * qz) + a[7] * (qx * qy * qz))
        return np.uint32(MULTILINEAR_M) * t


def np_pcg(v) -> np.ndarray:
    """PCG-RXS-M-XS (Jarzynski and Olano 2020) on uint32."""
    s = u32(v) * np.uint32(PCG_MUL) + np.uint32(PCG_INC)
    w = ((s >> ((s >> np.uint32(28)) + np.uint32(4))) ^ s) * np.uint32(PCG_WORD)
    return (w >> np.uint32(22)) ^ w


def np_rnd(t, k) -> np.ndarray:
    """rnd(t, k) = float(pcg(t + k * 0x9E3779B9) >> 8) * 2^-24."""
    t, k = np.broadcast_arrays(u32(t), u32(k))
    v = t + k * np.uint32(GOLDEN)
    return (np_pcg(v) >> np.uint32(8)).astype(np.float64) * 2.0**-24


def np_rand3(q, k=0) -> np.ndarray:
    """c.rand3(k) of the cells q (an (N, 3) int array): (N, 3) floats."""
    h = np_hash3(q[:, 0], q[:, 1], q[:, 2])
    return np.stack([np_rnd(h, k + j) for j in range(3)], axis=1)


def neighbourhood(x, size: int) -> list[np.ndarray]:
    """The cells of cells2/cells3 around x (N, 3) in visiting order (x fastest), brute force."""
    if size == 2:
        base = np.floor(x + 0.5) - 1.0  # round(x) - 1, round(x) = floor(x + 0.5)
        offsets = (0, 1)
    else:
        base = np.floor(x)
        offsets = (-1, 0, 1)
    base = base.astype(np.int64)
    cells = []
    for dz in offsets:
        for dy in offsets:
            for dx in offsets:
                cells.append(base + np.array([dx, dy, dz], dtype=np.int64))
    return cells


def np_reach(x, size: int) -> np.ndarray:
    """Distance from x (N, 3) to the nearest cell outside its neighbourhood, per the spec:
    cells2 covers [C - 1, C + 1]^3 with C = floor(x + 0.5); cells3 covers [F - 1, F + 2]^3."""
    if size == 2:
        per_axis = 1.0 - np.abs(x - np.floor(x + 0.5))
    else:
        f = np.floor(x)
        per_axis = np.minimum(x - f + 1.0, f + 2.0 - x)
    return per_axis.min(axis=1)


def reduce_ref(kind: str, x, size: int, body, where=None, fallback=None) -> np.ndarray:
    """A cell reduction by enumeration: body(q) and where(q) take the (N, 3) int cells.
    A min reduction is clamped to the reach (and, with a filter, to the fallback)."""
    acc = None
    hit = np.zeros(len(x), dtype=bool)
    for q in neighbourhood(x, size):
        v = np.broadcast_to(np.asarray(body(q), dtype=np.float64), (len(x),))
        c = np.ones(len(x), dtype=bool) if where is None else np.asarray(where(q), dtype=bool)
        if acc is None:
            acc = np.where(c, v, {"min": np.inf, "max": -np.inf, "sum": 0.0}[kind])
        elif kind == "min":
            acc = np.where(c, np.minimum(acc, v), acc)
        elif kind == "max":
            acc = np.where(c, np.maximum(acc, v), acc)
        else:
            acc = np.where(c, acc + v, acc)
        hit |= c
    if fallback is None:
        fallback = 0.0
    out = np.where(hit, acc, fallback)
    if kind == "min":
        out = np.minimum(out, np_reach(x, size))
        if where is not None:
            out = np.minimum(out, fallback)
    return out


def smin_ref(a, b, k):
    a, b, k = np.broadcast_arrays(a, b, k)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.maximum(k - np.abs(a - b), 0.0)
        return np.where(k > 0, np.minimum(a, b) - h * h / (4.0 * np.where(k > 0, k, 1.0)), np.minimum(a, b))


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rodrigues(axis, angle, v):
    """Rotate vectors v (N, 3) by angle (N,) about axis (3,): v cos + (k x v) sin + k (k.v)(1 - cos)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return v * c + np.cross(k, v) * s + k[None, :] * (v @ k)[:, None] * (1.0 - c)


def rows(*cols):
    """Stack per-point row vectors (each (N, 3)) into (N, 3, 3) matrices."""
    return np.stack(cols, axis=1)


def const(value):
    """A reference that is the same value at every point."""
    return lambda P: np.full(len(P), float(value))


# --- case builders -------------------------------------------------------------------------------
def E(expr: str, prelude: str = "") -> str:
    """A program with one entry `f(p) = expr`."""
    return f"{prelude}\nsdf f(p) = {expr};\n"


def case(name: str, expr: str, ref: Ref, prelude: str = "", **kw) -> Case:
    """A scalar expression of the point p."""
    return Case(name, E(expr, prelude), ref, **kw)


def vec(name: str, expr: str, ref: Ref, size: int = 3, prelude: str = "", **kw) -> Case:
    """A vec2/vec3 expression: one entry per component; ref returns (N, size)."""
    body = "\n".join(f"sdf c{i}(p) = ({expr}).{'xyz'[i]};" for i in range(size))
    return Case(name, f"{prelude}\n{body}\n", ref, entries=tuple(f"c{i}" for i in range(size)), **kw)


_UNIT = ("vec3(1.0, 0.0, 0.0)", "vec3(0.0, 1.0, 0.0)", "vec3(0.0, 0.0, 1.0)")


def mat(name: str, expr: str, ref: Callable[[np.ndarray], np.ndarray], prelude: str = "", **kw) -> Case:
    """A mat3 expression: entry m{i}{j} is ((M) * e_j)[i]; ref returns (N, 3, 3) (row-major)."""
    lines = [f"sdf m{i}{j}(p) = (({expr}) * {_UNIT[j]}).{'xyz'[i]};" for i in range(3) for j in range(3)]
    entries = tuple(f"m{i}{j}" for i in range(3) for j in range(3))
    return Case(name, prelude + "\n" + "\n".join(lines) + "\n",
                lambda P: np.broadcast_to(ref(P), (len(P), 3, 3)).reshape(len(P), 9), entries=entries, **kw)


M0 = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 10.0]])
M0_SRC = "mat3(1, 2, 3, 4, 5, 6, 7, 8, 10)"
AXIS = np.array([1.0, 2.0, 3.0])

# The value of rnd at these seeds (found by a search over pcg): pcg(T_MAX) >> 8 is 2^24 - 1, the
# largest value, and pcg(T_ZERO) >> 8 is 0.
T_MAX, T_ZERO = 29400446, 4734895


# --- the table -----------------------------------------------------------------------------------
CASES: list[Case] = [
    # scalar float functions
    case("sin", "sin(p.x * 3.0)", lambda P: np.sin(X(P) * 3.0)),
    case("cos", "cos(p.y * 3.0)", lambda P: np.cos(Y(P) * 3.0)),
    case("tan", "tan(p.z)", lambda P: np.tan(Z(P))),
    case("asin", "asin(p.x)", lambda P: np.arcsin(X(P)), rtol32=1e-4, atol32=1e-4),
    case("acos", "acos(p.y)", lambda P: np.arccos(Y(P)), rtol32=1e-4, atol32=1e-4),
    case("atan", "atan(p.z * 5.0)", lambda P: np.arctan(Z(P) * 5.0)),
    case("exp", "exp(p.x * 2.0)", lambda P: np.exp(X(P) * 2.0)),
    case("log", "log(p.x)", lambda P: np.log(X(P)), points="pos"),
    case("sqrt", "sqrt(p.y)", lambda P: np.sqrt(Y(P)), points="pos"),
    case("pow", "pow(p.x, p.y)", lambda P: X(P) ** Y(P), points="pos", rtol32=1e-4),
    case("pow_int_exponent", "pow(p.z, 3)", lambda P: Z(P) ** 3),
    case("abs", "abs(p.x)", lambda P: np.abs(X(P)), points="grid"),
    case("sign", "sign(p.x) + 10.0 * sign(p.y)", lambda P: np.sign(X(P)) + 10.0 * np.sign(Y(P)), points="grid"),
    case("floor", "floor(p.x * 3.0)", lambda P: np.floor(X(P) * 3.0), points="grid"),
    case("ceil", "ceil(p.y * 3.0)", lambda P: np.ceil(Y(P) * 3.0), points="grid"),
    case("fract", "fract(p.x * 3.0)", lambda P: X(P) * 3.0 - np.floor(X(P) * 3.0), points="grid"),
    case("fract_random", "fract(p.z * 7.0)", lambda P: Z(P) * 7.0 - np.floor(Z(P) * 7.0), points="wide",
         atol32=1e-4),
    case("atan2", "atan2(p.y, p.x)", lambda P: np.arctan2(Y(P), X(P)), points="grid"),
    case("atan2_negative_x_axis", "atan2(0.0, -1.0) + 10.0 * atan2(abs(p.y) * 0.0, -1.0 - p.x * p.x)",
         const(11.0 * np.pi)),
    case("min_max", "min(p.x, p.y) + 10.0 * max(p.y, p.z)",
         lambda P: np.minimum(X(P), Y(P)) + 10.0 * np.maximum(Y(P), Z(P))),
    case("clamp", "clamp(p.x * 2.0, -0.5, 0.7)", lambda P: np.clip(X(P) * 2.0, -0.5, 0.7)),
    case("mix", "mix(p.x, p.y, p.z)", lambda P: X(P) * (1.0 - Z(P)) + Y(P) * Z(P)),
    case("step", "step(0.25, p.x) + 10.0 * step(p.x, 0.25)",
         lambda P: np.where(X(P) < 0.25, 0.0, 1.0) + 10.0 * np.where(0.25 < X(P), 0.0, 1.0), points="grid"),
    case("smoothstep", "smoothstep(-0.5, 0.6, p.x)",
         lambda P: (lambda t: t * t * (3.0 - 2.0 * t))(np.clip((X(P) + 0.5) / 1.1, 0.0, 1.0))),
    case("smin", "smin(p.x, p.y, 0.3)", lambda P: smin_ref(X(P), Y(P), 0.3)),
    case("smin_k_zero_and_negative", "smin(p.x, p.y, 0.0) + 10.0 * smin(p.x, p.y, -0.5)",
         lambda P: 11.0 * np.minimum(X(P), Y(P))),
    case("smin_k_of_point", "smin(p.x, p.y, p.z)", lambda P: smin_ref(X(P), Y(P), Z(P))),
    case("smax", "smax(p.x, p.y, 0.3)", lambda P: -smin_ref(-X(P), -Y(P), 0.3)),
    case("mod_fmod_negative", "mod(p.x, 0.75) + 10.0 * fmod(p.x, 0.75)",
         lambda P: np.mod(X(P), 0.75) + 10.0 * np.fmod(X(P), 0.75), points="grid"),
    case("mod_fmod_negative_divisor", "mod(p.y, -0.75) + 10.0 * fmod(p.y, -0.75)",
         lambda P: np.mod(Y(P), -0.75) + 10.0 * np.fmod(Y(P), -0.75), points="grid"),
    case("mod_literals", "mod(-1.25, 1.0) + 10.0 * fmod(-1.25, 1.0) + 100.0 * mod(1.25, -1.0) + 1000.0 * fmod(1.25, -1.0)",
         const(0.75 - 2.5 - 75.0 + 250.0)),
    case("mod_formula", "mod(p.x * 3.0, 0.3)", lambda P: X(P) * 3.0 - 0.3 * np.floor(X(P) * 3.0 / 0.3), points="wide",
         atol32=1e-4),
    case("length_scalar", "length(p.x)", lambda P: np.abs(X(P))),
    case("length_vec2", "length(p.xy)", lambda P: np.hypot(X(P), Y(P))),
    case("length_vec3", "length(p)", lambda P: np.linalg.norm(P, axis=1)),
    case("distance", "distance(p, vec3(0.1, -0.2, 0.3))", lambda P: np.linalg.norm(P - [0.1, -0.2, 0.3], axis=1)),
    case("distance_scalar", "distance(p.x, p.y)", lambda P: np.abs(X(P) - Y(P))),
    case("dot", "dot(p, p.zxy)", lambda P: X(P) * Z(P) + Y(P) * X(P) + Z(P) * Y(P)),
    case("dot_vec2", "dot(p.xy, vec2(2, 3))", lambda P: 2.0 * X(P) + 3.0 * Y(P)),
    case("dot_scalar_broadcast", "dot(p, 2.0)", lambda P: 2.0 * P.sum(axis=1)),
    case("int_promoted_to_float", "sin(1) + p.x * 2", lambda P: np.sin(1.0) + 2.0 * X(P)),
    # componentwise functions on vectors, scalars broadcast against vectors
    vec("sin_vec", "sin(p * 1.7)", lambda P: np.sin(P * 1.7)),
    vec("cos_vec2", "cos(p.zx)", lambda P: np.cos(P[:, [2, 0]]), size=2),
    vec("tan_vec", "tan(p)", lambda P: np.tan(P)),
    vec("asin_acos_vec", "asin(p) + acos(p.zxy)", lambda P: np.arcsin(P) + np.arccos(P[:, [2, 0, 1]]),
        rtol32=1e-4, atol32=1e-4),
    vec("atan_vec", "atan(p * 3.0)", lambda P: np.arctan(P * 3.0)),
    vec("exp_log_sqrt_vec", "exp(p) + log(p.zxy) + sqrt(p.yzx)",
        lambda P: np.exp(P) + np.log(P[:, [2, 0, 1]]) + np.sqrt(P[:, [1, 2, 0]]), points="pos", rtol32=1e-4),
    vec("abs_sign_vec", "abs(p) + 10.0 * sign(p)", lambda P: np.abs(P) + 10.0 * np.sign(P), points="grid"),
    vec("floor_ceil_fract_vec", "floor(p * 1.5) + 10.0 * ceil(p) + 100.0 * fract(p)",
        lambda P: np.floor(P * 1.5) + 10.0 * np.ceil(P) + 100.0 * (P - np.floor(P)), points="grid"),
    vec("atan2_vec_scalar", "atan2(p, 0.5)", lambda P: np.arctan2(P, 0.5)),
    vec("atan2_scalar_vec", "atan2(0.5, p)", lambda P: np.arctan2(0.5, P)),
    vec("pow_vec_scalar", "pow(p, 2.5)", lambda P: P**2.5, points="pos", rtol32=1e-4),
    vec("pow_scalar_vec", "pow(2.0, p)", lambda P: 2.0**P),
    vec("mod_vec_scalar", "mod(p, 0.75)", lambda P: np.mod(P, 0.75), points="grid"),
    vec("fmod_vec_vec", "fmod(p, p.zxy + 4.0)", lambda P: np.fmod(P, P[:, [2, 0, 1]] + 4.0), points="grid"),
    vec("min_vec_scalar", "min(p, 0.2)", lambda P: np.minimum(P, 0.2)),
    vec("max_scalar_vec", "max(0.2, p)", lambda P: np.maximum(0.2, P)),
    vec("min_max_vec_vec", "min(p, p.zxy) + 10.0 * max(p, p.yzx)",
        lambda P: np.minimum(P, P[:, [2, 0, 1]]) + 10.0 * np.maximum(P, P[:, [1, 2, 0]])),
    vec("clamp_vec_scalars", "clamp(p, -0.3, 0.4)", lambda P: np.clip(P, -0.3, 0.4)),
    vec("clamp_vec_mixed", "clamp(p, vec3(-0.5, -0.1, 0.0), 0.6)",
        lambda P: np.minimum(np.maximum(P, [-0.5, -0.1, 0.0]), 0.6)),
    vec("mix_vec_scalar_a", "mix(p, p.zxy, 0.3)", lambda P: P * 0.7 + P[:, [2, 0, 1]] * 0.3),
    vec("mix_scalar_y_vec_a", "mix(p, 1.0, p.yzx)", lambda P: P * (1.0 - P[:, [1, 2, 0]]) + P[:, [1, 2, 0]]),
    vec("step_scalar_edge", "step(0.1, p)", lambda P: np.where(P < 0.1, 0.0, 1.0), points="grid"),
    vec("step_vec_edge", "step(p.zxy, p)", lambda P: np.where(P < P[:, [2, 0, 1]], 0.0, 1.0), points="ties"),
    vec("smoothstep_vec", "smoothstep(-0.5, 0.5, p)",
        lambda P: (lambda t: t * t * (3.0 - 2.0 * t))(np.clip((P + 0.5) / 1.0, 0.0, 1.0))),
    vec("smoothstep_vec_edges", "smoothstep(vec3(-1, -0.5, 0), vec3(0.5, 1, 2), p)",
        lambda P: (lambda t: t * t * (3.0 - 2.0 * t))(np.clip((P - [-1, -0.5, 0]) / ([0.5, 1, 2] - np.array([-1, -0.5, 0])), 0.0, 1.0))),
    vec("smin_smax_vec", "smin(p, p.zxy, 0.5) + 10.0 * smax(p, 0.1, 0.4)",
        lambda P: smin_ref(P, P[:, [2, 0, 1]], 0.5) - 10.0 * smin_ref(-P, -0.1, 0.4)),
    vec("cross", "cross(p, p.yzx + vec3(1, 0, 0))", lambda P: np.cross(P, P[:, [1, 2, 0]] + [1, 0, 0])),
    vec("normalize", "normalize(p)", lambda P: P / np.linalg.norm(P, axis=1, keepdims=True), rtol32=1e-4),
    vec("normalize_vec2", "normalize(p.xy)", lambda P: P[:, :2] / np.linalg.norm(P[:, :2], axis=1, keepdims=True),
        size=2, rtol32=1e-4),
    # vector arithmetic, swizzles, constructors
    vec("vec_arith_broadcast", "p * 2.0 + 1.0 - p.zxy / 4.0 + 3 * p",
        lambda P: P * 2.0 + 1.0 - P[:, [2, 0, 1]] / 4.0 + 3.0 * P),
    vec("scalar_minus_div_vec", "1.0 - p + 2.0 / (p + 3.0)", lambda P: 1.0 - P + 2.0 / (P + 3.0)),
    vec("vec_neg_plus", "-p + (+p.yzx)", lambda P: -P + P[:, [1, 2, 0]]),
    vec("vec_mul_div_vec", "p * p.zxy / (p.yzx + 2.0)", lambda P: P * P[:, [2, 0, 1]] / (P[:, [1, 2, 0]] + 2.0)),
    vec("swizzle_zyx", "p.zyx", lambda P: P[:, ::-1]),
    vec("swizzle_xy", "p.xy", lambda P: P[:, :2], size=2),
    case("swizzle_x", "p.x - p.z", lambda P: X(P) - Z(P)),
    vec("swizzle_repeat", "p.xxz", lambda P: P[:, [0, 0, 2]]),
    vec("swizzle_of_swizzle", "p.zy.yxx", lambda P: P[:, [1, 2, 2]]),
    vec("swizzle_of_call", "sin(p).yzx", lambda P: np.sin(P[:, [1, 2, 0]])),
    vec("vec2_ctor", "vec2(p.z, 1)", lambda P: np.stack([Z(P), np.ones(len(P))], 1), size=2),
    vec("vec2_splat", "vec2(3) + p.xy", lambda P: P[:, :2] + 3.0, size=2),
    vec("vec3_from_vec2_scalar", "vec3(p.xy, 2)", lambda P: np.stack([X(P), Y(P), np.full(len(P), 2.0)], 1)),
    vec("vec3_from_scalar_vec2", "vec3(0.5, p.zx)", lambda P: np.stack([np.full(len(P), 0.5), Z(P), X(P)], 1)),
    vec("vec3_splat", "vec3(p.y)", lambda P: np.repeat(P[:, 1:2], 3, axis=1)),
    vec("vec3_ints", "vec3(1, 0, -2) + p", lambda P: P + [1.0, 0.0, -2.0]),
    # matrices (row-major constructors; products against numpy @)
    mat("mat3_row_major", M0_SRC, lambda P: M0),
    mat("mat3_rows", "mat3(p, p.yzx, vec3(1, -1, 2))",
        lambda P: rows(P, P[:, [1, 2, 0]], np.broadcast_to([1.0, -1.0, 2.0], P.shape))),
    mat("mat3_diagonal", "mat3(p.x)", lambda P: X(P)[:, None, None] * np.eye(3)),
    mat("mat3_diagonal_int", "mat3(2)", lambda P: 2.0 * np.eye(3)),
    vec("mat3_times_vec3", f"{M0_SRC} * p", lambda P: P @ M0.T),
    vec("vec3_times_mat3", f"p * {M0_SRC}", lambda P: P @ M0),
    vec("mat3_of_point_times_vec3", "mat3(p, p.yzx, p.zxy * 2.0) * vec3(0.3, -0.5, 0.7)",
        lambda P: np.einsum("nij,j->ni", rows(P, P[:, [1, 2, 0]], 2.0 * P[:, [2, 0, 1]]), [0.3, -0.5, 0.7])),
    mat("mat3_times_mat3", f"{M0_SRC} * mat3(p, p.yzx, vec3(1, -1, 2))",
        lambda P: M0 @ rows(P, P[:, [1, 2, 0]], np.broadcast_to([1.0, -1.0, 2.0], P.shape))),
    mat("mat3_times_mat3_reversed", f"mat3(p, p.yzx, vec3(1, -1, 2)) * {M0_SRC}",
        lambda P: rows(P, P[:, [1, 2, 0]], np.broadcast_to([1.0, -1.0, 2.0], P.shape)) @ M0),
    mat("transpose", "transpose(mat3(p, p.yzx * 2.0, vec3(1, -1, 2)))",
        lambda P: np.swapaxes(rows(P, 2.0 * P[:, [1, 2, 0]], np.broadcast_to([1.0, -1.0, 2.0], P.shape)), 1, 2)),
    mat("mat3_add_sub", f"{M0_SRC} + mat3(p.x) - mat3(p, p, p)",
        lambda P: M0 + X(P)[:, None, None] * np.eye(3) - rows(P, P, P)),
    mat("mat3_scalar_ops", f"2.0 * {M0_SRC} - {M0_SRC} / 4.0 + 1.0 - (-mat3(p.z)) * p.y",
        lambda P: 2.0 * M0 - M0 / 4.0 + 1.0 + Z(P)[:, None, None] * np.eye(3) * Y(P)[:, None, None]),
    vec("mat_vec_associativity", f"transpose({M0_SRC}) * p - p * {M0_SRC}", lambda P: np.zeros_like(P),
        atol64=1e-13, atol32=1e-5),
    vec("rotate_x", "rotate_x(p.z * 2.0) * vec3(0.3, -0.5, 0.8)",
        lambda P: np.einsum("nij,j->ni", rot_x(Z(P) * 2.0), [0.3, -0.5, 0.8])),
    vec("rotate_y", "rotate_y(0.7) * p", lambda P: np.stack(
        [X(P) * np.cos(0.7) + Z(P) * np.sin(0.7), Y(P), -X(P) * np.sin(0.7) + Z(P) * np.cos(0.7)], 1)),
    vec("rotate_y_of_point", "rotate_y(p.x) * p.zyx", lambda P: np.einsum("nij,nj->ni", rot_y(X(P)), P[:, ::-1])),
    vec("rotate_z", "rotate_z(p.y) * p", lambda P: np.einsum("nij,nj->ni", rot_z(Y(P)), P)),
    mat("rotate_y_matrix", "rotate_y(p.x * 3.0)", lambda P: rot_y(X(P) * 3.0)),
    vec("rotate_axis", "rotate_axis(vec3(1, 2, 3), p.x * 2.0) * p", lambda P: rodrigues(AXIS, X(P) * 2.0, P)),
    vec("rotate_axis_y_is_rotate_y", "rotate_axis(vec3(0, 2, 0), p.x) * p - rotate_y(p.x) * p",
        lambda P: np.zeros_like(P), atol64=1e-15, atol32=1e-6),
    vec("rotate_axis_z_is_rotate_z", "rotate_axis(vec3(0, 0, 0.5), p.y) * p - rotate_z(p.y) * p",
        lambda P: np.zeros_like(P), atol64=1e-15, atol32=1e-6),
    # conditionals, logic, comparisons
    case("ternary", "p.x > 0.0 ? p.y : p.z", lambda P: np.where(X(P) > 0.0, Y(P), Z(P))),
    case("ternary_right_assoc", "p.x > 0.5 ? 1.0 : p.x > 0.0 ? 2.0 : 3.0",
         lambda P: np.where(X(P) > 0.5, 1.0, np.where(X(P) > 0.0, 2.0, 3.0))),
    case("ternary_int_float_mix", "p.x > 0.0 ? 1 : 2.5", lambda P: np.where(X(P) > 0.0, 1.0, 2.5)),
    vec("ternary_vector", "p.x < p.y ? p : p.zxy", lambda P: np.where((X(P) < Y(P))[:, None], P, P[:, [2, 0, 1]])),
    case("and_or_precedence", "(p.x > 0.0 || p.y > 0.0 && p.z > 0.0) ? 1.0 : 0.0",
         lambda P: np.where((X(P) > 0) | ((Y(P) > 0) & (Z(P) > 0)), 1.0, 0.0)),
    case("and_or_not", "(!(p.x > 0.0) && p.y > 0.0 || !(p.z < 0.5)) ? 1.0 : 0.0",
         lambda P: np.where((~(X(P) > 0) & (Y(P) > 0)) | ~(Z(P) < 0.5), 1.0, 0.0)),
    case("bool_eq_ne", "((p.x > 0.0) == (p.y > 0.0) ? 1.0 : 0.0) + ((p.x > 0.0) != (p.z > 0.0) ? 10.0 : 0.0)",
         lambda P: np.where((X(P) > 0) == (Y(P) > 0), 1.0, 0.0) + np.where((X(P) > 0) != (Z(P) > 0), 10.0, 0.0),
         points="ties"),
    case("comparisons", "float(p.x < p.y) + 2.0 * float(p.x <= p.y) + 4.0 * float(p.x > p.y) "
         "+ 8.0 * float(p.x >= p.y) + 16.0 * float(p.x == p.y) + 32.0 * float(p.x != p.y)",
         lambda P: sum(w * (op(X(P), Y(P))).astype(float) for w, op in
                       [(1, np.less), (2, np.less_equal), (4, np.greater), (8, np.greater_equal), (16, np.equal),
                        (32, np.not_equal)]),
         points="ties"),
    case("compare_int_float", "float(int(p.x * 2.0) < p.y * 2.0) + 2.0 * float(int(p.x * 2.0) == 1)",
         lambda P: (trunc_int(X(P) * 2.0) < Y(P) * 2.0) + 2.0 * (trunc_int(X(P) * 2.0) == 1), points="ties"),
    case("compare_int_uint_converts_to_uint", "(-1 < 1u ? 1.0 : 0.0) + (int(p.x) - 1 > 0u ? 10.0 : 0.0)",
         lambda P: np.where(wrap_u32(trunc_int(X(P)) - 1) > 0, 10.0, 0.0), points="ints"),
    case("true_false", "(true ? 1.0 : 2.0) + (false ? 10.0 : 20.0) + float(true && !false)", const(22.0)),
    # blocks and let
    case("let_block", "{ let a = p.x * 2.0; let b = a + p.y; a * b }",
         lambda P: (2.0 * X(P)) * (2.0 * X(P) + Y(P))),
    case("let_shadow_inner_block", "{ let a = p.x; let b = { let a = p.y * 10.0; a + 1.0 }; a + b }",
         lambda P: X(P) + 10.0 * Y(P) + 1.0),
    case("let_shadow_point", "{ let p = p.zxy * 2.0; p.x }", lambda P: 2.0 * Z(P)),
    case("block_in_expression", "1.0 + { let a = p.x; a * a } * 2.0", lambda P: 1.0 + 2.0 * X(P) ** 2),
    case("let_typed", "{ let n: float = 3; let u: uint = 5; let v: vec3 = p * n; v.y + float(u) }",
         lambda P: 3.0 * Y(P) + 5.0),
    case("let_shadows_param_and_const", "{ let s = p.x; let K = p.y; s + K }", lambda P: X(P) + Y(P),
         prelude="param s: float = 2.0; const K = 3.0; fn unused_s() = s;"),
    # int arithmetic: literals and casts only
    case("int_cast_truncates", "float(int(p.x * 1000.0)) + 0.5 * float(int(-p.y * 3.0))",
         lambda P: trunc_int(X(P) * 1000.0) + 0.5 * trunc_int(-Y(P) * 3.0), points="grid"),
    case("int_mul_wraps", "float(int(p.x) * int(p.y))", lambda P: wrap_i32(trunc_int(X(P)) * trunc_int(Y(P))),
         points="big", rtol32=1e-7),
    case("int_mul_wraps_literal", "float(int(p.z) * 65536 * 65536 + int(p.x) * 1000003)",
         lambda P: wrap_i32(trunc_int(Z(P)) * 65536 * 65536 + trunc_int(X(P)) * 1000003), points="big", rtol32=1e-7),
    case("int_add_wraps", "float(2147483647 + int(p.x))", lambda P: wrap_i32(2147483647 + trunc_int(X(P))),
         points="ints", rtol32=1e-7),
    case("int_neg_wraps", "float(-(int(p.x) - 2147483647 - 1))", lambda P: wrap_i32(-(trunc_int(X(P)) - 2**31)),
         points="ints", rtol32=1e-7),
    case("int_literal_wrap_folded", "float(2147483647 + 1) + float(-2147483647 - 2)", const(-1.0)),
    case("int_div_truncates", "float(int(p.x) / int(p.y))",
         lambda P: c_div(trunc_int(X(P)), trunc_int(Y(P))), points="ints"),
    case("int_rem_sign_of_dividend", "float(int(p.x) % int(p.y))",
         lambda P: c_rem(trunc_int(X(P)), trunc_int(Y(P))), points="ints"),
    case("int_div_rem_by_zero_at_run_time", "float(int(p.x) / (int(p.y) * 0)) + 10.0 * float(int(p.x) % (int(p.z) * 0))",
         const(0.0), points="ints"),
    case("int_min_div_minus_one", "float((-2147483647 - 1) / int(p.x)) + 0.5 * float((-2147483647 - 1) % int(p.x))",
         lambda P: wrap_i32(c_div(-(2**31), trunc_int(X(P)))) + 0.5 * c_rem(-(2**31), trunc_int(X(P))),
         points="ints", rtol32=1e-7),
    case("int_div_rem_folded", "float(-7 / 2) + 100.0 * float(-7 % 2) + 1000.0 * float(7 % -2)",
         const(-3 - 100 + 1000)),
    case("uint_wraps", "float(0u - uint(int(p.x))) + 0.5 * float(uint(int(p.y)) * 3000000000u)",
         lambda P: wrap_u32(-trunc_int(X(P))) + 0.5 * wrap_u32(trunc_int(Y(P)) * 3000000000), points="ints",
         rtol32=1e-7),
    case("uint_from_negative_int", "float(uint(int(p.x)))", lambda P: wrap_u32(trunc_int(X(P))), points="ints",
         rtol32=1e-7),
    case("int_mixed_with_uint_is_uint", "float(int(p.x) + 4000000000u)",
         lambda P: wrap_u32(trunc_int(X(P)) + 4000000000), points="ints", rtol32=1e-7),
    case("uint_div_rem", "float(uint(int(p.x) + 12) / uint(int(p.y) + 12)) + 0.5 * float(uint(int(p.x) + 12) % uint(int(p.z) + 12))",
         lambda P: c_div(trunc_int(X(P)) + 12, trunc_int(Y(P)) + 12) + 0.5 * c_rem(trunc_int(X(P)) + 12, trunc_int(Z(P)) + 12),
         points="ints"),
    case("uint_literals", "float(0xFFu) + float(7u) + float(0x2A) + 0.5 * float(0x9E3779B9u)",
         const(255 + 7 + 42 + 0.5 * 0x9E3779B9)),
    case("shl", "float(int(p.x) << int(p.y))", lambda P: wrap_i32(shl32(trunc_int(X(P)), trunc_int(Y(P)))),
         points="ints", rtol32=1e-7),
    case("shl_amount_mod_32", "float(int(p.x) << (int(p.y) + 32)) + 0.5 * float(1 << 31)",
         lambda P: wrap_i32(shl32(trunc_int(X(P)), trunc_int(Y(P)))) - 2.0**30, points="ints", rtol32=1e-7),
    case("shr_arithmetic_int", "float(int(p.x) * 1000 >> int(p.y))",
         lambda P: np.right_shift(trunc_int(X(P)) * 1000, trunc_int(Y(P)) % 32), points="ints"),
    case("shr_logical_uint", "float(uint(int(p.x) * 1000) >> uint(int(p.y)))",
         lambda P: np.right_shift(wrap_u32(trunc_int(X(P)) * 1000), trunc_int(Y(P)) % 32), points="ints",
         rtol32=1e-7),
    case("shift_folded", "float(-16 >> 2) + 10.0 * float(0x80000000u >> 28u) + 1000.0 * float(3 << 33)",
         const(-4 + 80 + 6000)),
    case("bitwise_int", "float(int(p.x) & int(p.y)) + 100.0 * float(int(p.x) | int(p.z)) + 10000.0 * float(int(p.y) ^ int(p.z))",
         lambda P: (np.bitwise_and(trunc_int(X(P)), trunc_int(Y(P))) + 100.0 * np.bitwise_or(trunc_int(X(P)), trunc_int(Z(P)))
                    + 10000.0 * np.bitwise_xor(trunc_int(Y(P)), trunc_int(Z(P)))), points="ints"),
    case("bitwise_not", "float(~int(p.x)) + 0.5 * float(~uint(int(p.y)))",
         lambda P: ~trunc_int(X(P)) + 0.5 * wrap_u32(~trunc_int(Y(P))), points="ints", rtol32=1e-7),
    case("bitwise_uint", "float(uint(int(p.x)) & 0xFFFF0000u) + 0.5 * float(uint(int(p.y)) ^ 0x0F0F0F0Fu)",
         lambda P: np.bitwise_and(wrap_u32(trunc_int(X(P))), 0xFFFF0000) + 0.5 * np.bitwise_xor(wrap_u32(trunc_int(Y(P))), 0x0F0F0F0F),
         points="ints", rtol32=1e-7),
    case("bitwise_precedence", "float(5 & 3 | 8 ^ 1) + 100.0 * float(int(p.x) & 6 ^ int(p.y) | 1)",
         lambda P: 9.0 + 100.0 * ((trunc_int(X(P)) & 6) ^ trunc_int(Y(P)) | 1), points="ints"),
    case("int_min_max_clamp", "float(min(int(p.x), int(p.y))) + 100.0 * float(max(int(p.x), -2)) + 10000.0 * float(clamp(int(p.z), -3, 5))",
         lambda P: (np.minimum(trunc_int(X(P)), trunc_int(Y(P))) + 100.0 * np.maximum(trunc_int(X(P)), -2)
                    + 10000.0 * np.clip(trunc_int(Z(P)), -3, 5)), points="ints"),
    case("int_abs_sign", "float(abs(int(p.x))) + 100.0 * float(sign(int(p.y))) + 1000.0 * float(abs(-2147483647 - 1) == -2147483647 - 1)",
         lambda P: np.abs(trunc_int(X(P))) + 100.0 * np.sign(trunc_int(Y(P))) + 1000.0, points="ints"),
    case("uint_min_max", "float(max(uint(int(p.x)), 7u)) + 0.5 * float(min(uint(int(p.y)), 7u))",
         lambda P: np.maximum(wrap_u32(trunc_int(X(P))), 7) + 0.5 * np.minimum(wrap_u32(trunc_int(Y(P))), 7),
         points="ints", rtol32=1e-7),
    case("casts", "float(int(-2.7)) + 10.0 * float(int(2.7)) + 100.0 * float(bool(p.x)) + 1000.0 * float(int(p.y > 0.0)) "
         "+ 10000.0 * float(uint(true)) + 100000.0 * float(bool(int(p.z)))",
         lambda P: -2 + 20 + 100.0 * (X(P) != 0) + 1000.0 * (Y(P) > 0) + 10000.0 + 100000.0 * (trunc_int(Z(P)) != 0),
         points="grid"),
    case("cast_bool_of_uint", "float(bool(uint(int(p.x)))) + float(int(false))", lambda P: (X(P) != 0).astype(float),
         points="ints"),
    # hashes and random numbers
    case("hash3_high_bits", "float(hash3(int(p.x), int(p.y), int(p.z)) / 65536u)",
         lambda P: (np_hash3(trunc_int(X(P)), trunc_int(Y(P)), trunc_int(Z(P))) // 65536).astype(float), points="big",
         rtol32=0.0, atol32=0.0),
    case("hash3_low_bits", "float(hash3(int(p.x), int(p.y), int(p.z)) % 65536u)",
         lambda P: (np_hash3(trunc_int(X(P)), trunc_int(Y(P)), trunc_int(Z(P))) % 65536).astype(float), points="ints",
         rtol32=0.0, atol32=0.0),
    case("hash3_folded", "float(hash3(1, 2, 3) / 65536u) + float(hash3(-1, 2, -3) % 65536u) / 65536.0",
         const(int(np_hash3(1, 2, 3)[0]) // 65536 + (int(np_hash3(-1, 2, -3)[0]) % 65536) / 65536.0), rtol32=1e-7),
    case("hash3_uint_args", "float(hash3(uint(int(p.x)), 5u, int(p.y)) % 4096u)",
         lambda P: (np_hash3(trunc_int(X(P)), 5, trunc_int(Y(P))) % 4096).astype(float), points="ints",
         rtol32=0.0, atol32=0.0),
    case("rnd", "rnd(hash3(int(p.x), int(p.y), int(p.z)), 0) + 10.0 * rnd(uint(int(p.x)), int(p.y))",
         lambda P: (np_rnd(np_hash3(trunc_int(X(P)), trunc_int(Y(P)), trunc_int(Z(P))), 0)
                    + 10.0 * np_rnd(trunc_int(X(P)), trunc_int(Y(P)))), points="big", rtol32=1e-7, atol32=0.0),
    case("rnd_extremes", f"rnd({T_MAX}u, 0) + 10.0 * rnd({T_ZERO}u, 0) + 100.0 * rnd({T_MAX}u - 0x9E3779B9u, 1u)",
         const(101.0 * (1.0 - 2.0**-24)), rtol32=1e-7),
    # cell reductions
    case("cells2_spheres", "min c in cells2(p * 3.0) { length(c.cell + c.rand3(0) - p * 3.0) }",
         lambda P: reduce_ref("min", P * 3.0, 2, lambda q: np.linalg.norm(q + np_rand3(q) - P * 3.0, axis=1)),
         points="wide", atol32=1e-5),
    case("cells3_max_rand", "max c in cells3(p * 2.0) { c.rand(1) }",
         lambda P: reduce_ref("max", P * 2.0, 3, lambda q: np_rnd(np_hash3(q[:, 0], q[:, 1], q[:, 2]), 1)),
         points="wide"),
    case("cells3_sum_coords", "sum c in cells3(p) { float(c.ix) + 100.0 * float(c.iy) + 10000.0 * float(c.iz) }",
         lambda P: reduce_ref("sum", P, 3, lambda q: q[:, 0] + 100.0 * q[:, 1] + 10000.0 * q[:, 2]), points="wide",
         rtol32=1e-6),
    case("cells2_min_max_coords", "(min c in cells2(p) { c.cell.x + 100.0 * c.cell.y }) + 10000.0 * (max c in cells2(p) { float(c.iz) })",
         lambda P: np.minimum(np.floor(X(P) + 0.5) - 1 + 100.0 * (np.floor(Y(P) + 0.5) - 1), np_reach(P, 2))
         + 10000.0 * np.floor(Z(P) + 0.5),
         points="grid"),
    case("cells3_hash_field", "sum c in cells3(p * 1.5) { float(c.hash % 1024u) - float(hash3(c.ix, c.iy, c.iz) % 1024u) + float(c.hash / 4194304u) }",
         lambda P: reduce_ref("sum", P * 1.5, 3, lambda q: (np_hash3(q[:, 0], q[:, 1], q[:, 2]) // 4194304).astype(float)),
         points="wide", rtol32=1e-6),
    case("cells2_rand3_components", "sum c in cells2(p * 2.0) { dot(c.rand3(4), vec3(1.0, 10.0, 100.0)) - 111.0 * c.rand(5) }",
         lambda P: reduce_ref("sum", P * 2.0, 2, lambda q: np_rand3(q, 4) @ [1.0, 10.0, 100.0]
                              - 111.0 * np_rnd(np_hash3(q[:, 0], q[:, 1], q[:, 2]), 5)),
         points="wide", rtol32=1e-4, atol32=1e-4),
    case("sum_where_counts_passing", "sum c in cells3(p * 2.0) where c.ix + c.iy > 0 { 1.0 }",
         lambda P: reduce_ref("sum", P * 2.0, 3, lambda q: 1.0, where=lambda q: q[:, 0] + q[:, 1] > 0), points="wide"),
    case("sum_where_none_pass_is_zero", "sum c in cells3(p) where c.ix > 100 { 1.0 }", const(0.0), points="wide"),
    case("sum_where_else", "sum c in cells3(p * 2.0) where c.ix > 0 && c.iy > 0 { float(c.iz) } else -0.5",
         lambda P: reduce_ref("sum", P * 2.0, 3, lambda q: q[:, 2].astype(float),
                              where=lambda q: (q[:, 0] > 0) & (q[:, 1] > 0), fallback=-0.5), points="wide"),
    case("min_where_else", "min c in cells3(p * 2.0) where (c.hash & 3u) == 0u { length(c.cell + 0.5 - p * 2.0) } else -1.0",
         lambda P: reduce_ref("min", P * 2.0, 3, lambda q: np.linalg.norm(q + 0.5 - P * 2.0, axis=1),
                              where=lambda q: np_hash3(q[:, 0], q[:, 1], q[:, 2]) % 4 == 0, fallback=-1.0),
         points="wide"),
    case("max_where_else_of_point", "max c in cells2(p * 4.0) where c.ix > c.iy { c.rand(0) } else p.z",
         lambda P: reduce_ref("max", P * 4.0, 2, lambda q: np_rnd(np_hash3(q[:, 0], q[:, 1], q[:, 2]), 0),
                              where=lambda q: q[:, 0] > q[:, 1], fallback=Z(P)), points="wide"),
    case("reduction_nested", "min c in cells2(p) { max d in cells2(p + c.cell * 0.5) { length(d.cell - c.cell - p) } }",
         lambda P: reduce_ref("min", P, 2, lambda q: reduce_ref(
             "max", P + q * 0.5, 2, lambda r: np.linalg.norm(r - q - P, axis=1))), points="wide", atol32=1e-5),
    case("reduction_in_expression", "2.0 * (sum c in cells2(p) { 1.0 }) + (min c in cells3(p) { float(c.ix) })",
         lambda P: 16.0 + np.minimum(np.floor(X(P)) - 1.0, np_reach(P, 3)), points="wide"),
    case("else_extends_right", "min c in cells3(p) where c.ix > 1000 { 1.0 } else 0.5 + p.x",
         lambda P: np.minimum(0.5 + X(P), np_reach(P, 3))),
    Case("reduction_in_function_twice", "fn near(x: vec3) = min c in cells2(x) { length(c.cell + c.rand3(0) - x) };\n"
         "sdf f(p) = near(p * 2.0) + 10.0 * near(p * 3.0);\n",
         lambda P: sum(w * reduce_ref("min", P * s, 2, lambda q, s=s: np.linalg.norm(q + np_rand3(q) - P * s, axis=1))
                       for w, s in ((1.0, 2.0), (10.0, 3.0))), points="wide", atol32=1e-4),
    case("reduction_constant_center", "(min c in cells2(vec3(0.2, 1.7, -0.6)) { length(c.cell) }) + p.x",
         lambda P: min(np.sqrt(2.0), 0.6) + X(P)),  # clamped to the reach at the centre: 0.6
    # lexical forms; signed zeros are distinct constants
    Case("literals_and_comments", "// a comment\nsdf f(p) = 1. + .5 /* block\n comment */ + 1e-3 + 2.5E+1 + 3e0 * p.x;\n",
         lambda P: 1.0 + 0.5 + 1e-3 + 25.0 + 3.0 * X(P)),
    case("negative_zero_constant_not_merged", "(1.0 / (0.0 * -1.0) < 0.0 ? 1.0 : 0.0) + (1.0 / 0.0 > 0.0 ? 10.0 : 0.0)",
         const(11.0)),
    # functions (inlined), consts, params
    Case("functions", "fn sq(x: float) = x * x;\n"
         "fn g(v: vec3, k: float) -> float { let s = sin(v * k); s.x * s.y + k }\n"
         "sdf f(p) = g(p, 2) + sq(p.z);\n",
         lambda P: np.sin(2.0 * X(P)) * np.sin(2.0 * Y(P)) + 2.0 + Z(P) ** 2),
    Case("function_return_conversion", "fn one() -> float = 1;\nfn twice(v: vec3) -> vec3 = v * 2;\n"
         "sdf f(p) = one() + twice(p).z;\n", lambda P: 1.0 + 2.0 * Z(P)),
    Case("function_calls_function", "fn a(x: float) = x + 1.0;\nfn b(x: float) = a(x) * a(x * 2.0);\n"
         "sdf f(p) = b(p.x) - b(p.y);\n", lambda P: (X(P) + 1) * (2 * X(P) + 1) - (Y(P) + 1) * (2 * Y(P) + 1)),
    Case("function_sees_param_and_const", "param s: float = 2.0;\nconst K = 3.0;\nconst V: vec3 = vec3(1, 2, 3) * K;\n"
         "fn h(x: float) = x * s + K;\nsdf f(p) = h(p.x) + dot(p, V);\n",
         lambda P: 2.0 * X(P) + 3.0 + P @ [3.0, 6.0, 9.0]),
    Case("function_shadows_builtin", "fn abs(x: float) -> float = x * 2.0;\nsdf f(p) = abs(p.x);\n",
         lambda P: 2.0 * X(P)),
    Case("function_int_params", "fn m(a: int, b: int) -> int = a * b % 7;\nsdf f(p) = float(m(int(p.x), int(p.y) + 3));\n",
         lambda P: c_rem(trunc_int(X(P)) * (trunc_int(Y(P)) + 3), 7), points="ints"),
    Case("declaration_order_free", "sdf f(p) = late(p.x) + LATE;\nfn late(x: float) = x * 3.0;\nconst LATE = 0.5;\n",
         lambda P: 3.0 * X(P) + 0.5),
    Case("builtin_constants", "const TWO_PI = 2.0 * PI;\nsdf f(p) = PI + TAU * p.x - TWO_PI * p.y;\n",
         lambda P: np.pi + 2.0 * np.pi * X(P) - 2.0 * np.pi * Y(P)),
    Case("param_named_float", "param float: float = 2.0;\nsdf f(p) = float(1) * float + float(int(p.x * 4.0));\n",
         lambda P: 2.0 + trunc_int(X(P) * 4.0), points="grid"),
    Case("second_entry", "sdf first(p) = p.x;\nsdf second(p: vec3) { let q = p * 2.0; q.x < 0.0 ? -q.x : q.x }\n",
         lambda P: np.abs(2.0 * X(P)), entries=("second",)),
    Case("params_defaults", "param a: vec3 = vec3(1, 2, 3);\nparam M: mat3 = mat3(1, 2, 3, 4, 5, 6, 7, 8, 10);\n"
         "param s: float = 0.5 in [0.0, 1.0];\nsdf f(p) = dot(M * p, a) + s;\n",
         lambda P: (P @ M0.T) @ [1.0, 2.0, 3.0] + 0.5),
    Case("params_overridden", "param a: vec3 = vec3(1, 2, 3);\nparam M: mat3 = mat3(1, 2, 3, 4, 5, 6, 7, 8, 10);\n"
         "param s: float = 0.5 in [0.0, 1.0];\nsdf f(p) = dot(M * p, a) + s;\n",
         lambda P: (P @ np.array([[0.5, -1, 2], [3, 0, 1], [-2, 1, 4]]).T) @ [-1.0, 0.5, 2.0] + 0.25,
         params={"a": (-1.0, 0.5, 2.0), "M": (0.5, -1, 2, 3, 0, 1, -2, 1, 4), "s": 0.25}),
    Case("params_vec2_and_partial_override", "param v: vec2 = vec2(0.5, 2);\nparam k: float = 3.0;\n"
         "sdf f(p) = dot(p.xy, v) * k;\n", lambda P: (X(P) * 0.5 + Y(P) * 2.0) * -1.5, params={"k": -1.5}),
    Case("param_in_reduction", "param scale: float = 2.0;\nparam r: float = 0.1;\n"
         "sdf f(p) = min c in cells2(p * scale) { length(c.cell + c.rand3(0) - p * scale) - r };\n",
         lambda P: reduce_ref("min", P * 3.5, 2, lambda q: np.linalg.norm(q + np_rand3(q) - P * 3.5, axis=1) - 0.2),
         params={"scale": 3.5, "r": 0.2}, points="wide", atol32=1e-5),
    # the standard library
    case("stdlib_sd_sphere", "sd_sphere(p, 0.5)", lambda P: np.linalg.norm(P, axis=1) - 0.5,
         prelude="import shapes;", points="wide"),
    case("stdlib_sd_box", "sd_box(p, vec3(0.5, 0.3, 0.2))",
         lambda P: (lambda q: np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))(
             np.abs(P) - [0.5, 0.3, 0.2]), prelude="import shapes;", points="wide"),
    case("stdlib_sd_box_inside", "sd_box(p * 0.2, vec3(1.0, 0.9, 0.8))",
         lambda P: (lambda q: np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))(
             np.abs(P * 0.2) - [1.0, 0.9, 0.8]), prelude="import shapes;", points="wide"),
    case("stdlib_sd_round_box", "sd_round_box(p, vec3(0.5, 0.4, 0.3), 0.1)",
         lambda P: (lambda q: np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0))(
             np.abs(P) - [0.4, 0.3, 0.2]) - 0.1, prelude="import shapes;", points="wide"),
    case("stdlib_sd_torus", "sd_torus(p, 1.0, 0.25)",
         lambda P: np.hypot(np.hypot(X(P), Z(P)) - 1.0, Y(P)) - 0.25, prelude="import shapes;", points="wide"),
    case("stdlib_sd_capsule", "sd_capsule(p, vec3(-1, 0, 0), vec3(1, 1, 0), 0.2)",
         lambda P: (lambda pa, ba: np.linalg.norm(pa - ba * np.clip(pa @ ba / (ba @ ba), 0, 1)[:, None], axis=1) - 0.2)(
             P - [-1.0, 0.0, 0.0], np.array([2.0, 1.0, 0.0])), prelude="import shapes;", points="wide"),
    case("stdlib_sd_plane", "sd_plane(p, vec3(0, 0.6, 0.8))", lambda P: 0.6 * Y(P) + 0.8 * Z(P),
         prelude="import shapes;"),
    case("stdlib_tpms", "gyroid(p * 3.0) + 10.0 * schwarz_p(p * 2.0) + 100.0 * schwarz_d(p)",
         lambda P: ((lambda s, c: s[:, 0] * c[:, 1] + s[:, 1] * c[:, 2] + s[:, 2] * c[:, 0])(np.sin(3 * P), np.cos(3 * P))
                    + 10.0 * np.cos(2 * P).sum(axis=1)
                    + 100.0 * (lambda s, c: s[:, 0] * s[:, 1] * s[:, 2] + s[:, 0] * c[:, 1] * c[:, 2]
                               + c[:, 0] * s[:, 1] * c[:, 2] + c[:, 0] * c[:, 1] * s[:, 2])(np.sin(P), np.cos(P))),
         prelude="import tpms;", rtol32=1e-4, atol32=1e-4),
]


def by_name(name: str) -> Case:
    for c in CASES:
        if c.name == name:
            return c
    raise KeyError(name)


__all__ = ["CASES", "Case", "POINTS", "by_name", "neighbourhood", "np_hash3", "np_pcg", "np_rnd", "np_rand3",
           "reduce_ref", "rot_y"]


def brute_force_spheres(x: np.ndarray, centre, radius, reach: int = 3) -> np.ndarray:
    """The distance from points x (cell units) to every sphere of a hashed cloud in the
    (2 reach + 1)^3 cells around each point: centre(q, t) and radius(t) give each cell's sphere
    from its integer coordinates q and its hash t (the builtin hash3), computed here with numpy."""
    base = np.floor(x).astype(np.int64)
    best = np.full(len(x), np.inf)
    span = range(-reach, reach + 1)
    for dz in span:
        for dy in span:
            for dx in span:
                q = base + np.array([dx, dy, dz])
                t = np_hash3(q[:, 0], q[:, 1], q[:, 2])
                best = np.minimum(best, np.linalg.norm(centre(q, t) - x, axis=1) - radius(t))
    return best
