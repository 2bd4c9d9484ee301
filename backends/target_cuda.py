"""The CUDA target: the C header's code for nvcc, float or double (spec/abi.md, "CUDA hosts").

Everything the C target emits, with its functions `__host__ __device__` (so a host computes the
defaults and the bound with the same code that a kernel runs), the prelude under a guard of its
own, and two `__global__` batch kernels: `P_kernel` over interleaved points (x, y, z at stride 3,
as OpenCL's) and `P_kernel_soa` over separate x, y and z arrays, both `extern "C"` (module
loaders find them by name) and grid-stride loops (any launch size is safe).
"""

from __future__ import annotations

from .emitter import symbol
from .target_c import CRenderer


class CUDARenderer(CRenderer):
    target = "cuda"
    function_qualifier = "static __host__ __device__ inline "
    unit_name = "CUDA translation unit"

    def header_kind(self) -> str:
        return "CUDA C++ (nvcc)"

    def interface(self, more: str = ".") -> list[str]:
        N = self.names()
        return super(CRenderer, self).interface(", {grid}() on the host;".format(**N)) + [
            "the kernels {kernel}() and {soa}(); nvcc --fmad=false keeps the other targets' bits.".format(**N)]

    def names(self) -> dict[str, str]:
        return {**super().names(), "soa": symbol(self.prefix, "kernel_soa")}

    def _warnings_push(self) -> list[str]:
        """nvcc notes every unused static function (#177): a header defines many."""
        return super()._warnings_push() + ["#if defined(__CUDACC__)", "#pragma nv_diag_suppress 177", "#endif", ""]

    def unroll_pragma(self, cells: int) -> list[str]:
        return ["#if defined(__CUDA_ARCH__)", f"#pragma unroll {cells}", "#endif"]

    def prelude(self) -> str:
        text = self.d.prelude.replace("SDFLANG_PRELUDE_H", "SDFLANG_PRELUDE_CUH")
        return text.replace("static inline ", self.function_qualifier)

    def kernels(self) -> list[str]:
        R, N = self.real, self.names()
        loop = ("    for (long long i = (long long)blockIdx.x * blockDim.x + threadIdx.x; i < n;"
                " i += (long long)gridDim.x * blockDim.x) {")
        return ["/* values[i] = P_eval at point i for i < n: grid-stride loops, so any launch size is safe",
                " * (spec/abi.md, \"CUDA hosts\"); params by value. Points interleaved x, y, z (stride 3): */",
                f'extern "C" __global__ void {N["kernel"]}(const {R} *__restrict__ points, {R} *__restrict__ values,',
                f"                                  long long n, const {N['params']} params) {{",
                loop,
                f"        values[i] = {N['eval']}(points[3 * i], points[3 * i + 1], points[3 * i + 2], &params);",
                "    }", "}", "",
                "/* ... and in separate x, y and z arrays (coalesced loads: the faster layout). */",
                f'extern "C" __global__ void {N["soa"]}(const {R} *__restrict__ x, const {R} *__restrict__ y,',
                f"                                      const {R} *__restrict__ z, {R} *__restrict__ values, long long n,",
                f"                                      const {N['params']} params) {{",
                loop,
                f"        values[i] = {N['eval']}(x[i], y[i], z[i], &params);",
                "    }", "}", "", "#if defined(__CUDACC__)", "#pragma nv_diag_default 177", "#endif", ""]
