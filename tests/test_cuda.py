"""The CUDA target (spec/abi.md, "CUDA hosts"): every example compiles with nvcc to PTX without a
warning, with both kernels and, under --fmad=false, no fused multiply-add in sdflang's own float
math (`fast`; libdevice's functions fuse on their own); and the same file,
compiled by nvcc as a host program (its functions are __host__ __device__), gives the C
header's values bit for bit. Running the kernels needs an NVIDIA GPU, which these machines lack.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import sdflang
from sdflang.backends import Options, emit, runners

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples/dataset").glob("*.sdf")) + [ROOT / "examples/figures/rock_pile.sdf"]


@pytest.fixture(scope="module")
def nvcc() -> str:
    try:
        return runners.nvcc()
    except runners.BackendUnavailable as exc:
        pytest.skip(f"no nvcc: {exc.diagnostics[0].message} (the test extra installs nvidia-cuda-nvcc)")


def _run(cmd: list[str], cwd: Path) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout + proc.stderr


@pytest.mark.parametrize("math", ["fast", "precise"])
@pytest.mark.parametrize("double", [False, True], ids=["float", "double"])
def test_every_example_compiles_to_ptx_quietly_without_fused_multiply_adds(nvcc, tmp_path, math, double):
    """All the examples in one file (one nvcc run; each has its prefix, the prelude is read once)."""
    progs = [sdflang.load(path) for path in EXAMPLES]
    (tmp_path / "e.cu").write_text("\n".join(emit(p, None, Options("cuda", double=double, math=math)) for p in progs))
    log = _run([nvcc, "-ptx", "-arch=compute_75", "--fmad=false", "-o", "e.ptx", "e.cu"], tmp_path)
    assert log == ""
    ptx = (tmp_path / "e.ptx").read_text()
    for prog in progs:
        for kernel in ("kernel", "kernel_soa"):
            assert re.search(rf"^\.visible \.entry {prog.entries[0].name}_{kernel}\(", ptx, re.M), kernel
    if math == "fast" and not double:  # sdflang's own math: the library's (libdevice) uses fma itself
        assert not re.search(r"\bfma\.rn\.f32\b", ptx), "a fused multiply-add"


HOST = r"""
#include <cstdio>
#include <cstdlib>
#include "entry.cu"
int main(int argc, char **argv) {
    FILE *in = std::fopen(argv[1], "rb"), *out = std::fopen(argv[2], "wb");
    long n = std::atol(argv[3]);
    REAL *pts = (REAL *)std::malloc(3 * n * sizeof(REAL)), *vals = (REAL *)std::malloc((n + 1) * sizeof(REAL));
    if (std::fread(pts, sizeof(REAL), 3 * n, in) != (size_t)(3 * n)) return 1;
    PREFIX_params params = PREFIX_defaults();
    for (long i = 0; i < n; ++i) vals[i] = PREFIX_eval(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], &params);
    vals[n] = PREFIX_lipschitz(&params);
    std::fwrite(vals, sizeof(REAL), n + 1, out);
    return 0;
}
"""


@pytest.mark.parametrize("name, double", [("gyroid_3d", False), ("porous_28d", False), ("spheres_2d", True)])
def test_the_cuda_files_host_functions_are_the_c_headers_bits(nvcc, tmp_path, name, double):
    prog = sdflang.load(ROOT / f"examples/dataset/{name}.sdf")
    dtype = np.float64 if double else np.float32
    (tmp_path / "entry.cu").write_text(emit(prog, None, Options("cuda", double=double)))
    (tmp_path / "host.cu").write_text(HOST.replace("PREFIX", name).replace("REAL", "double" if double else "float"))
    log = _run([nvcc, "-std=c++17", "--fmad=false", "-arch=sm_75", "-o", "host", "host.cu"], tmp_path)
    assert log == ""
    pts = np.random.default_rng(5).uniform(-1.5, 1.5, (500, 3)).astype(dtype)
    pts.tofile(tmp_path / "pts.bin")
    _run([str(tmp_path / "host"), "pts.bin", "vals.bin", str(len(pts))], tmp_path)
    got = np.fromfile(tmp_path / "vals.bin", dtype=dtype)
    want = runners.evaluate("c", prog, pts.astype(np.float64), double=double).astype(dtype)
    assert np.array_equal(got[:-1].view(np.uint8), want.view(np.uint8))
    L = runners.evaluate("c", prog, pts[:1].astype(np.float64), double=double, function="lipschitz").astype(dtype)
    assert got[-1] == L[0]
