/* sdflang C prelude: what C99 lacks for sdflang's semantics (sdflang/evaluate.py is the
 * reference). Integer helpers give 32-bit wrap-around and a zero result for a zero divisor;
 * float helpers exist in float (suffix f) and double precision. Header-only, C99 and C++. */
#ifndef SDFLANG_PRELUDE_H
#define SDFLANG_PRELUDE_H

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdbool.h>

static inline float sdf_modf(float x, float y) { return x - y * floorf(x / y); }
static inline double sdf_mod(double x, double y) { return x - y * floor(x / y); }

static inline float sdf_signf(float x) { return x > 0.0f ? 1.0f : (x < 0.0f ? -1.0f : x); }
static inline double sdf_sign(double x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : x); }

/* min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0. */
static inline float sdf_sminf(float a, float b, float k) {
    float h = fmaxf(k - fabsf(a - b), 0.0f);
    return k > 0.0f ? fminf(a, b) - h * h * 0.25f / k : fminf(a, b);
}
static inline double sdf_smin(double a, double b, double k) {
    double h = fmax(k - fabs(a - b), 0.0);
    return k > 0.0 ? fmin(a, b) - h * h * 0.25 / k : fmin(a, b);
}

/* The distance from a point (cell units) to the nearest cell outside its 2x2x2 (around the
 * nearest corner) or 3x3x3 neighbourhood: the clamp of min reductions. */
static inline float sdf_reach_axis2f(float c) { return 1.0f - fabsf(c - floorf(c + 0.5f)); }
static inline float sdf_reach_axis3f(float c) { float f = floorf(c); return fminf(c - f + 1.0f, f + 2.0f - c); }
static inline double sdf_reach_axis2(double c) { return 1.0 - fabs(c - floor(c + 0.5)); }
static inline double sdf_reach_axis3(double c) { double f = floor(c); return fmin(c - f + 1.0, f + 2.0 - c); }
static inline float sdf_reach2f(float x, float y, float z) { return fminf(fminf(sdf_reach_axis2f(x), sdf_reach_axis2f(y)), sdf_reach_axis2f(z)); }
static inline float sdf_reach3f(float x, float y, float z) { return fminf(fminf(sdf_reach_axis3f(x), sdf_reach_axis3f(y)), sdf_reach_axis3f(z)); }
static inline double sdf_reach2(double x, double y, double z) { return fmin(fmin(sdf_reach_axis2(x), sdf_reach_axis2(y)), sdf_reach_axis2(z)); }
static inline double sdf_reach3(double x, double y, double z) { return fmin(fmin(sdf_reach_axis3(x), sdf_reach_axis3(y)), sdf_reach_axis3(z)); }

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

#endif /* SDFLANG_PRELUDE_H */
