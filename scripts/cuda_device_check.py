"""Run the CUDA target's kernels on an NVIDIA GPU and compare them with the C header's values.

The machines that run the tests have no GPU, so tests/test_cuda.py compiles the kernels to PTX and
runs the file's host functions; this script is the device check for a machine that has one:

    python scripts/cuda_device_check.py prepare DIR    # here: PTX (nvcc --fmad=false), points, C's values
    python scripts/cuda_device_check.py run DIR        # on the GPU machine: the standard library only

`run` loads each PTX through the CUDA driver API (libcuda, ctypes: no toolkit, no NVRTC, no CuPy),
launches `P_kernel_soa` and `P_kernel` with a rounded-up grid, and compares their values with the C
header's: bit for bit under `--math fast` (sdflang's own math, no fused multiply-adds), within
1e-5 under `--math precise` (libdevice's functions). It prints one line per check and exits 1 when
any differ.
"""

from __future__ import annotations

import array
import ctypes
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
N = 1000
BLOCK = 128


def prepare(out: Path) -> int:
    import subprocess

    import numpy as np

    import sdflang
    from sdflang.backends import Options, emit, runners

    out.mkdir(parents=True, exist_ok=True)
    pts = np.random.default_rng(17).uniform(-1.2, 1.2, (N, 3)).astype(np.float32)
    pts.tofile(out / "points.f32")
    cases = []
    for path in sorted((ROOT / "examples/dataset").glob("*.sdf")):
        prog = sdflang.load(path)
        for math in ("fast", "precise"):
            name = f"{path.stem}-{math}"
            (out / f"{name}.cu").write_text(emit(prog, None, Options("cuda", prefix="scene", math=math)))
            subprocess.run([runners.nvcc(), "-ptx", "-arch=compute_75", "--fmad=false", "-o", str(out / f"{name}.ptx"),
                            str(out / f"{name}.cu")], check=True)
            runners.evaluate("c", prog, pts.astype(np.float64), math=math).astype(np.float32).tofile(out / f"{name}.f32")
            cases.append({"name": name, "exact": math == "fast", "params": runners.flat_params(
                prog, prog.param_values(None), np.float32).tobytes().hex()})
    (out / "cases.json").write_text(json.dumps(cases, indent=1))
    print(f"prepared {len(cases)} cases in {out}")
    return 0


def _check(err: int, what: str) -> None:
    if err != 0:
        raise RuntimeError(f"{what} failed: CUDA error {err}")


def run(src: Path) -> int:
    try:
        cuda = ctypes.CDLL("libcuda.so.1")
    except OSError:
        print("cuda_device_check: no CUDA driver (libcuda.so.1): run this on a machine with an NVIDIA GPU",
              file=sys.stderr)
        return 1
    _check(cuda.cuInit(0), "cuInit")
    dev, ctx = ctypes.c_int(), ctypes.c_void_p()
    _check(cuda.cuDeviceGet(ctypes.byref(dev), 0), "cuDeviceGet")
    name = ctypes.create_string_buffer(256)
    cuda.cuDeviceGetName(name, 256, dev)
    _check(cuda.cuCtxCreate_v2(ctypes.byref(ctx), 0, dev), "cuCtxCreate")
    pts = array.array("f")
    pts.frombytes((src / "points.f32").read_bytes())
    n = len(pts) // 3
    soa = [array.array("f", pts[a::3]) for a in range(3)]
    ok = True

    def alloc(data: bytes | None, size: int) -> ctypes.c_uint64:
        ptr = ctypes.c_uint64()
        _check(cuda.cuMemAlloc_v2(ctypes.byref(ptr), ctypes.c_size_t(size)), "cuMemAlloc")
        if data is not None:
            _check(cuda.cuMemcpyHtoD_v2(ptr, data, ctypes.c_size_t(size)), "cuMemcpyHtoD")
        return ptr

    bufs = {"points": alloc(pts.tobytes(), 12 * n), "x": alloc(soa[0].tobytes(), 4 * n),
            "y": alloc(soa[1].tobytes(), 4 * n), "z": alloc(soa[2].tobytes(), 4 * n), "values": alloc(None, 4 * n)}
    for case in json.loads((src / "cases.json").read_text()):
        module = ctypes.c_void_p()
        _check(cuda.cuModuleLoadData(ctypes.byref(module), (src / f"{case['name']}.ptx").read_bytes() + b"\0"),
               "cuModuleLoadData")
        want = array.array("f")
        want.frombytes((src / f"{case['name']}.f32").read_bytes())
        params = ctypes.create_string_buffer(bytes.fromhex(case["params"]) or b"\0\0\0\0")
        count = ctypes.c_longlong(n)
        for kernel, args in (("scene_kernel_soa", ["x", "y", "z", "values"]), ("scene_kernel", ["points", "values"])):
            fn = ctypes.c_void_p()
            _check(cuda.cuModuleGetFunction(ctypes.byref(fn), module, kernel.encode()), "cuModuleGetFunction")
            ptrs = [ctypes.cast(ctypes.pointer(bufs[a]), ctypes.c_void_p) for a in args]
            ptrs += [ctypes.cast(ctypes.pointer(count), ctypes.c_void_p), ctypes.cast(params, ctypes.c_void_p)]
            argv = (ctypes.c_void_p * len(ptrs))(*ptrs)
            grid = (n + BLOCK - 1) // BLOCK
            _check(cuda.cuLaunchKernel(fn, grid, 1, 1, BLOCK, 1, 1, 0, None, argv, None), "cuLaunchKernel")
            _check(cuda.cuCtxSynchronize(), "cuCtxSynchronize")
            got = array.array("f", bytes(4 * n))
            _check(cuda.cuMemcpyDtoH_v2(ctypes.c_void_p(got.buffer_info()[0]), bufs["values"], ctypes.c_size_t(4 * n)),
                   "cuMemcpyDtoH")
            if case["exact"]:
                bad = sum(1 for i in range(n) if got.tobytes()[4 * i: 4 * i + 4] != want.tobytes()[4 * i: 4 * i + 4])
            else:
                bad = sum(1 for a, b in zip(got, want) if not abs(a - b) <= 1e-5 * max(1.0, abs(b)))
            print(f"{case['name']} {kernel}: {'ok' if bad == 0 else f'{bad} of {n} differ'} on {name.value.decode()}")
            ok = ok and bad == 0
    return 0 if ok else 1


def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] not in ("prepare", "run"):
        print(__doc__, file=sys.stderr)
        return 2
    return prepare(Path(argv[1])) if argv[0] == "prepare" else run(Path(argv[1]))


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main(sys.argv[1:]))
