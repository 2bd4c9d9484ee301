"""The grid functions of the generated code (P_grid in C and OpenCL): coordinates computed
in-kernel, the same values as the reference at the same points, in x-fastest order."""

from __future__ import annotations

import ctypes
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_backends import require

import sdflang
from sdflang.backends import Options, emit, runners

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("backend", ["c", "opencl"])
@pytest.mark.parametrize("double", [False, True])
def test_grid_matches_the_reference_at_the_grid_points(backend, double):
    prog = sdflang.load(ROOT / "examples/dataset/gyroid_5d.sdf")
    origin, spacing, shape = (-0.3, -0.2, 0.1), (0.011, 0.013, 0.017), (23, 17, 9)
    try:
        got = runners.evaluate_grid(backend, prog, origin, spacing, shape, params={"eta": 40.0}, double=double)
    except runners.BackendUnavailable as exc:
        pytest.skip(f"{backend} unavailable: {exc.diagnostics[0].message}")
    assert got.shape == (9, 17, 23)
    # independent of evaluate_grid's numpy path: the points written out by hand
    k, j, i = 4, 11, 19
    dtype = np.float64 if double else np.float32
    p = np.array([[dtype(-0.3) + dtype(0.011) * dtype(i), dtype(-0.2) + dtype(0.013) * dtype(j),
                   dtype(0.1) + dtype(0.017) * dtype(k)]])
    want = prog.evaluate(p, params={"eta": 40.0}, double=double)[0]
    tol = 1e-12 if double else 2e-6
    assert got[k, j, i] == pytest.approx(float(want), abs=tol)
    ref = runners.evaluate_grid("numpy", prog, origin, spacing, shape, params={"eta": 40.0}, double=double)
    np.testing.assert_allclose(got, ref, rtol=1e-9 if double else 2e-4, atol=1e-12 if double else 2e-6)


def test_grid_on_a_cell_reduction_and_errors():
    prog = sdflang.load(ROOT / "examples/dataset/spheres_2d.sdf")
    a = runners.evaluate_grid("c", prog, (0, 0, 0), (0.02, 0.02, 0.02), (8, 8, 8))
    b = runners.evaluate_grid("opencl", prog, (0, 0, 0), (0.02, 0.02, 0.02), (8, 8, 8))
    ref = runners.evaluate_grid("numpy", prog, (0, 0, 0), (0.02, 0.02, 0.02), (8, 8, 8))
    np.testing.assert_allclose(a, ref, atol=2e-6)
    np.testing.assert_allclose(b, ref, atol=2e-6)
    with pytest.raises(sdflang.SdfError, match="at least 1"):
        runners.evaluate_grid("c", prog, (0, 0, 0), (1, 1, 1), (0, 4, 4))
    with pytest.raises(sdflang.SdfError, match="no grid function"):
        runners.evaluate_grid("glsl", prog, (0, 0, 0), (1, 1, 1), (2, 2, 2))


# --- the C grid function: row prefix, per-cell hoisting, vectorization ------------------------------
DATASET = ROOT / "examples" / "dataset"
ROWS = """
param eta: float = 3.7 in [1.0, 50.0];
param r: float = 0.3;
param w: vec3 = vec3(1.0, 2.0, 0.5);

// row-invariant parts of every kind: a whole reduction over y and z, sincos, int and uint casts,
// and reductions over x whose cells have y/z parts (hashes, a where condition, a nested reduction)
sdf rows(p) {
    let x = eta * p;
    let q = vec3(0.25, x.y, x.z);
    let yz = min c in cells2(q) { length(c.cell + c.rand3(0) - q) };
    let s = sum c in cells3(x) where c.rand(3) > 0.3 && c.iy % 2 == 0 { c.rand(1) * float(c.iz) };
    let m = max c in cells2(x) where c.iz > int(x.y) { length(c.cell + c.rand3(4) - x) } else sin(x.z);
    let t = sin(x.y * w.y) * cos(x.y * w.y) + float(int(x.y * 3.0)) + float(uint(abs(x.z) * 5.0) % 7u);
    yz + 0.1 * s + 0.5 * m + t * 0.01 - r
}

// the inner reduction's body has a part that does not depend on the outer cell
sdf nested(p) {
    let x = eta * p;
    min c in cells2(x) { min d in cells2(vec3(0.5, x.y, x.z) * 2.0) { length(d.cell - vec3(0.5, x.y, x.z) * 2.0) + c.rand(0) } }
}

sdf no_x(p) = sin(p.y * eta) * cos(p.z * w.z) - r;

sdf only_x(p) = min c in cells2(vec3(eta * p.x, 0.5, 0.5)) { length(c.cell + c.rand3(0) - vec3(eta * p.x, 0.5, 0.5)) } - r;

sdf no_params(p) = length(p) - 0.5;
"""
ROW_ENTRIES = ("rows", "nested", "no_x", "only_x", "no_params")
# spec/abi.md's recommended flags, with every warning an error
SPEC_FLAGS = ["-O3", "-march=native", "-std=c99", "-fno-math-errno", "-fno-trapping-math", "-mprefer-vector-width=512",
              "-fopenmp", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared"]
ORIGIN, SPACING, SHAPE = (-1.3, -0.7, -0.45), (0.037, 0.061, 0.083), (37, 11, 7)  # 37: vector loop and remainder


def _grid_programs() -> list[tuple[sdflang.Program, str | None]]:
    rows = sdflang.loads(ROWS, "rows.sdf")
    return ([(sdflang.load(DATASET / "spheres_2d.sdf"), None), (sdflang.load(DATASET / "gyroid_3d.sdf"), None)]
            + [(rows, e) for e in ROW_ENTRIES])


def _compile_grids(tmp_path: Path, items, double: bool, math: str):
    """One library with each item's P_grid (prefix tN) behind run_tN(values, params, grid, nx, ny, nz)."""
    real = "double" if double else "float"
    src = ""
    for i, (prog, entry) in enumerate(items):
        p = f"t{i}"
        src += emit(prog, entry, Options("c", prefix=p, double=double, math=math))
        sig = f"void run_{p}({real} *v, const {p}_params *q, const {real} *g, long nx, long ny, long nz)"
        src += f"\n{sig};\n{sig} {{\n    {p}_grid(v, q, g[0], g[1], g[2], g[3], g[4], g[5], nx, ny, nz);\n}}\n"
    (tmp_path / "grids.c").write_text(src, encoding="utf-8")
    proc = subprocess.run([runners.c_compiler(), *SPEC_FLAGS, "-o", str(tmp_path / "grids.so"),
                           str(tmp_path / "grids.c"), "-lm"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return ctypes.CDLL(str(tmp_path / "grids.so"))


def _run_grid(lib, i: int, prog, params, double: bool) -> np.ndarray:
    dtype = np.float64 if double else np.float32
    nx, ny, nz = SHAPE
    out = np.empty(nx * ny * nz, dtype=dtype)
    struct = runners.flat_params(prog, prog.param_values(params), dtype)
    g = np.array(ORIGIN + SPACING, dtype=dtype)
    fn = getattr(lib, f"run_t{i}")
    fn.restype = None
    ptr = ctypes.c_void_p
    fn(ptr(out.ctypes.data), ptr(struct.ctypes.data), ptr(g.ctypes.data), ctypes.c_long(nx), ctypes.c_long(ny),
       ctypes.c_long(nz))
    return out


def _grid_points(double: bool) -> np.ndarray:
    """origin + spacing * (i, j, k) in the target precision, x fastest: the points P_grid evaluates."""
    dtype = np.float64 if double else np.float32
    o, s = [dtype(v) for v in ORIGIN], [dtype(v) for v in SPACING]
    nx, ny, nz = SHAPE
    k, j, i = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    return np.stack([o[0] + s[0] * i.astype(dtype), o[1] + s[1] * j.astype(dtype), o[2] + s[2] * k.astype(dtype)],
                    axis=-1).reshape(-1, 3)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """NaN where the other is NaN, elsewhere the same bits (so -0 and +0 differ)."""
    nan = np.isnan(a)
    uint = np.uint64 if a.dtype == np.float64 else np.uint32
    return bool(np.array_equal(nan, np.isnan(b)) and np.array_equal(a[~nan].view(uint), b[~nan].view(uint)))


@pytest.mark.parametrize("double, math", [(False, "fast"), (False, "precise"), (True, "precise")])
def test_c_grid_is_the_entry_bit_for_bit(tmp_path, double, math):
    """P_grid (row prefix, per-cell arrays, one sqrt per min/max of lengths), built with spec/abi.md's
    flags and OpenMP, computes at every grid point the bits the entry function computes there
    (runners' separately built per-point library): at the defaults, where the cell coordinates
    saturate (eta = 3e9), where float32 squares overflow (1e30) and with a NaN param; and the values
    of the reference evaluator (bit for bit under --math fast, its model)."""
    require("c")
    items = _grid_programs()
    lib = _compile_grids(tmp_path, items, double, math)
    pts = _grid_points(double)
    for i, (prog, entry) in enumerate(items):
        for params in (None, {"eta": 3.0e9}, {"eta": 1.0e30}, {"eta": float("nan")}):
            label = f"{prog.path} {entry} {params}"
            got = _run_grid(lib, i, prog, params, double)
            want = runners.evaluate("c", prog, pts, entry=entry, params=params, double=double, math=math)
            assert same_bits(got, want), label
            ref = prog.evaluate(pts, entry=entry, params=params, double=double, math=math)
            if math == "fast":
                assert same_bits(got, ref), label
            elif params is None:
                np.testing.assert_allclose(got, ref, rtol=1e-12 if double else 1e-5, atol=1e-12 if double else 1e-6,
                                           err_msg=label)


def _grid_function(text: str, prefix: str) -> tuple[str, str]:
    """The generated P_grid split at its inner loop: (everything before it, the loop over i)."""
    start = text.index(f"static inline void {prefix}_grid(")
    loop = text.index("for (int32_t i = 0; i < n32; ++i) {", start)
    return text[start:loop], text[loop:text.index("for (long i = n32; i < nx; ++i)", loop)]


def test_c_grid_hoists_what_does_not_depend_on_x():
    gyroid = emit(sdflang.load(DATASET / "gyroid_3d.sdf"), None, Options("c"))
    before, loop = _grid_function(gyroid, "gyroid_3d")
    assert before.count("sdf_fast_sincos(") == 2 and loop.count("sdf_fast_sincos(") == 1  # y and z per row
    spheres = emit(sdflang.load(DATASET / "spheres_2d.sdf"), None, Options("c"))
    before, loop = _grid_function(spheres, "spheres_2d")
    # the y and z cell coordinates (with their saturating conversions) once per row and cell
    assert "sdf_f2if(" in before and loop.count("sdf_f2if(") == 1
    assert re.search(r"uint32_t c\d+\[8\];", before) and re.search(r"c\d+\[k1\]", loop)
    # the min of the cells' distances: of their squares, with one sqrt after the cell loop
    assert re.findall(r"sqrtf\(", loop) == ["sqrtf("] and re.search(r"h\d+ \? sqrtf\(a\d+\) :", loop)
    # the entry itself is unchanged: one sqrt per cell
    assert re.search(r"const float v\d+ = sqrtf\(\(v\d+ \* v\d+ \+", spheres[:spheres.index("void spheres_2d_grid(")])


def test_gcc_vectorizes_the_grid_loop(tmp_path):
    """With spec/abi.md's flags GCC vectorizes P_grid's loop over i for both benchmark SDFs, the cell
    reduction of spheres_2d included (its report, -fopt-info-vec)."""
    require("c")
    cc = runners.c_compiler()
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    if "Free Software Foundation" not in version:
        pytest.skip(f"{cc} is not GCC")
    for name in ("spheres_2d", "gyroid_3d"):
        text = emit(sdflang.load(DATASET / f"{name}.sdf"), None, Options("c"))
        line = text[:text.index("for (int32_t i = 0; i < n32; ++i)")].count("\n") + 1
        (tmp_path / f"{name}.h").write_text(text, encoding="utf-8")
        (tmp_path / f"{name}.c").write_text(
            f'#include "{name}.h"\nvoid run(float *v, const {name}_params *p);\n'
            f"void run(float *v, const {name}_params *p) {{ {name}_grid(v, p, -1, -1, -1, 0.01f, 0.01f, 0.01f, 64, 64, 64); }}\n")
        proc = subprocess.run([cc, *SPEC_FLAGS, "-fopt-info-vec-optimized", "-o", str(tmp_path / f"{name}.so"),
                               str(tmp_path / f"{name}.c"), "-lm"], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        assert f"{name}.h:{line}:" in proc.stderr and any(
            f"{name}.h:{line}:" in ln and "loop vectorized" in ln for ln in proc.stderr.splitlines()), proc.stderr


def test_nested_reduction_whose_inner_body_ignores_the_outer_cell():
    """An inner reduction's nodes that do not depend on the outer cell are computed inside the inner
    loop (the emitter used to drop them); every target compiles it, C and OpenCL give the reference."""
    prog = sdflang.loads(ROWS, "rows.sdf")
    for target in ("c", "opencl", "glsl"):
        assert "_eval(" in emit(prog, "nested", Options(target))
    pts = _grid_points(False)
    want = prog.evaluate(pts, entry="nested", math="fast")
    require("c")
    assert same_bits(runners.evaluate("c", prog, pts, entry="nested"), want)
    try:
        got = runners.evaluate("opencl", prog, pts, entry="nested")
    except runners.BackendUnavailable as exc:
        pytest.skip(f"opencl unavailable: {exc.diagnostics[0].message}")
    assert same_bits(got, want)
