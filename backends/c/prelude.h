/* sdflang C prelude: what C99 lacks for sdflang's semantics (sdflang/evaluate.py is the
 * reference). Integer helpers give 32-bit wrap-around and a zero result for a zero divisor;
 * float helpers exist in float (suffix f) and double precision. Header-only, C99 and C++. */
#ifndef SDFLANG_PRELUDE_H
#define SDFLANG_PRELUDE_H

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdbool.h>
#include <stddef.h>
#include <string.h>

/* C's fmin / fmax written as selects, which GCC vectorizes (calls to fminf do not): the other
 * operand when one is NaN, and the second of two equal operands (so -0 vs +0 as libm's). */
static inline float sdf_fminf(float a, float b) { return b != b ? a : (a < b ? a : b); }
static inline double sdf_fmin(double a, double b) { return b != b ? a : (a < b ? a : b); }
static inline float sdf_fmaxf(float a, float b) { return b != b ? a : (a > b ? a : b); }
static inline double sdf_fmax(double a, double b) { return b != b ? a : (a > b ? a : b); }

/* The native math mode's min / max (float only): one vminps / vmaxps each, where the NaN rule above
 * takes three vector instructions. They give the first operand when either is NaN (so a min
 * reduction, min(acc, cell), skips a NaN cell as fmin does) and when the two are equal. */
static inline float sdf_nminf(float a, float b) { return b < a ? b : a; }
static inline float sdf_nmaxf(float a, float b) { return b > a ? b : a; }

static inline float sdf_modf(float x, float y) { return x - y * floorf(x / y); }
static inline double sdf_mod(double x, double y) { return x - y * floor(x / y); }

static inline float sdf_signf(float x) { return x > 0.0f ? 1.0f : (x < 0.0f ? -1.0f : x); }
static inline double sdf_sign(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : x); }

/* min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0. */
static inline float sdf_sminf(float a, float b, float k) {
    float h = sdf_fmaxf(k - fabsf(a - b), 0.0f);
    return k > 0.0f ? sdf_fminf(a, b) - h * h * 0.25f / k : sdf_fminf(a, b);
}
static inline double sdf_smin(double a, double b, double k) {
    double h = sdf_fmax(k - fabs(a - b), 0.0);
    return k > 0.0 ? sdf_fmin(a, b) - h * h * 0.25 / k : sdf_fmin(a, b);
}

/* The distance from a point (cell units) to the nearest cell outside its 2x2x2 (around the
 * nearest corner) or 3x3x3 neighbourhood: the clamp of min reductions. */
static inline float sdf_reach_axis2f(float c) { return 1.0f - fabsf(c - floorf(c + 0.5f)); }
static inline float sdf_reach_axis3f(float c) { float f = floorf(c); return sdf_fminf(c - f + 1.0f, f + 2.0f - c); }
static inline double sdf_reach_axis2(double c) { return 1.0 - fabs(c - floor(c + 0.5)); }
static inline double sdf_reach_axis3(double c) { double f = floor(c); return sdf_fmin(c - f + 1.0, f + 2.0 - c); }
static inline float sdf_reach2f(float x, float y, float z) { return sdf_fminf(sdf_fminf(sdf_reach_axis2f(x), sdf_reach_axis2f(y)), sdf_reach_axis2f(z)); }
static inline float sdf_reach3f(float x, float y, float z) { return sdf_fminf(sdf_fminf(sdf_reach_axis3f(x), sdf_reach_axis3f(y)), sdf_reach_axis3f(z)); }
static inline double sdf_reach2(double x, double y, double z) { return sdf_fmin(sdf_fmin(sdf_reach_axis2(x), sdf_reach_axis2(y)), sdf_reach_axis2(z)); }
static inline double sdf_reach3(double x, double y, double z) { return sdf_fmin(sdf_fmin(sdf_reach_axis3(x), sdf_reach_axis3(y)), sdf_reach_axis3(z)); }

/* Float to integer: truncation toward zero, saturating at the ends of the range, NaN -> 0. */
static inline int32_t sdf_f2if(float x) {
    return x != x ? 0 : (x >= 2147483647.0f ? INT32_MAX : (x <= -2147483648.0f ? INT32_MIN : (int32_t)x));
}
static inline int32_t sdf_f2i(double x) {
    return x != x ? 0 : (x >= 2147483647.0 ? INT32_MAX : (x <= -2147483648.0 ? INT32_MIN : (int32_t)x));
}
static inline uint32_t sdf_f2uf(float x) {
    return (x != x || x <= 0.0f) ? 0u : (x >= 4294967295.0f ? UINT32_MAX : (uint32_t)x);
}
static inline uint32_t sdf_f2u(double x) {
    return (x != x || x <= 0.0) ? 0u : (x >= 4294967295.0 ? UINT32_MAX : (uint32_t)x);
}

static inline int32_t sdf_wrap(uint32_t u) { return u <= 0x7FFFFFFFu ? (int32_t)u : (int32_t)(u - 0x80000000u) - 0x7FFFFFFF - 1; }
static inline int32_t sdf_iadd(int32_t a, int32_t b) { return sdf_wrap((uint32_t)a + (uint32_t)b); }
static inline int32_t sdf_isub(int32_t a, int32_t b) { return sdf_wrap((uint32_t)a - (uint32_t)b); }
static inline int32_t sdf_imul(int32_t a, int32_t b) { return sdf_wrap((uint32_t)a * (uint32_t)b); }
static inline int32_t sdf_ineg(int32_t a) { return sdf_wrap(0u - (uint32_t)a); }
static inline int32_t sdf_iabs(int32_t a) { return a < 0 ? sdf_ineg(a) : a; }
static inline int32_t sdf_isign(int32_t a) { return (a > 0) - (a < 0); }
static inline int32_t sdf_idiv(int32_t a, int32_t b) {
    if (b == 0) return 0;
    if (b == -1) return sdf_ineg(a);
    return a / b;
}
static inline int32_t sdf_irem(int32_t a, int32_t b) { return (b == 0 || b == -1) ? 0 : a % b; }
static inline int32_t sdf_imin(int32_t a, int32_t b) { return a < b ? a : b; }
static inline int32_t sdf_imax(int32_t a, int32_t b) { return a > b ? a : b; }
static inline int32_t sdf_ishl(int32_t a, int32_t b) { return sdf_wrap((uint32_t)a << ((uint32_t)b & 31u)); }
/* Arithmetic shift right, written out so it does not rely on implementation-defined >>. */
static inline int32_t sdf_ishr(int32_t a, int32_t b) {
    uint32_t s = (uint32_t)b & 31u, u = (uint32_t)a;
    return a < 0 ? sdf_wrap(~(~u >> s)) : (int32_t)(u >> s);
}
static inline uint32_t sdf_udiv(uint32_t a, uint32_t b) { return b == 0u ? 0u : a / b; }
static inline uint32_t sdf_urem(uint32_t a, uint32_t b) { return b == 0u ? 0u : a % b; }
static inline uint32_t sdf_umin(uint32_t a, uint32_t b) { return a < b ? a : b; }
static inline uint32_t sdf_umax(uint32_t a, uint32_t b) { return a > b ? a : b; }
static inline uint32_t sdf_ushl(uint32_t a, uint32_t b) { return a << (b & 31u); }
static inline uint32_t sdf_ushr(uint32_t a, uint32_t b) { return a >> (b & 31u); }

/* Interval helpers of the runtime Lipschitz bound (spec/lipschitz.md, "The bound in the
 * generated code"): a product that takes 0 * inf as 0 (a zero factor of an interval end is an
 * exact zero), NaN ends (inf - inf) widened to the whole line, and the ends of the range of sin
 * over [lo, hi], widened by 1e-5 for rounding. */
static inline float sdf_ivpf(float x, float y) { return (x == 0.0f || y == 0.0f) ? 0.0f : x * y; }
static inline double sdf_ivp(double x, double y) { return (x == 0.0 || y == 0.0) ? 0.0 : x * y; }
static inline float sdf_ivlof(float x) { return x != x ? -INFINITY : x; }
static inline double sdf_ivlo(double x) { return x != x ? -INFINITY : x; }
static inline float sdf_ivhif(float x) { return x != x ? INFINITY : x; }
static inline double sdf_ivhi(double x) { return x != x ? INFINITY : x; }
/* Outward rounding of the box bound's ends (P_box, spec/abi.md "The box bound"): x widened below
 * or above by 2^-20 of itself (16 units of the last place; 2^-49 in double) and the least normal
 * number, more than the rounding of any one operation of P_box's code. */
static inline float sdf_boxdnf(float x) { return (x > 0.0f ? x * 0.99999904632568359375f : x * 1.00000095367431640625f) - 1.1754944e-38f; }
static inline float sdf_boxupf(float x) { return (x > 0.0f ? x * 1.00000095367431640625f : x * 0.99999904632568359375f) + 1.1754944e-38f; }
static inline double sdf_boxdn(double x) { return (x > 0.0 ? x * (1.0 - 1.7763568394002505e-15) : x * (1.0 + 1.7763568394002505e-15)) - 2.2250738585072014e-308; }
static inline double sdf_boxup(double x) { return (x > 0.0 ? x * (1.0 + 1.7763568394002505e-15) : x * (1.0 - 1.7763568394002505e-15)) + 2.2250738585072014e-308; }
static inline float sdf_ivsinhif(float lo, float hi) {
    /* beyond 2^20 the reduction below loses more than the widening covers: no information */
    const float m = fmaxf(fabsf(lo), fabsf(hi));
    if (!(hi - lo < 6.2831853f) || !(m < 1048576.0f)) return 1.0f;
    float k = floorf(lo / 6.28318530718f) * 6.28318530718f;
    lo -= k; hi -= k;
    if (floorf((hi - 1.5707963268f) / 6.28318530718f) >= ceilf((lo - 1.5707963268f) / 6.28318530718f)) return 1.0f;
    return fminf(1.0f, fmaxf(sinf(lo), sinf(hi)) + 1e-5f + 8.0f * FLT_EPSILON * m);  /* + the reduction's error */
}
static inline double sdf_ivsinhi(double lo, double hi) {
    const double m = fmax(fabs(lo), fabs(hi));
    if (!(hi - lo < 6.283185307179586) || !(m < 1099511627776.0)) return 1.0;
    double k = floor(lo / 6.283185307179586) * 6.283185307179586;
    lo -= k; hi -= k;
    if (floor((hi - 1.5707963267948966) / 6.283185307179586) >= ceil((lo - 1.5707963267948966) / 6.283185307179586)) return 1.0;
    return fmin(1.0, fmax(sin(lo), sin(hi)) + 1e-12 + 8.0 * DBL_EPSILON * m);
}
static inline float sdf_ivsinlof(float lo, float hi) { return -sdf_ivsinhif(lo + 3.14159265359f, hi + 3.14159265359f); }
static inline double sdf_ivsinlo(double lo, double hi) { return -sdf_ivsinhi(lo + 3.141592653589793, hi + 3.141592653589793); }

/* sdflang's own float32 math, `--math fast` (spec/abi.md, "Math modes"): branch-free,
 * range-reduced polynomials, the same operations in the C, OpenCL and GLSL preludes and in
 * sdflang/fastmath.py (the reference evaluator's model), so that every target computes the same
 * bits when it evaluates float expressions as written (no contraction into fused multiply-adds,
 * no -ffast-math). Selects instead of branches, so loops over points vectorize. */
static inline float sdf_fast_bits2f(uint32_t u) { float f; memcpy(&f, &u, sizeof f); return f; }
static inline uint32_t sdf_fast_f2bits(float f) { uint32_t u; memcpy(&u, &f, sizeof u); return u; }
/* The reduced argument clamped to [-0.8, 0.8]: only the inexact reduction beyond |x| = 65536 goes
 * past it, and the polynomials then stay within [-1, 1]. Never NaN, so GCC spells it vminps and vmaxps. */
static inline float sdf_fast_clamp_r(float r) { return r > 0.8f ? 0.8f : (r < -0.8f ? -0.8f : r); }
/* x - j pi/2 with j = rint(x 2/pi), pi/2 in four parts (the first three of 8 bits, so j * part
 * is exact while |j| < 2^16); *q = j mod 4. */
static inline float sdf_fast_reduce(float x, float *q) {
    const float xr = fabsf(x) < 1073741824.0f ? x : 0.0f;  /* |x| >= 2^30, NaN: no digits of the angle left */
    const float j = rintf(xr * 0.63661975f);
    float r = xr - j * 1.5703125f;
    r = r - j * 0.0004825592f;
    r = r - j * 1.2665987e-06f;
    r = r - j * 9.920935e-10f;
    *q = j - 4.0f * floorf(j * 0.25f);
    return r;
}
static inline float sdf_fast_sinpoly(float r) {
    const float z = r * r;
    float p = -0.00019515296f * z + 0.008332161f;
    p = p * z + -0.16666655f;
    return p * z * r + r;
}
static inline float sdf_fast_cospoly(float r) {
    const float z = r * r;
    float p = 2.4433157e-05f * z + -0.0013887316f;
    p = p * z + 0.041666646f;
    return p * z * z - 0.5f * z + 1.0f;
}
/* The quadrant as an int (j is integral and below 2^30 in magnitude: j & 3 is j mod 4), and the
 * signs by xor of the sign bit: the same bits as the other preludes' selects on q (q >= 2 flips the sine, q == 1 or 2 the cosine), in
 * fewer vector instructions (gyroid_3d's grid about 5% faster). */
static inline void sdf_fast_sincos(float x, float *sin_x, float *cos_x) {
    const float xr = fabsf(x) < 1073741824.0f ? x : 0.0f;
    const float j = rintf(xr * 0.63661975f);
    float r = xr - j * 1.5703125f;
    r = r - j * 0.0004825592f;
    r = r - j * 1.2665987e-06f;
    r = sdf_fast_clamp_r(r - j * 9.920935e-10f);
    const int32_t q = (int32_t)j & 3;
    const float s = sdf_fast_sinpoly(r), c = sdf_fast_cospoly(r);
    const bool odd = (q & 1) != 0;  /* two-way selects only: compilers if-convert them */
    const float ss = odd ? c : s, cc = odd ? s : c;
    const uint32_t sflip = (uint32_t)(q & 2) << 30, cflip = (uint32_t)((q + 1) & 2) << 30;
    *sin_x = sdf_fast_bits2f(sdf_fast_f2bits(ss) ^ sflip) + (x - x);
    *cos_x = sdf_fast_bits2f(sdf_fast_f2bits(cc) ^ cflip) + (x - x);
}
static inline float sdf_fast_sin(float x) { float s, c; sdf_fast_sincos(x, &s, &c); return s; }
static inline float sdf_fast_cos(float x) { float s, c; sdf_fast_sincos(x, &s, &c); return c; }
static inline float sdf_fast_tan(float x) {
    float q;
    const float r = sdf_fast_reduce(x, &q);
    const float s = sdf_fast_sinpoly(r), c = sdf_fast_cospoly(r);
    return ((q == 1.0f || q == 3.0f) ? -c / s : s / c) + (x - x);
}
/* 2^n for an integral n in [-126, 127], from the bits. */
static inline float sdf_fast_pow2(float n) { return sdf_fast_bits2f((uint32_t)((int32_t)n + 127) << 23); }
static inline float sdf_fast_exp(float x) {
    float xc = x > 89.0f ? 89.0f : (x < -104.0f ? -104.0f : x);
    xc = x != x ? 0.0f : xc;
    const float n = rintf(xc * 1.442695f);
    float r = xc - n * 0.6933594f;
    r = r - n * -0.00021219444f;
    const float z = r * r;
    float p = 0.00019875691f * r + 0.0013981999f;
    p = p * r + 0.008333452f;
    p = p * r + 0.041665796f;
    p = p * r + 0.16666666f;
    p = p * r + 0.5f;
    p = p * z + r + 1.0f;
    const float n1 = floorf(n * 0.5f), n2 = n - n1;  /* 2^n as two normal factors */
    const float res = p * sdf_fast_pow2(n1) * sdf_fast_pow2(n2);
    return x != x ? x : res;
}
static inline float sdf_fast_log(float x) {
    const bool sub = x < 1.1754944e-38f;
    const float xs = sub ? x * 8388608.0f : x;
    const uint32_t bits = sdf_fast_f2bits(xs);
    const int32_t e = (int32_t)((bits >> 23) & 0xFFu) - 127;
    float m = sdf_fast_bits2f((bits & 0x007FFFFFu) | 0x3F800000u);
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
static inline float sdf_fast_atanpoly(float t) {
    const float z = t * t;
    float p = 0.080537446f * z + -0.13877685f;
    p = p * z + 0.19977711f;
    p = p * z + -0.3333295f;
    return p * z * t + t;
}
static inline float sdf_fast_atan(float x) {
    const float a = fabsf(x);
    const bool big = a > 2.4142137f, mid = a > 0.41421357f;
    const float t = big ? -1.0f / a : (mid ? (a - 1.0f) / (a + 1.0f) : a);
    const float y0 = big ? 1.5707964f : (mid ? 0.7853982f : 0.0f);
    const float r = y0 + sdf_fast_atanpoly(t);
    return signbit(x) ? -r : r;
}
static inline float sdf_fast_atan2(float y, float x) {
    const float ax = fabsf(x), ay = fabsf(y);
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
static inline float sdf_fast_asin(float x) { return sdf_fast_atan2(x, sqrtf((1.0f - x) * (1.0f + x))); }
static inline float sdf_fast_acos(float x) { return sdf_fast_atan2(sqrtf((1.0f - x) * (1.0f + x)), x); }
/* C's pow: exp(y log|x|), the sign of odd integral powers of negative bases, and C99 Annex F's
 * special cases (pow(x, 0) = pow(1, y) = 1 even for NaN, (-1)^(+-inf) = 1). */
static inline float sdf_fast_pow(float x, float y) {
    const float ax = fabsf(x);
    float r = sdf_fast_exp(y * sdf_fast_log(ax));
    const bool integral = floorf(y) == y, odd = (y - 2.0f * floorf(y * 0.5f)) == 1.0f;
    r = (signbit(x) && odd) ? -r : r;
    r = (x < 0.0f && !integral && x != -INFINITY) ? NAN : r;
    r = (ax == 1.0f && isinf(y)) ? 1.0f : r;
    r = x == 1.0f ? 1.0f : r;
    return y == 0.0f ? 1.0f : r;
}

#endif /* SDFLANG_PRELUDE_H */
