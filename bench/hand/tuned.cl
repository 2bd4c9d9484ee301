/* Hand-tuned OpenCL references for bench/throughput.py: gyroid_3d and spheres_2d of
 * examples/dataset as grid kernels (one work-item per point, coordinates computed in the kernel,
 * global size (nx, ny, nz)), written for speed with nothing generated: contraction into FMAs
 * allowed, a short branch-free sincos polynomial (3-part Cody-Waite reduction, no clamping, no
 * special cases), the 2x2x2 cell loop unrolled. They are references for speed, not accuracy. */

__attribute__((always_inline)) void hand_sincos(float x, float *s, float *c) {
    const float j = rint(x * 0.63661975f);
    const float r = ((x - j * 1.5703125f) - j * 4.83751296997e-4f) - j * 7.54978995489e-8f;
    const float z = r * r;
    const float sp = r + r * z * (-1.6666654611e-1f + z * (8.3321608736e-3f + z * -1.9515295891e-4f));
    const float cp = 1.0f - 0.5f * z + z * z * (4.166664568298827e-2f + z * (-1.388731625493765e-3f + z * 2.443315711809948e-5f));
    const int q = (int)j & 3;
    const float ss = (q & 1) ? cp : sp, cc = (q & 1) ? sp : cp;
    *s = (q & 2) ? -ss : ss;
    *c = ((q + 1) & 2) ? -cc : cc;
}

__kernel void tuned_gyroid_grid(__global float *values, const float eta, const float a, const float t,
                                const float ox, const float oy, const float oz, const float s) {
    const uint i = get_global_id(0), j = get_global_id(1), k = get_global_id(2);
    const uint nx = get_global_size(0), ny = get_global_size(1);
    const float ke = 6.28318530718f / a * eta;
    float sx, cx, sy, cy, sz, cz;
    hand_sincos(ke * (ox + s * (float)i), &sx, &cx);
    hand_sincos(ke * (oy + s * (float)j), &sy, &cy);
    hand_sincos(ke * (oz + s * (float)k), &sz, &cz);
    values[((size_t)k * ny + j) * nx + i] = (sx * cy + sy * cz + sz * cx + t) / eta;
}

__attribute__((always_inline)) uint pcg_out(uint h) {
    const uint st = h * 747796405u + 2891336453u;
    const uint w = ((st >> ((st >> 28u) + 4u)) ^ st) * 277803737u;
    return ((w >> 22u) ^ w) >> 8u;
}

__kernel void tuned_spheres_grid(__global float *values, const float eta, const float r,
                                 const float ox, const float oy, const float oz, const float s) {
    const uint i = get_global_id(0), j = get_global_id(1), k = get_global_id(2);
    const uint nx = get_global_size(0), ny = get_global_size(1);
    const float3 p = eta * ((float3)(ox, oy, oz) + s * (float3)((float)i, (float)j, (float)k));
    const float3 f = floor(p + 0.5f) - 1.0f;
    float best = 1e30f;
#pragma unroll
    for (int c = 0; c < 8; ++c) {
        const float3 q = f + (float3)((float)(c & 1), (float)((c >> 1) & 1), (float)(c >> 2));
        const uint3 u = as_uint3(convert_int3(q));
        const uint h = 668265261u * (374761393u + 73856093u * u.x + 19349663u * u.y + 83492791u * u.z
                                     + 2246822519u * (u.x * u.y) + 3266489917u * (u.x * u.z)
                                     + 668265263u * (u.y * u.z) + 2654435761u * (u.x * u.y * u.z));
        const float3 jit = (float3)((float)pcg_out(h), (float)pcg_out(h + 2654435769u),
                                    (float)pcg_out(h + 1013904242u)) * 5.9604645e-08f;
        const float3 d = q + jit - p;
        best = fmin(best, dot(d, d));
    }
    const float3 reach = 1.0f - fabs(p - (f + 1.0f));
    values[((size_t)k * ny + j) * nx + i] = (fmin(sqrt(best), fmin(fmin(reach.x, reach.y), reach.z)) - r) / eta;
}
