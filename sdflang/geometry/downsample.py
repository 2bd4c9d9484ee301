"""One 2x level of a volume's pyramid, in C (volume.pyramid, per chunk).

Each output voxel is one 2x2x2 group of the level below: for a field the mean of its values, for
an occupancy the max (solid where any voxel is). Along an axis of odd length the last row makes
groups of its own (of 1 along that axis). The mean is summed in double in the order numpy's
reduction along z, then y, then x gives (pairs along z, their pairs along y, those along x),
divided by the group's count and rounded once to float32, so that the result is the same bits as
that numpy reduction (tests/test_voxelize.py checks it against ``np.add.reduceat``). Written in C
because the three numpy passes over a 128^3 chunk (with their float64 temporaries) cost about
11 ms, as much as sampling the chunk; the loop here reads it once.
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

SOURCE = r"""
#include <stddef.h>
void sdf_down_f32(const float *a, long nz, long ny, long nx, float *out);
void sdf_down_u8(const unsigned char *a, long nz, long ny, long nx, unsigned char *out);

void sdf_down_f32(const float *a, long nz, long ny, long nx, float *out) {
    long mz = (nz + 1) / 2, my = (ny + 1) / 2, mx = (nx + 1) / 2, k, j, i;
    for (k = 0; k < mz; k++) {
        long z0 = 2 * k, z1 = z0 + 1 < nz ? z0 + 1 : -1;
        for (j = 0; j < my; j++) {
            long y0 = 2 * j, y1 = y0 + 1 < ny ? y0 + 1 : -1;
            const float *r00 = a + (z0 * ny + y0) * nx;
            const float *r10 = z1 >= 0 ? a + (z1 * ny + y0) * nx : NULL;
            const float *r01 = y1 >= 0 ? a + (z0 * ny + y1) * nx : NULL;
            const float *r11 = z1 >= 0 && y1 >= 0 ? a + (z1 * ny + y1) * nx : NULL;
            double cyz = (z1 >= 0 ? 2.0 : 1.0) * (y1 >= 0 ? 2.0 : 1.0);
            float *o = out + (k * my + j) * mx;
            for (i = 0; i < mx; i++) {
                long x0 = 2 * i, x1 = x0 + 1;
                int two = x1 < nx;
                double q0, q1 = 0.0, s;
                /* along z: p(y, x) = a(z0) + a(z1); along y: q(x) = p(y0) + p(y1) */
                double p00 = r10 ? (double)r00[x0] + (double)r10[x0] : (double)r00[x0];
                double p01 = r01 ? (r11 ? (double)r01[x0] + (double)r11[x0] : (double)r01[x0]) : 0.0;
                q0 = r01 ? p00 + p01 : p00;
                if (two) {
                    double p10 = r10 ? (double)r00[x1] + (double)r10[x1] : (double)r00[x1];
                    double p11 = r01 ? (r11 ? (double)r01[x1] + (double)r11[x1] : (double)r01[x1]) : 0.0;
                    q1 = r01 ? p10 + p11 : p10;
                }
                /* along x */
                s = two ? q0 + q1 : q0;
                o[i] = (float)(s / (cyz * (two ? 2.0 : 1.0)));
            }
        }
    }
}

void sdf_down_u8(const unsigned char *a, long nz, long ny, long nx, unsigned char *out) {
    long mz = (nz + 1) / 2, my = (ny + 1) / 2, mx = (nx + 1) / 2, k, j, i, dz, dy, dx;
    for (k = 0; k < mz; k++)
        for (j = 0; j < my; j++)
            for (i = 0; i < mx; i++) {
                unsigned char m = 0;
                for (dz = 0; dz < 2 && 2 * k + dz < nz; dz++)
                    for (dy = 0; dy < 2 && 2 * j + dy < ny; dy++)
                        for (dx = 0; dx < 2 && 2 * i + dx < nx; dx++) {
                            unsigned char v = a[((2 * k + dz) * ny + 2 * j + dy) * nx + 2 * i + dx];
                            m = v > m ? v : m;
                        }
                out[(k * my + j) * mx + i] = m;
            }
}
"""


@functools.lru_cache(maxsize=4)
def _library(flags):
    from ..backends.runners import compile_c_source

    lib = compile_c_source(SOURCE, flags)
    for name in ("sdf_down_f32", "sdf_down_u8"):
        fn = getattr(lib, name)
        fn.argtypes = [ctypes.c_void_p, ctypes.c_long, ctypes.c_long, ctypes.c_long, ctypes.c_void_p]
        fn.restype = None
    return lib


def downsample(a: np.ndarray, kind: str) -> np.ndarray:
    """One 2x level of a (nz, ny, nx) array: float32 means (sdf) or the max of 0/1 uint8 or bool
    values (occupancy, in a's dtype)."""
    from . import sampler

    lib = _library(sampler.C_GRID_FLAGS)
    nz, ny, nx = a.shape
    if kind == "occupancy":
        src = np.ascontiguousarray(a)
        if src.dtype.itemsize != 1:
            raise TypeError(f"downsample: occupancy of {src.dtype}, expected one byte a voxel")
        out = np.empty(((nz + 1) // 2, (ny + 1) // 2, (nx + 1) // 2), src.dtype)
        lib.sdf_down_u8(src.ctypes.data, nz, ny, nx, out.ctypes.data)
        return out
    src = np.ascontiguousarray(a, dtype=np.float32)
    out = np.empty(((nz + 1) // 2, (ny + 1) // 2, (nx + 1) // 2), np.float32)
    lib.sdf_down_f32(src.ctypes.data, nz, ny, nx, out.ctypes.data)
    return out
