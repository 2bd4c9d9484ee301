/* sdflang OpenCL C prelude, the float helpers: written once for both precisions. The generated
 * file instantiates it with `sdf_real` = float and the names as written, and with `sdf_real` =
 * double and every name with `_d` appended (sdf_mod_d, ...), each under its own guard: float and
 * double files concatenated into one program each get their own helpers (spec/abi.md). */
#ifndef SDFLANG_PRELUDE_CL_$PREC
#define SDFLANG_PRELUDE_CL_$PREC

SDF_INLINE sdf_real sdf_mod(sdf_real x, sdf_real y) { return x - y * floor(x / y); }

/* 1 or -1, and x itself for zeros and NaN (OpenCL's sign gives 0 for NaN). */
SDF_INLINE sdf_real sdf_sign(sdf_real x) { return x > (sdf_real)0 ? (sdf_real)1 : (x < (sdf_real)0 ? (sdf_real)-1 : x); }

/* min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0. */
SDF_INLINE sdf_real sdf_smin(sdf_real a, sdf_real b, sdf_real k) {
    sdf_real h = fmax(k - fabs(a - b), (sdf_real)0);
    return k > (sdf_real)0 ? fmin(a, b) - h * h * (sdf_real)0.25 / k : fmin(a, b);
}

/* The distance from a point (cell units) to the nearest cell outside its 2x2x2 (around the
 * nearest corner) or 3x3x3 neighbourhood: the clamp of min reductions. */
SDF_INLINE sdf_real sdf_reach_axis2(sdf_real c) { return (sdf_real)1 - fabs(c - floor(c + (sdf_real)0.5)); }
SDF_INLINE sdf_real sdf_reach_axis3(sdf_real c) { sdf_real f = floor(c); return fmin(c - f + (sdf_real)1, f + (sdf_real)2 - c); }
SDF_INLINE sdf_real sdf_reach2(sdf_real x, sdf_real y, sdf_real z) { return fmin(fmin(sdf_reach_axis2(x), sdf_reach_axis2(y)), sdf_reach_axis2(z)); }
SDF_INLINE sdf_real sdf_reach3(sdf_real x, sdf_real y, sdf_real z) { return fmin(fmin(sdf_reach_axis3(x), sdf_reach_axis3(y)), sdf_reach_axis3(z)); }

/* Saturating, truncating conversions to int and uint with NaN -> 0, as OpenCL specifies for
 * convert_int_sat_rtz (PoCL on CPUs without AVX-512 gives INT_MIN for NaN: the check is explicit). */
SDF_INLINE int sdf_f2i(sdf_real x) { return isnan(x) ? 0 : convert_int_sat_rtz(x); }
SDF_INLINE uint sdf_f2u(sdf_real x) { return isnan(x) ? 0u : convert_uint_sat_rtz(x); }

/* Interval helpers of the runtime Lipschitz bound (spec/lipschitz.md, "The bound in the
 * generated code"): a product that takes 0 * inf as 0, NaN ends (inf - inf) widened to the whole
 * line, and the ends of the range of sin over [lo, hi], widened for rounding. */
SDF_INLINE sdf_real sdf_ivp(sdf_real x, sdf_real y) { return (x == (sdf_real)0 || y == (sdf_real)0) ? (sdf_real)0 : x * y; }
SDF_INLINE sdf_real sdf_ivlo(sdf_real x) { return isnan(x) ? -INFINITY : x; }
SDF_INLINE sdf_real sdf_ivhi(sdf_real x) { return isnan(x) ? INFINITY : x; }
/* Outward rounding of the box bound's ends (P_box): x widened below or above by 2^-20 of itself
 * (2^-49 in double) and the least normal number, more than the rounding of one operation. */
#define SDF_BOX_EPS ((sdf_real)(sizeof(sdf_real) == 4 ? 9.5367431640625e-07 : 1.7763568394002505e-15))
#define SDF_BOX_TINY ((sdf_real)(sizeof(sdf_real) == 4 ? 1.1754944e-38 : 2.2250738585072014e-308))
SDF_INLINE sdf_real sdf_boxdn(sdf_real x) { return (x > (sdf_real)0 ? x * ((sdf_real)1 - SDF_BOX_EPS) : x * ((sdf_real)1 + SDF_BOX_EPS)) - SDF_BOX_TINY; }
SDF_INLINE sdf_real sdf_boxup(sdf_real x) { return (x > (sdf_real)0 ? x * ((sdf_real)1 + SDF_BOX_EPS) : x * ((sdf_real)1 - SDF_BOX_EPS)) + SDF_BOX_TINY; }
#undef SDF_BOX_EPS
#undef SDF_BOX_TINY
SDF_INLINE sdf_real sdf_ivsinhi(sdf_real lo, sdf_real hi) {
    const sdf_real two_pi = (sdf_real)6.283185307179586, half_pi = (sdf_real)1.5707963267948966;
    const sdf_real m = fmax(fabs(lo), fabs(hi));
    const sdf_real limit = $SIN_LIMIT, widen = $SIN_WIDEN;
    /* beyond the limit the reduction loses more than the widening covers: no information */
    if (!(hi - lo < two_pi) || !(m < limit)) return (sdf_real)1;
    sdf_real k = floor(lo / two_pi) * two_pi;
    lo -= k; hi -= k;
    if (floor((hi - half_pi) / two_pi) >= ceil((lo - half_pi) / two_pi)) return (sdf_real)1;
    return fmin((sdf_real)1, fmax(sin(lo), sin(hi)) + widen);
}
SDF_INLINE sdf_real sdf_ivsinlo(sdf_real lo, sdf_real hi) {
    const sdf_real pi = (sdf_real)3.141592653589793;
    return -sdf_ivsinhi(lo + pi, hi + pi);
}

#endif
