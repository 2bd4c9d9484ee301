// sdflang GLSL prelude: what GLSL lacks for sdflang's semantics (sdflang/evaluate.py is the
// reference). Valid in GLSL 4.50 and GLSL ES 3.00. Float only.
#ifndef SDFLANG_PRELUDE_GLSL
#define SDFLANG_PRELUDE_GLSL

// 1 or -1, and x itself for zeros and NaN.
float sdf_sign(float x) { return x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : x); }

// Written out (not GLSL's mod) so every implementation computes the same expression.
float sdf_mod(float x, float y) { return x - y * floor(x / y); }
// C's fmod: the remainder of truncated division, with the sign of x. One fused step and a
// correction give the exact result while the quotient is below 2^24 (beyond that the last
// bits of a float32 quotient are lost, and this can differ from C's exact fmod).
float sdf_fmod(float x, float y) {
    if (x != x || y != y || isinf(x) || y == 0.0) {
        return uintBitsToFloat(0x7FC00000u);
    }
    if (isinf(y) || x == 0.0) {
        return x;
    }
    float n = trunc(x / y);
#if __VERSION__ >= 400
    // x - n * y with n * y split exactly into hi + lo (Dekker); `precise` keeps the compiler
    // from re-associating it.
    precise float cn = 4097.0 * n;
    precise float nh = cn - (cn - n);
    precise float nl = n - nh;
    precise float cy = 4097.0 * y;
    precise float yh = cy - (cy - y);
    precise float yl = y - yh;
    precise float hi = n * y;
    precise float lo = ((nh * yh - hi) + nh * yl + nl * yh) + nl * yl;
    precise float r = (x - hi) - lo;
#else
    float r = x - n * y;
#endif
    float ay = abs(y);
    float s = x < 0.0 ? -ay : ay;
    if (r != 0.0 && (r < 0.0) != (x < 0.0)) {
        r += s;
    }
    if (abs(r) >= ay) {
        r -= s;
    }
    return r;
}

// C's pow for negative bases with integral exponents, signed zeros and NaN (GLSL leaves
// pow(x < 0, y) and pow(0, y) undefined).
float sdf_pow(float x, float y) {
    if (x == 1.0 || y == 0.0 || (x == -1.0 && isinf(y))) {
        return 1.0;
    }
    if (x != x || y != y) {
        return (y == 0.0 || x == 1.0) ? 1.0 : uintBitsToFloat(0x7FC00000u);
    }
    bool odd = floor(y) == y && floor(y * 0.5) * 2.0 != y;
    bool negative_base = (floatBitsToUint(x) >> 31) != 0u;
    if (x == 0.0) {
        float r = y == 0.0 ? 1.0 : (y > 0.0 ? 0.0 : uintBitsToFloat(0x7F800000u));
        return (negative_base && odd) ? -r : r;
    }
    if (x > 0.0) {
        return pow(x, y);
    }
    if (isinf(x)) {
        float r = y > 0.0 ? uintBitsToFloat(0x7F800000u) : 0.0;
        return odd ? -r : r;
    }
    if (floor(y) != y) {
        return uintBitsToFloat(0x7FC00000u);
    }
    float r = pow(-x, y);
    return odd ? -r : r;
}

// atan, atan2, asin and acos written out: GLSL lets implementations approximate them loosely
// (Mesa's llvmpipe is off by 5e-4), so sdflang uses Cephes' atanf polynomial (about 2 ulp)
// and C's conventions for atan2 at zeros and signed zeros.
float sdf_atan(float x) {
    float ax = abs(x);
    float base = 0.0;
    float z = ax;
    if (ax > 2.414213562373095) {
        base = 1.5707963267948966;
        z = -1.0 / ax;
    } else if (ax > 0.4142135623730950) {
        base = 0.7853981633974483;
        z = (ax - 1.0) / (ax + 1.0);
    }
    float zz = z * z;
    float r = base + ((((8.05374449538e-2 * zz - 1.38776856032e-1) * zz + 1.99777106478e-1) * zz
                       - 3.33329491539e-1) * zz * z + z);
    return x < 0.0 ? -r : r;
}

float sdf_atan2(float y, float x) {
    bool y_negative = (floatBitsToUint(y) >> 31) != 0u;
    bool x_negative = (floatBitsToUint(x) >> 31) != 0u;
    if (x != x || y != y) {
        return x + y;
    }
    if (isinf(x) && isinf(y)) {
        float r = x < 0.0 ? 2.356194490192345 : 0.7853981633974483;
        return y_negative ? -r : r;
    }
    if (y == 0.0) {
        float r = x_negative ? 3.141592653589793 : 0.0;
        return y_negative ? -r : r;
    }
    if (x == 0.0) {
        return y_negative ? -1.5707963267948966 : 1.5707963267948966;
    }
    float a = sdf_atan(y / x);
    if (x < 0.0) {
        a += y_negative ? -3.141592653589793 : 3.141592653589793;
    }
    return a;
}

float sdf_asin(float x) { return sdf_atan2(x, sqrt((1.0 - x) * (1.0 + x))); }
float sdf_acos(float x) { return sdf_atan2(sqrt((1.0 - x) * (1.0 + x)), x); }

// min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0.
float sdf_smin(float a, float b, float k) {
    float h = max(k - abs(a - b), 0.0);
    return k > 0.0 ? min(a, b) - h * h * 0.25 / k : min(a, b);
}

// The distance from a point (cell units) to the nearest cell outside its 2x2x2 (around the
// nearest corner) or 3x3x3 neighbourhood: the clamp of min reductions.
float sdf_reach_axis2(float c) { return 1.0 - abs(c - floor(c + 0.5)); }
float sdf_reach_axis3(float c) { float f = floor(c); return min(c - f + 1.0, f + 2.0 - c); }
float sdf_reach2(float x, float y, float z) { return min(min(sdf_reach_axis2(x), sdf_reach_axis2(y)), sdf_reach_axis2(z)); }
float sdf_reach3(float x, float y, float z) { return min(min(sdf_reach_axis3(x), sdf_reach_axis3(y)), sdf_reach_axis3(z)); }

// Float to integer: truncation toward zero, saturating at the ends of the range, NaN -> 0.
int sdf_f2i(float x) { return x != x ? 0 : (x >= 2147483647.0 ? 2147483647 : (x <= -2147483648.0 ? (-2147483647 - 1) : int(x))); }
uint sdf_f2u(float x) { return (x != x || x <= 0.0) ? 0u : (x >= 4294967295.0 ? 4294967295u : uint(x)); }

int sdf_iabs(int a) { return a < 0 ? int(0u - uint(a)) : a; }
int sdf_idiv(int a, int b) { return b == 0 ? 0 : (b == -1 ? int(0u - uint(a)) : a / b); }
int sdf_irem(int a, int b) { return (b == 0 || b == -1) ? 0 : a - (a / b) * b; }
uint sdf_udiv(uint a, uint b) { return b == 0u ? 0u : a / b; }
uint sdf_urem(uint a, uint b) { return b == 0u ? 0u : a % b; }

// Interval helpers of the runtime Lipschitz bound (spec/lipschitz.md, "The bound in the
// generated code"): a product that takes 0 * inf as 0, NaN ends (inf - inf) widened to the whole
// line, and the ends of the range of sin over [lo, hi], widened for rounding (the argument is
// reduced first: GPU sin is inaccurate at large arguments). Branch-free (spec/abi.md, "The bound
// in GLSL"): SwiftShader compiles ?:, && and || and early returns as branches, and branches in
// the bound's loops took it minutes to compile; mix(x, y, bool) is GLSL's select, and any / all
// of bvecs its non-short-circuit || and &&.
float sdf_ivp(float x, float y) { return mix(x * y, 0.0, any(equal(vec2(x, y), vec2(0.0)))); }
float sdf_ivlo(float x) { return mix(x, -uintBitsToFloat(0x7F800000u), isnan(x)); }
float sdf_ivhi(float x) { return mix(x, uintBitsToFloat(0x7F800000u), isnan(x)); }
// Outward rounding of the box bound's ends (P_box): x widened below or above by 2^-20 of itself and
// the least normal number, more than the rounding of one operation (branch-free).
float sdf_boxdn(float x) { return x * mix(1.00000095367431640625, 0.99999904632568359375, x > 0.0) - 1.1754944e-38; }
float sdf_boxup(float x) { return x * mix(0.99999904632568359375, 1.00000095367431640625, x > 0.0) + 1.1754944e-38; }
float sdf_ivsinhi(float lo, float hi) {
    // beyond 2^20 the reduction loses more than the widening covers: no information
    float m = max(abs(lo), abs(hi));
    bool wide = !all(lessThan(vec2(hi - lo, m), vec2(6.2831853, 1048576.0)));
    float k = floor(lo / 6.28318530718) * 6.28318530718;
    float l = lo - k, h = hi - k;
    bool peak = floor((h - 1.5707963268) / 6.28318530718) >= ceil((l - 1.5707963268) / 6.28318530718);
    return mix(min(1.0, max(sin(l), sin(h)) + 1e-4 + 1e-6 * m), 1.0, any(bvec2(wide, peak)));
}
float sdf_ivsinlo(float lo, float hi) { return -sdf_ivsinhi(lo + 3.14159265359, hi + 3.14159265359); }


// sdflang's own float32 math, `--math fast` (spec/abi.md, "Math modes"): branch-free,
// range-reduced polynomials, the same operations in the C, OpenCL and GLSL preludes and in
// sdflang/fastmath.py (the reference evaluator's model), so that every target computes the same
// bits when it evaluates float expressions as written (no contraction into fused multiply-adds,
// no fast-math options; in GLSL 4.50 `precise` forbids the contraction). Selects instead of branches, so loops over points vectorize.
#if __VERSION__ >= 400
#define SDF_PRECISE precise
#else
#define SDF_PRECISE
#endif
bool sdf_fast_signbit(float x) { return (floatBitsToUint(x) >> 31) != 0u; }
// The reduced argument clamped to [-0.8, 0.8] (only the inexact reduction beyond |x| = 65536 goes past
// it; the polynomials then stay within [-1, 1]).
float sdf_fast_clamp_r(float r) { return r > 0.8 ? 0.8 : (r < -0.8 ? -0.8 : r); }
// x - j pi/2 with j = roundEven(x 2/pi), pi/2 in four parts (the first three of 8 bits, so j * part
// is exact while |j| < 2^16); q = j mod 4.
float sdf_fast_reduce(float x, out float q) {
    SDF_PRECISE float xr = abs(x) < 1073741824.0 ? x : 0.0;  // |x| >= 2^30, NaN: no digits of the angle left
    SDF_PRECISE float j = roundEven(xr * 0.63661975);
    SDF_PRECISE float r = xr - j * 1.5703125;
    r = r - j * 0.0004825592;
    r = r - j * 1.2665987e-06;
    r = r - j * 9.920935e-10;
    q = j - 4.0 * floor(j * 0.25);
    return r;
}
float sdf_fast_sinpoly(float r) {
    SDF_PRECISE float z = r * r;
    SDF_PRECISE float p = -0.00019515296 * z + 0.008332161;
    p = p * z + -0.16666655;
    SDF_PRECISE float v = p * z * r + r;
    return v;
}
float sdf_fast_cospoly(float r) {
    SDF_PRECISE float z = r * r;
    SDF_PRECISE float p = 2.4433157e-05 * z + -0.0013887316;
    p = p * z + 0.041666646;
    SDF_PRECISE float v = p * z * z - 0.5 * z + 1.0;
    return v;
}
void sdf_fast_sincos(float x, out float sin_x, out float cos_x) {
    SDF_PRECISE float q;
    SDF_PRECISE float r = sdf_fast_clamp_r(sdf_fast_reduce(x, q));
    SDF_PRECISE float s = sdf_fast_sinpoly(r), c = sdf_fast_cospoly(r);
    bool odd = q == 1.0 || q == 3.0;  // two-way selects only: compilers if-convert them
    SDF_PRECISE float ss = odd ? c : s, cc = odd ? s : c;
    sin_x = (q >= 2.0 ? -ss : ss) + (x - x);
    cos_x = ((q == 1.0 || q == 2.0) ? -cc : cc) + (x - x);
}
float sdf_fast_sin(float x) { float s, c; sdf_fast_sincos(x, s, c); return s; }
float sdf_fast_cos(float x) { float s, c; sdf_fast_sincos(x, s, c); return c; }
float sdf_fast_tan(float x) {
    SDF_PRECISE float q;
    SDF_PRECISE float r = sdf_fast_reduce(x, q);
    SDF_PRECISE float s = sdf_fast_sinpoly(r), c = sdf_fast_cospoly(r);
    return ((q == 1.0 || q == 3.0) ? -c / s : s / c) + (x - x);
}
// 2^n for an integral n in [-126, 127], from the bits.
float sdf_fast_pow2(float n) { return uintBitsToFloat(uint(int(n) + 127) << 23); }
float sdf_fast_exp(float x) {
    SDF_PRECISE float xc = x > 89.0 ? 89.0 : (x < -104.0 ? -104.0 : x);
    xc = isnan(x) ? 0.0 : xc;
    SDF_PRECISE float n = roundEven(xc * 1.442695);
    SDF_PRECISE float r = xc - n * 0.6933594;
    r = r - n * -0.00021219444;
    SDF_PRECISE float z = r * r;
    SDF_PRECISE float p = 0.00019875691 * r + 0.0013981999;
    p = p * r + 0.008333452;
    p = p * r + 0.041665796;
    p = p * r + 0.16666666;
    p = p * r + 0.5;
    p = p * z + r + 1.0;
    SDF_PRECISE float n1 = floor(n * 0.5), n2 = n - n1;  // 2^n as two normal factors
    SDF_PRECISE float res = p * sdf_fast_pow2(n1) * sdf_fast_pow2(n2);
    return isnan(x) ? x : res;
}
float sdf_fast_log(float x) {
    bool sub = x < 1.1754944e-38;
    SDF_PRECISE float xs = sub ? x * 8388608.0 : x;
    uint bits = floatBitsToUint(xs);
    int e = int((bits >> 23) & 0xFFu) - 127;
    SDF_PRECISE float m = uintBitsToFloat((bits & 0x007FFFFFu) | 0x3F800000u);
    bool big = m > 1.4142135;
    m = big ? m * 0.5 : m;
    SDF_PRECISE float ef = float(e) + (big ? 1.0 : 0.0) - (sub ? 23.0 : 0.0);
    SDF_PRECISE float f = m - 1.0, z = f * f;
    SDF_PRECISE float p = 0.070376836 * f + -0.1151461;
    p = p * f + 0.116769984;
    p = p * f + -0.12420141;
    p = p * f + 0.14249323;
    p = p * f + -0.16668057;
    p = p * f + 0.20000714;
    p = p * f + -0.24999994;
    p = p * f + 0.3333333;
    SDF_PRECISE float y = p * f * z;
    y = y + ef * -0.00021219444;
    y = y - 0.5 * z;
    SDF_PRECISE float res = f + y;
    res = res + ef * 0.6933594;
    res = x == 0.0 ? uintBitsToFloat(0xFF800000u) : res;
    res = x == uintBitsToFloat(0x7F800000u) ? uintBitsToFloat(0x7F800000u) : res;
    return (x < 0.0 || isnan(x)) ? uintBitsToFloat(0x7FC00000u) : res;
}
float sdf_fast_atanpoly(float t) {
    SDF_PRECISE float z = t * t;
    SDF_PRECISE float p = 0.080537446 * z + -0.13877685;
    p = p * z + 0.19977711;
    p = p * z + -0.3333295;
    SDF_PRECISE float v = p * z * t + t;
    return v;
}
float sdf_fast_atan(float x) {
    SDF_PRECISE float a = abs(x);
    bool big = a > 2.4142137, mid = a > 0.41421357;
    SDF_PRECISE float t = big ? -1.0 / a : (mid ? (a - 1.0) / (a + 1.0) : a);
    SDF_PRECISE float y0 = big ? 1.5707964 : (mid ? 0.7853982 : 0.0);
    SDF_PRECISE float r = y0 + sdf_fast_atanpoly(t);
    return sdf_fast_signbit(x) ? -r : r;
}
float sdf_fast_atan2(float y, float x) {
    SDF_PRECISE float ax = abs(x), ay = abs(y);
    SDF_PRECISE float mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
    SDF_PRECISE float a = mx == 0.0 ? 0.0 : (mn == mx ? 1.0 : mn / mx);
    bool mid = a > 0.41421357;
    SDF_PRECISE float t = mid ? (a - 1.0) / (a + 1.0) : a;
    SDF_PRECISE float r = (mid ? 0.7853982 : 0.0) + sdf_fast_atanpoly(t);
    r = ay > ax ? 1.5707964 - r : r;
    r = sdf_fast_signbit(x) ? 3.1415927 - r : r;
    r = sdf_fast_signbit(y) ? -r : r;
    return (isnan(x) || isnan(y)) ? x + y : r;
}
float sdf_fast_asin(float x) { return sdf_fast_atan2(x, sqrt((1.0 - x) * (1.0 + x))); }
float sdf_fast_acos(float x) { return sdf_fast_atan2(sqrt((1.0 - x) * (1.0 + x)), x); }
// C's pow: exp(y log|x|), the sign of odd integral powers of negative bases, and C99 Annex F's
// special cases (pow(x, 0) = pow(1, y) = 1 even for NaN, (-1)^(+-inf) = 1).
float sdf_fast_pow(float x, float y) {
    SDF_PRECISE float ax = abs(x);
    SDF_PRECISE float r = sdf_fast_exp(y * sdf_fast_log(ax));
    bool integral = floor(y) == y, odd = (y - 2.0 * floor(y * 0.5)) == 1.0;
    r = (sdf_fast_signbit(x) && odd) ? -r : r;
    r = (x < 0.0 && !integral && !isinf(x)) ? uintBitsToFloat(0x7FC00000u) : r;
    r = (ax == 1.0 && isinf(y)) ? 1.0 : r;
    r = x == 1.0 ? 1.0 : r;
    return y == 0.0 ? 1.0 : r;
}

#endif
