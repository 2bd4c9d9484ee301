/* Hand-written reference for examples/dataset/gyroid_3d.sdf (bench/backends.py), C99.
 *   f(p) = g(p * eta) / eta,  k = 2 pi / a,
 *   g(x) = sin(k x0) cos(k x1) + sin(k x1) cos(k x2) + sin(k x2) cos(k x0) + t.
 * hand_eval has the generated gyroid_3d_eval's signature; hand_batch is the same loop as the
 * benchmark's wrapper around the generated header (and sdflang.backends.runners.compile_c). */
#include <math.h>

typedef struct hand_params {
    float eta;
    float a;
    float t;
} hand_params;

static inline float hand_eval(float px, float py, float pz, const hand_params *params) {
    const float k = 2.0f * 3.14159265358979f / params->a;
    const float x = k * (px * params->eta), y = k * (py * params->eta), z = k * (pz * params->eta);
    return (sinf(x) * cosf(y) + sinf(y) * cosf(z) + sinf(z) * cosf(x) + params->t) / params->eta;
}

void hand_batch(const float *pts, float *out, long n, const hand_params *params) {
    for (long i = 0; i < n; ++i) {
        out[i] = hand_eval(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], params);
    }
}
