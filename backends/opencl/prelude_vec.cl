/* sdflang OpenCL C prelude, 16-lane part: the helpers of prelude.cl for the explicit-vector grid
 * kernel P_gridv (spec/abi.md, "Grids"), which evaluates 16 consecutive points along x per
 * work-item in float16 values. Each function is its scalar namesake (sdf_ -> sdfv_) lane by lane:
 * the same operations in the same order, selects where the scalar code has ?:, so every lane
 * holds the scalar function's bits (a comparison of vectors gives -1 for true, and select picks
 * by the sign bit). Float precision only. */
#ifndef SDFLANG_PRELUDE_VEC_CL
#define SDFLANG_PRELUDE_VEC_CL

typedef float16 sdfv_float;
typedef int16 sdfv_int;   /* also the type of masks: -1 true, 0 false */
typedef uint16 sdfv_uint;

/* sdf_f2i and sdf_f2u lane by lane: saturating, truncating, NaN -> 0 */
SDF_INLINE sdfv_int sdfv_f2i(sdfv_float x) { return select(convert_int16_sat_rtz(x), (sdfv_int)0, isnan(x)); }
SDF_INLINE sdfv_uint sdfv_f2u(sdfv_float x) { return select(convert_uint16_sat_rtz(x), (sdfv_uint)0u, isnan(x)); }

/* rint by the 2^23 trick (PoCL's 16-lane rint is slower): |t| + 2^23 rounds to an integer (ties to
 * even) while |t| < 2^23, larger floats are integers already; the sign comes back by copysign
 * (-0 for t in (-0.5, -0]), NaN and infinities pass through. */
SDF_INLINE sdfv_float sdfv_rint(sdfv_float t) {
    const sdfv_float a = fabs(t);
    return select(t, copysign((a + 8388608.0f) - 8388608.0f, t), a < 8388608.0f);
}

SDF_INLINE sdfv_float sdfv_mod(sdfv_float x, sdfv_float y) { return x - y * floor(x / y); }
SDF_INLINE sdfv_float sdfv_sign(sdfv_float x) {
    return select(select(x, (sdfv_float)-1.0f, x < 0.0f), (sdfv_float)1.0f, x > 0.0f);
}
SDF_INLINE sdfv_float sdfv_smin(sdfv_float a, sdfv_float b, sdfv_float k) {
    sdfv_float h = fmax(k - fabs(a - b), (sdfv_float)0.0f);
    return select(fmin(a, b), fmin(a, b) - h * h * 0.25f / k, k > 0.0f);
}
SDF_INLINE sdfv_float sdfv_reach_axis2(sdfv_float c) { return 1.0f - fabs(c - floor(c + 0.5f)); }
SDF_INLINE sdfv_float sdfv_reach_axis3(sdfv_float c) { sdfv_float f = floor(c); return fmin(c - f + 1.0f, f + 2.0f - c); }
SDF_INLINE sdfv_float sdfv_reach2(sdfv_float x, sdfv_float y, sdfv_float z) {
    return fmin(fmin(sdfv_reach_axis2(x), sdfv_reach_axis2(y)), sdfv_reach_axis2(z));
}
SDF_INLINE sdfv_float sdfv_reach3(sdfv_float x, sdfv_float y, sdfv_float z) {
    return fmin(fmin(sdfv_reach_axis3(x), sdfv_reach_axis3(y)), sdfv_reach_axis3(z));
}

SDF_INLINE sdfv_int sdfv_iadd(sdfv_int a, sdfv_int b) { return as_int16(as_uint16(a) + as_uint16(b)); }
SDF_INLINE sdfv_int sdfv_isub(sdfv_int a, sdfv_int b) { return as_int16(as_uint16(a) - as_uint16(b)); }
SDF_INLINE sdfv_int sdfv_imul(sdfv_int a, sdfv_int b) { return as_int16(as_uint16(a) * as_uint16(b)); }
SDF_INLINE sdfv_int sdfv_ineg(sdfv_int a) { return as_int16(0u - as_uint16(a)); }
SDF_INLINE sdfv_int sdfv_iabs(sdfv_int a) { return select(a, sdfv_ineg(a), a < 0); }
SDF_INLINE sdfv_int sdfv_isign(sdfv_int a) { return (a < 0) - (a > 0); }  /* masks are -1 */
/* the lanes whose divisor is 0 or -1 divide by 1 (a zero divisor traps, INT_MIN / -1 overflows) */
SDF_INLINE sdfv_int sdfv_idiv(sdfv_int a, sdfv_int b) {
    const sdfv_int q = a / select(b, (sdfv_int)1, b == 0 || b == -1);
    return select(select(q, sdfv_ineg(a), b == -1), (sdfv_int)0, b == 0);
}
SDF_INLINE sdfv_int sdfv_irem(sdfv_int a, sdfv_int b) {
    const sdfv_int bad = b == 0 || b == -1;
    return select(a % select(b, (sdfv_int)1, bad), (sdfv_int)0, bad);
}
SDF_INLINE sdfv_int sdfv_imin(sdfv_int a, sdfv_int b) { return min(a, b); }
SDF_INLINE sdfv_int sdfv_imax(sdfv_int a, sdfv_int b) { return max(a, b); }
SDF_INLINE sdfv_int sdfv_ishl(sdfv_int a, sdfv_int b) { return as_int16(as_uint16(a) << (as_uint16(b) & 31u)); }
SDF_INLINE sdfv_int sdfv_ishr(sdfv_int a, sdfv_int b) { return a >> (b & 31); }
SDF_INLINE sdfv_uint sdfv_udiv(sdfv_uint a, sdfv_uint b) {
    return select(a / select(b, (sdfv_uint)1u, b == 0u), (sdfv_uint)0u, b == 0u);
}
SDF_INLINE sdfv_uint sdfv_urem(sdfv_uint a, sdfv_uint b) {
    return select(a % select(b, (sdfv_uint)1u, b == 0u), (sdfv_uint)0u, b == 0u);
}
SDF_INLINE sdfv_uint sdfv_umin(sdfv_uint a, sdfv_uint b) { return min(a, b); }
SDF_INLINE sdfv_uint sdfv_umax(sdfv_uint a, sdfv_uint b) { return max(a, b); }
SDF_INLINE sdfv_uint sdfv_ushl(sdfv_uint a, sdfv_uint b) { return a << (b & 31u); }
SDF_INLINE sdfv_uint sdfv_ushr(sdfv_uint a, sdfv_uint b) { return a >> (b & 31u); }

/* `--math fast`: prelude.cl's sdf_fast_* lane by lane. */
SDF_INLINE sdfv_float sdfv_fast_clamp_r(sdfv_float r) {
    return select(select(r, (sdfv_float)-0.8f, r < -0.8f), (sdfv_float)0.8f, r > 0.8f);
}
SDF_INLINE sdfv_float sdfv_fast_reduce(sdfv_float x, sdfv_float *q) {
    const sdfv_float xr = select((sdfv_float)0.0f, x, fabs(x) < 1073741824.0f);
    const sdfv_float j = sdfv_rint(xr * 0.63661975f);
    sdfv_float r = xr - j * 1.5703125f;
    r = r - j * 0.0004825592f;
    r = r - j * 1.2665987e-06f;
    r = r - j * 9.920935e-10f;
    *q = j - 4.0f * floor(j * 0.25f);
    return r;
}
SDF_INLINE sdfv_float sdfv_fast_sinpoly(sdfv_float r) {
    const sdfv_float z = r * r;
    sdfv_float p = -0.00019515296f * z + 0.008332161f;
    p = p * z + -0.16666655f;
    return p * z * r + r;
}
SDF_INLINE sdfv_float sdfv_fast_cospoly(sdfv_float r) {
    const sdfv_float z = r * r;
    sdfv_float p = 2.4433157e-05f * z + -0.0013887316f;
    p = p * z + 0.041666646f;
    return p * z * z - 0.5f * z + 1.0f;
}
SDF_INLINE void sdfv_fast_sincos(sdfv_float x, sdfv_float *sin_x, sdfv_float *cos_x) {
    sdfv_float q;
    const sdfv_float r = sdfv_fast_clamp_r(sdfv_fast_reduce(x, &q));
    const sdfv_float s = sdfv_fast_sinpoly(r), c = sdfv_fast_cospoly(r);
    const sdfv_int odd = q == 1.0f || q == 3.0f;
    const sdfv_float ss = select(s, c, odd), cc = select(c, s, odd);
    *sin_x = select(ss, -ss, q >= 2.0f) + (x - x);
    *cos_x = select(cc, -cc, q == 1.0f || q == 2.0f) + (x - x);
}
SDF_INLINE sdfv_float sdfv_fast_sin(sdfv_float x) { sdfv_float s, c; sdfv_fast_sincos(x, &s, &c); return s; }
SDF_INLINE sdfv_float sdfv_fast_cos(sdfv_float x) { sdfv_float s, c; sdfv_fast_sincos(x, &s, &c); return c; }
SDF_INLINE sdfv_float sdfv_fast_tan(sdfv_float x) {
    sdfv_float q;
    const sdfv_float r = sdfv_fast_reduce(x, &q);
    const sdfv_float s = sdfv_fast_sinpoly(r), c = sdfv_fast_cospoly(r);
    return select(s / c, -c / s, q == 1.0f || q == 3.0f) + (x - x);
}
SDF_INLINE sdfv_float sdfv_fast_pow2(sdfv_float n) { return as_float16(as_uint16(convert_int16(n) + 127) << 23); }
SDF_INLINE sdfv_float sdfv_fast_exp(sdfv_float x) {
    sdfv_float xc = select(select(x, (sdfv_float)-104.0f, x < -104.0f), (sdfv_float)89.0f, x > 89.0f);
    xc = select(xc, (sdfv_float)0.0f, x != x);
    const sdfv_float n = sdfv_rint(xc * 1.442695f);
    sdfv_float r = xc - n * 0.6933594f;
    r = r - n * -0.00021219444f;
    const sdfv_float z = r * r;
    sdfv_float p = 0.00019875691f * r + 0.0013981999f;
    p = p * r + 0.008333452f;
    p = p * r + 0.041665796f;
    p = p * r + 0.16666666f;
    p = p * r + 0.5f;
    p = p * z + r + 1.0f;
    const sdfv_float n1 = floor(n * 0.5f), n2 = n - n1;
    const sdfv_float res = p * sdfv_fast_pow2(n1) * sdfv_fast_pow2(n2);
    return select(res, x, x != x);
}
SDF_INLINE sdfv_float sdfv_fast_log(sdfv_float x) {
    const sdfv_int sub = x < 1.1754944e-38f;
    const sdfv_float xs = select(x, x * 8388608.0f, sub);
    const sdfv_uint bits = as_uint16(xs);
    const sdfv_int e = as_int16((bits >> 23) & 0xFFu) - 127;
    sdfv_float m = as_float16((bits & 0x007FFFFFu) | 0x3F800000u);
    const sdfv_int big = m > 1.4142135f;
    m = select(m, m * 0.5f, big);
    const sdfv_float ef = convert_float16(e) + select((sdfv_float)0.0f, (sdfv_float)1.0f, big)
                          - select((sdfv_float)0.0f, (sdfv_float)23.0f, sub);
    const sdfv_float f = m - 1.0f, z = f * f;
    sdfv_float p = 0.070376836f * f + -0.1151461f;
    p = p * f + 0.116769984f;
    p = p * f + -0.12420141f;
    p = p * f + 0.14249323f;
    p = p * f + -0.16668057f;
    p = p * f + 0.20000714f;
    p = p * f + -0.24999994f;
    p = p * f + 0.3333333f;
    sdfv_float y = p * f * z;
    y = y + ef * -0.00021219444f;
    y = y - 0.5f * z;
    sdfv_float res = f + y;
    res = res + ef * 0.6933594f;
    res = select(res, (sdfv_float)(-INFINITY), x == 0.0f);
    res = select(res, (sdfv_float)INFINITY, x == INFINITY);
    return select(res, (sdfv_float)NAN, x < 0.0f || x != x);
}
SDF_INLINE sdfv_float sdfv_fast_atanpoly(sdfv_float t) {
    const sdfv_float z = t * t;
    sdfv_float p = 0.080537446f * z + -0.13877685f;
    p = p * z + 0.19977711f;
    p = p * z + -0.3333295f;
    return p * z * t + t;
}
SDF_INLINE sdfv_float sdfv_fast_atan(sdfv_float x) {
    const sdfv_float a = fabs(x);
    const sdfv_int big = a > 2.4142137f, mid = a > 0.41421357f;
    const sdfv_float t = select(select(a, (a - 1.0f) / (a + 1.0f), mid), -1.0f / a, big);
    const sdfv_float y0 = select(select((sdfv_float)0.0f, (sdfv_float)0.7853982f, mid), (sdfv_float)1.5707964f, big);
    const sdfv_float r = y0 + sdfv_fast_atanpoly(t);
    return select(r, -r, signbit(x));
}
SDF_INLINE sdfv_float sdfv_fast_atan2(sdfv_float y, sdfv_float x) {
    const sdfv_float ax = fabs(x), ay = fabs(y);
    const sdfv_float mx = select(ay, ax, ax > ay), mn = select(ax, ay, ax > ay);
    const sdfv_float a = select(select(mn / mx, (sdfv_float)1.0f, mn == mx), (sdfv_float)0.0f, mx == 0.0f);
    const sdfv_int mid = a > 0.41421357f;
    const sdfv_float t = select(a, (a - 1.0f) / (a + 1.0f), mid);
    sdfv_float r = select((sdfv_float)0.0f, (sdfv_float)0.7853982f, mid) + sdfv_fast_atanpoly(t);
    r = select(r, 1.5707964f - r, ay > ax);
    r = select(r, 3.1415927f - r, signbit(x));
    r = select(r, -r, signbit(y));
    return select(r, x + y, x != x || y != y);
}
SDF_INLINE sdfv_float sdfv_fast_asin(sdfv_float x) { return sdfv_fast_atan2(x, sqrt((1.0f - x) * (1.0f + x))); }
SDF_INLINE sdfv_float sdfv_fast_acos(sdfv_float x) { return sdfv_fast_atan2(sqrt((1.0f - x) * (1.0f + x)), x); }
SDF_INLINE sdfv_float sdfv_fast_pow(sdfv_float x, sdfv_float y) {
    const sdfv_float ax = fabs(x);
    sdfv_float r = sdfv_fast_exp(y * sdfv_fast_log(ax));
    const sdfv_int integral = floor(y) == y, odd = (y - 2.0f * floor(y * 0.5f)) == 1.0f;
    r = select(r, -r, signbit(x) && odd);
    r = select(r, (sdfv_float)NAN, x < 0.0f && !integral && x != -INFINITY);
    r = select(r, (sdfv_float)1.0f, ax == 1.0f && isinf(y));
    r = select(r, (sdfv_float)1.0f, x == 1.0f);
    return select(r, (sdfv_float)1.0f, y == 0.0f);
}

#endif
