/* sdflang OpenCL C prelude: what OpenCL C 1.2 lacks for sdflang's semantics
 * (sdflang/evaluate.py is the reference). Integer helpers give 32-bit wrap-around and a zero
 * result for a zero divisor; the float helpers are in prelude_real.cl. */
#ifndef SDFLANG_PRELUDE_CL
#define SDFLANG_PRELUDE_CL

/* Every helper and the generated entry are always inlined: a call left in a kernel keeps
 * PoCL (and LLVM-based drivers) from vectorizing across work-items. Define SDF_INLINE (e.g.
 * empty) before this file to override. */
#ifndef SDF_INLINE
#define SDF_INLINE __attribute__((always_inline))
#endif

SDF_INLINE int sdf_iadd(int a, int b) { return as_int(as_uint(a) + as_uint(b)); }
SDF_INLINE int sdf_isub(int a, int b) { return as_int(as_uint(a) - as_uint(b)); }
SDF_INLINE int sdf_imul(int a, int b) { return as_int(as_uint(a) * as_uint(b)); }
SDF_INLINE int sdf_ineg(int a) { return as_int(0u - as_uint(a)); }
SDF_INLINE int sdf_iabs(int a) { return a < 0 ? sdf_ineg(a) : a; }
SDF_INLINE int sdf_isign(int a) { return (a > 0) - (a < 0); }
SDF_INLINE int sdf_idiv(int a, int b) { return b == 0 ? 0 : (b == -1 ? sdf_ineg(a) : a / b); }
SDF_INLINE int sdf_irem(int a, int b) { return (b == 0 || b == -1) ? 0 : a % b; }
SDF_INLINE int sdf_imin(int a, int b) { return min(a, b); }
SDF_INLINE int sdf_imax(int a, int b) { return max(a, b); }
SDF_INLINE int sdf_ishl(int a, int b) { return as_int(as_uint(a) << (as_uint(b) & 31u)); }
SDF_INLINE int sdf_ishr(int a, int b) { return a >> (b & 31); }
SDF_INLINE uint sdf_udiv(uint a, uint b) { return b == 0u ? 0u : a / b; }
SDF_INLINE uint sdf_urem(uint a, uint b) { return b == 0u ? 0u : a % b; }
SDF_INLINE uint sdf_umin(uint a, uint b) { return min(a, b); }
SDF_INLINE uint sdf_umax(uint a, uint b) { return max(a, b); }
SDF_INLINE uint sdf_ushl(uint a, uint b) { return a << (b & 31u); }
SDF_INLINE uint sdf_ushr(uint a, uint b) { return a >> (b & 31u); }

/* sdflang's own float32 math, `--math fast` (spec/abi.md, "Math modes"): branch-free,
 * range-reduced polynomials, the same operations in the C, OpenCL and GLSL preludes and in
 * sdflang/fastmath.py (the reference evaluator's model), so that every target computes the same
 * bits when it evaluates float expressions as written (no contraction into fused multiply-adds,
 * no -cl-fast-relaxed-math). Selects instead of branches, so loops over points vectorize. */
/* The reduced argument clamped to [-0.8, 0.8] (only the inexact reduction beyond |x| = 65536 goes past
 * it; the polynomials then stay within [-1, 1]). */
SDF_INLINE float sdf_fast_clamp_r(float r) { return r > 0.8f ? 0.8f : (r < -0.8f ? -0.8f : r); }
/* x - j pi/2 with j = rint(x 2/pi), pi/2 in four parts (the first three of 8 bits, so j * part
 * is exact while |j| < 2^16); *q = j mod 4. */
SDF_INLINE float sdf_fast_reduce(float x, float *q) {
    const float xr = fabs(x) < 1073741824.0f ? x : 0.0f;  /* |x| >= 2^30, NaN: no digits of the angle left */
    const float j = rint(xr * 0.63661975f);
    float r = xr - j * 1.5703125f;
    r = r - j * 0.0004825592f;
    r = r - j * 1.2665987e-06f;
    r = r - j * 9.920935e-10f;
    *q = j - 4.0f * floor(j * 0.25f);
    return r;
}
SDF_INLINE float sdf_fast_sinpoly(float r) {
    const float z = r * r;
    float p = -0.00019515296f * z + 0.008332161f;
    p = p * z + -0.16666655f;
    return p * z * r + r;
}
SDF_INLINE float sdf_fast_cospoly(float r) {
    const float z = r * r;
    float p = 2.4433157e-05f * z + -0.0013887316f;
    p = p * z + 0.041666646f;
    return p * z * z - 0.5f * z + 1.0f;
}
SDF_INLINE void sdf_fast_sincos(float x, float *sin_x, float *cos_x) {
    float q;
    const float r = sdf_fast_clamp_r(sdf_fast_reduce(x, &q));
    const float s = sdf_fast_sinpoly(r), c = sdf_fast_cospoly(r);
    const bool odd = q == 1.0f || q == 3.0f;  /* two-way selects only: compilers if-convert them */
    const float ss = odd ? c : s, cc = odd ? s : c;
    *sin_x = (q >= 2.0f ? -ss : ss) + (x - x);
    *cos_x = ((q == 1.0f || q == 2.0f) ? -cc : cc) + (x - x);
}
SDF_INLINE float sdf_fast_sin(float x) { float s, c; sdf_fast_sincos(x, &s, &c); return s; }
SDF_INLINE float sdf_fast_cos(float x) { float s, c; sdf_fast_sincos(x, &s, &c); return c; }
SDF_INLINE float sdf_fast_tan(float x) {
    float q;
    const float r = sdf_fast_reduce(x, &q);
    const float s = sdf_fast_sinpoly(r), c = sdf_fast_cospoly(r);
    return ((q == 1.0f || q == 3.0f) ? -c / s : s / c) + (x - x);
}
/* 2^n for an integral n in [-126, 127], from the bits. */
SDF_INLINE float sdf_fast_pow2(float n) { return as_float(as_uint((int)n + 127) << 23); }
SDF_INLINE float sdf_fast_exp(float x) {
    float xc = x > 89.0f ? 89.0f : (x < -104.0f ? -104.0f : x);
    xc = x != x ? 0.0f : xc;
    const float n = rint(xc * 1.442695f);
    float r = xc - n * 0.6933594f;
    r = r - n * -0.00021219444f;
    const float z = r * r;
    float p = 0.00019875691f * r + 0.0013981999f;
    p = p * r + 0.008333452f;
    p = p * r + 0.041665796f;
    p = p * r + 0.16666666f;
    p = p * r + 0.5f;
    p = p * z + r + 1.0f;
    const float n1 = floor(n * 0.5f), n2 = n - n1;  /* 2^n as two normal factors */
    const float res = p * sdf_fast_pow2(n1) * sdf_fast_pow2(n2);
    return x != x ? x : res;
}
SDF_INLINE float sdf_fast_log(float x) {
    const bool sub = x < 1.1754944e-38f;
    const float xs = sub ? x * 8388608.0f : x;
    const uint bits = as_uint(xs);
    const int e = (int)((bits >> 23) & 0xFFu) - 127;
    float m = as_float((bits & 0x007FFFFFu) | 0x3F800000u);
    const bool big = m > 1.4142135f;
    m = big ? m * 0.5f : m;
    const float ef = (float)e + (big ? 1.0f : 0.0f) - (sub ? 23.0f : 0.0f);
    const float f = m - 1.0f, z = f * f;
    float p = 0.070376836f * f + -0.1151461f;
    p = p * f + 0.116769984f;
    p = p * f + -0.12420141f;
    p = p * f + 0.14249323f;
    p = p * f + -0.16668057f;
    p = p * f + 0.20000714f;
    p = p * f + -0.24999994f;
    p = p * f + 0.3333333f;
    float y = p * f * z;
    y = y + ef * -0.00021219444f;
    y = y - 0.5f * z;
    float res = f + y;
    res = res + ef * 0.6933594f;
    res = x == 0.0f ? -INFINITY : res;
    res = x == INFINITY ? INFINITY : res;
    return (x < 0.0f || x != x) ? NAN : res;
}
SDF_INLINE float sdf_fast_atanpoly(float t) {
    const float z = t * t;
    float p = 0.080537446f * z + -0.13877685f;
    p = p * z + 0.19977711f;
    p = p * z + -0.3333295f;
    return p * z * t + t;
}
SDF_INLINE float sdf_fast_atan(float x) {
    const float a = fabs(x);
    const bool big = a > 2.4142137f, mid = a > 0.41421357f;
    const float t = big ? -1.0f / a : (mid ? (a - 1.0f) / (a + 1.0f) : a);
    const float y0 = big ? 1.5707964f : (mid ? 0.7853982f : 0.0f);
    const float r = y0 + sdf_fast_atanpoly(t);
    return signbit(x) ? -r : r;
}
SDF_INLINE float sdf_fast_atan2(float y, float x) {
    const float ax = fabs(x), ay = fabs(y);
    const float mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
    const float a = mx == 0.0f ? 0.0f : (mn == mx ? 1.0f : mn / mx);
    const bool mid = a > 0.41421357f;
    const float t = mid ? (a - 1.0f) / (a + 1.0f) : a;
    float r = (mid ? 0.7853982f : 0.0f) + sdf_fast_atanpoly(t);
    r = ay > ax ? 1.5707964f - r : r;
    r = signbit(x) ? 3.1415927f - r : r;
    r = signbit(y) ? -r : r;
    return (x != x || y != y) ? x + y : r;
}
SDF_INLINE float sdf_fast_asin(float x) { return sdf_fast_atan2(x, sqrt((1.0f - x) * (1.0f + x))); }
SDF_INLINE float sdf_fast_acos(float x) { return sdf_fast_atan2(sqrt((1.0f - x) * (1.0f + x)), x); }
/* C's pow: exp(y log|x|), the sign of odd integral powers of negative bases, and C99 Annex F's
 * special cases (pow(x, 0) = pow(1, y) = 1 even for NaN, (-1)^(+-inf) = 1). */
SDF_INLINE float sdf_fast_pow(float x, float y) {
    const float ax = fabs(x);
    float r = sdf_fast_exp(y * sdf_fast_log(ax));
    const bool integral = floor(y) == y, odd = (y - 2.0f * floor(y * 0.5f)) == 1.0f;
    r = (signbit(x) && odd) ? -r : r;
    r = (x < 0.0f && !integral && x != -INFINITY) ? NAN : r;
    r = (ax == 1.0f && isinf(y)) ? 1.0f : r;
    r = x == 1.0f ? 1.0f : r;
    return y == 0.0f ? 1.0f : r;
}

#endif
