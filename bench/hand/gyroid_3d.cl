/* Hand-written reference kernels for examples/dataset/gyroid_3d.sdf, OpenCL C 1.2, timed by
 * bench/backends.py against the generated gyroid_3d_kernel:
 *   f(p) = g(p * eta) / eta,  k = 2 pi / a,
 *   g(x) = sin(k x0) cos(k x1) + sin(k x1) cos(k x2) + sin(k x2) cos(k x0) + t.
 * Both kernels have the generated kernel's interface (spec/abi.md): n points, x, y, z
 * interleaved, one value per point, the params struct (eta, a, t) by value. They are written
 * the obvious way, with OpenCL's default FP_CONTRACT (the generated kernel turns it off). */

typedef struct {
    float eta;
    float a;
    float t;
} hand_params;

/* The formula in scalars, the same operations as the generated code. */
__kernel void gyroid_3d_hand(__global const float *points, __global float *values,
                             const hand_params params, const uint n) {
    const uint i = (uint)get_global_id(0);
    if (i >= n) {
        return;
    }
    const float k = 2.0f * M_PI_F / params.a;
    const float x = k * (points[3 * i] * params.eta);
    const float y = k * (points[3 * i + 1] * params.eta);
    const float z = k * (points[3 * i + 2] * params.eta);
    values[i] = (sin(x) * cos(y) + sin(y) * cos(z) + sin(z) * cos(x) + params.t) / params.eta;
}

/* The same with float3: one vector sin and one vector cos instead of three scalar calls each. */
__kernel void gyroid_3d_hand_vec(__global const float *points, __global float *values,
                                 const hand_params params, const uint n) {
    const uint i = (uint)get_global_id(0);
    if (i >= n) {
        return;
    }
    const float k = 2.0f * M_PI_F / params.a;
    const float3 x = k * (vload3(i, points) * params.eta);
    const float3 s = sin(x);
    const float3 c = cos(x);
    values[i] = (s.x * c.y + s.y * c.z + s.z * c.x + params.t) / params.eta;
}
