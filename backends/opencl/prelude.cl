/* sdflang OpenCL C prelude: what OpenCL C 1.2 lacks for sdflang's semantics
 * (sdflang/evaluate.py is the reference). Integer helpers give 32-bit wrap-around and a zero
 * result for a zero divisor. `sdf_real` is float, or double when cl_khr_fp64 is enabled by
 * the generated file (SDFLANG_DOUBLE). */
#ifndef SDFLANG_PRELUDE_CL
#define SDFLANG_PRELUDE_CL

#ifdef SDFLANG_DOUBLE
typedef double sdf_real;
#else
typedef float sdf_real;
#endif

sdf_real sdf_mod(sdf_real x, sdf_real y) { return x - y * floor(x / y); }

/* 1 or -1, and x itself for zeros and NaN (OpenCL's sign gives 0 for NaN). */
sdf_real sdf_sign(sdf_real x) { return x > (sdf_real)0 ? (sdf_real)1 : (x < (sdf_real)0 ? (sdf_real)-1 : x); }

/* min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0. */
sdf_real sdf_smin(sdf_real a, sdf_real b, sdf_real k) {
    sdf_real h = fmax(k - fabs(a - b), (sdf_real)0);
    return k > (sdf_real)0 ? fmin(a, b) - h * h * (sdf_real)0.25 / k : fmin(a, b);
}

/* The distance from a point (cell units) to the nearest cell outside its 2x2x2 (around the
 * nearest corner) or 3x3x3 neighbourhood: the clamp of min reductions. */
sdf_real sdf_reach_axis2(sdf_real c) { return (sdf_real)1 - fabs(c - floor(c + (sdf_real)0.5)); }
sdf_real sdf_reach_axis3(sdf_real c) { sdf_real f = floor(c); return fmin(c - f + (sdf_real)1, f + (sdf_real)2 - c); }
sdf_real sdf_reach2(sdf_real x, sdf_real y, sdf_real z) { return fmin(fmin(sdf_reach_axis2(x), sdf_reach_axis2(y)), sdf_reach_axis2(z)); }
sdf_real sdf_reach3(sdf_real x, sdf_real y, sdf_real z) { return fmin(fmin(sdf_reach_axis3(x), sdf_reach_axis3(y)), sdf_reach_axis3(z)); }

int sdf_iadd(int a, int b) { return as_int(as_uint(a) + as_uint(b)); }
int sdf_isub(int a, int b) { return as_int(as_uint(a) - as_uint(b)); }
int sdf_imul(int a, int b) { return as_int(as_uint(a) * as_uint(b)); }
int sdf_ineg(int a) { return as_int(0u - as_uint(a)); }
int sdf_iabs(int a) { return a < 0 ? sdf_ineg(a) : a; }
int sdf_isign(int a) { return (a > 0) - (a < 0); }
int sdf_idiv(int a, int b) { return b == 0 ? 0 : (b == -1 ? sdf_ineg(a) : a / b); }
int sdf_irem(int a, int b) { return (b == 0 || b == -1) ? 0 : a % b; }
int sdf_imin(int a, int b) { return min(a, b); }
int sdf_imax(int a, int b) { return max(a, b); }
int sdf_ishl(int a, int b) { return as_int(as_uint(a) << (as_uint(b) & 31u)); }
int sdf_ishr(int a, int b) { return a >> (b & 31); }
uint sdf_udiv(uint a, uint b) { return b == 0u ? 0u : a / b; }
uint sdf_urem(uint a, uint b) { return b == 0u ? 0u : a % b; }
uint sdf_umin(uint a, uint b) { return min(a, b); }
uint sdf_umax(uint a, uint b) { return max(a, b); }
uint sdf_ushl(uint a, uint b) { return a << (b & 31u); }
uint sdf_ushr(uint a, uint b) { return a >> (b & 31u); }

/* Interval helpers of the runtime Lipschitz bound (spec/lipschitz.md, "The bound in the
 * generated code"): a product that takes 0 * inf as 0, NaN ends (inf - inf) widened to the whole
 * line, and the ends of the range of sin over [lo, hi], widened for rounding. */
sdf_real sdf_ivp(sdf_real x, sdf_real y) { return (x == (sdf_real)0 || y == (sdf_real)0) ? (sdf_real)0 : x * y; }
sdf_real sdf_ivlo(sdf_real x) { return isnan(x) ? -INFINITY : x; }
sdf_real sdf_ivhi(sdf_real x) { return isnan(x) ? INFINITY : x; }
sdf_real sdf_ivsinhi(sdf_real lo, sdf_real hi) {
    const sdf_real two_pi = (sdf_real)6.283185307179586, half_pi = (sdf_real)1.5707963267948966;
    const sdf_real m = fmax(fabs(lo), fabs(hi));
#ifdef SDFLANG_DOUBLE
    const sdf_real limit = 1099511627776.0, widen = 1e-12 + 8.0 * DBL_EPSILON * m;
#else
    const sdf_real limit = 1048576.0f, widen = 1e-5f + 8.0f * FLT_EPSILON * m;
#endif
    /* beyond the limit the reduction loses more than the widening covers: no information */
    if (!(hi - lo < two_pi) || !(m < limit)) return (sdf_real)1;
    sdf_real k = floor(lo / two_pi) * two_pi;
    lo -= k; hi -= k;
    if (floor((hi - half_pi) / two_pi) >= ceil((lo - half_pi) / two_pi)) return (sdf_real)1;
    return fmin((sdf_real)1, fmax(sin(lo), sin(hi)) + widen);
}
sdf_real sdf_ivsinlo(sdf_real lo, sdf_real hi) {
    const sdf_real pi = (sdf_real)3.141592653589793;
    return -sdf_ivsinhi(lo + pi, hi + pi);
}

#endif
