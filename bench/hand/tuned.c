/* Hand-tuned C references for bench/throughput.py: gyroid_3d and spheres_2d of examples/dataset
 * on a grid, written for speed with nothing generated. Compiled with the best flags
 * (-O3 -march=native -ffast-math -fdisable-tree-sincos -mprefer-vector-width=512 -fopenmp):
 * -ffast-math lets GCC call glibc's vector sinf/cosf (libmvec), -fdisable-tree-sincos keeps it
 * from fusing them into a scalar sincosf, OpenMP runs the rows on every core.
 *
 * Both evaluate origin + spacing * (i, j, k) into values[(k * ny + j) * nx + i], like the
 * generated P_grid functions, and give the same values as the generated code within float
 * tolerance (the benchmark checks). */
#include <math.h>
#include <stdint.h>

void tuned_gyroid_grid(float *values, float eta, float a, float t, float ox, float oy, float oz,
                       float s, long nx, long ny, long nz) {
    const float k = 2.0f * 3.14159265358979f / a, inv_eta = 1.0f / eta, ke = k * eta;
#pragma omp parallel for collapse(2) schedule(static)
    for (long kz = 0; kz < nz; ++kz) {
        for (long j = 0; j < ny; ++j) {
            const float y = ke * (oy + s * (float)j), z = ke * (oz + s * (float)kz);
            const float sy = sinf(y), cy = cosf(y), sz = sinf(z), cz = cosf(z);
            const float yz = sy * cz + t;
            float *row = values + (kz * ny + j) * nx;
#pragma omp simd
            for (long i = 0; i < nx; ++i) {
                const float x = ke * (ox + s * (float)i);
                row[i] = (sinf(x) * cy + yz + sz * cosf(x)) * inv_eta;
            }
        }
    }
}

/* The multilinear hash and PCG3D-style finalizer of stdlib c.rand3(0), as the generated code. */
static inline uint32_t pcg_out(uint32_t h) {
    uint32_t st = h * 747796405u + 2891336453u;
    uint32_t w = ((st >> ((st >> 28u) + 4u)) ^ st) * 277803737u;
    return ((w >> 22u) ^ w) >> 8u;
}

void tuned_spheres_grid(float *values, float eta, float r, float ox, float oy, float oz, float s,
                        long nx, long ny, long nz) {
    const float inv_eta = 1.0f / eta;
#pragma omp parallel for collapse(2) schedule(static)
    for (long kz = 0; kz < nz; ++kz) {
        for (long j = 0; j < ny; ++j) {
            const float y = eta * (oy + s * (float)j), z = eta * (oz + s * (float)kz);
            const float fy = floorf(y + 0.5f) - 1.0f, fz = floorf(z + 0.5f) - 1.0f;
            const float ry = 1.0f - fabsf(y - (fy + 1.0f)), rz = 1.0f - fabsf(z - (fz + 1.0f));
            float *row = values + (kz * ny + j) * nx;
#pragma omp simd
            for (long i = 0; i < nx; ++i) {
                const float x = eta * (ox + s * (float)i);
                const float fx = floorf(x + 0.5f) - 1.0f;
                float best = 1e30f;
#pragma GCC unroll 8
                for (int c = 0; c < 8; ++c) {
                    const float cx = fx + (float)(c & 1), cy = fy + (float)((c >> 1) & 1), cz = fz + (float)(c >> 2);
                    const uint32_t qx = (uint32_t)(int32_t)cx, qy = (uint32_t)(int32_t)cy, qz = (uint32_t)(int32_t)cz;
                    const uint32_t h = 668265261u * (374761393u + 73856093u * qx + 19349663u * qy + 83492791u * qz
                                                     + 2246822519u * (qx * qy) + 3266489917u * (qx * qz)
                                                     + 668265263u * (qy * qz) + 2654435761u * (qx * qy * qz));
                    const float dx = cx + (float)pcg_out(h) * 5.9604645e-08f - x;
                    const float dy = cy + (float)pcg_out(h + 2654435769u) * 5.9604645e-08f - y;
                    const float dz = cz + (float)pcg_out(h + 1013904242u) * 5.9604645e-08f - z;
                    best = fminf(best, dx * dx + dy * dy + dz * dz);
                }
                const float reach = fminf(fminf(1.0f - fabsf(x - (fx + 1.0f)), ry), rz);
                row[i] = (fminf(sqrtf(best), reach) - r) * inv_eta;
            }
        }
    }
}
