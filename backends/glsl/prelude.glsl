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
// reduced first: GPU sin is inaccurate at large arguments).
float sdf_ivp(float x, float y) { return (x == 0.0 || y == 0.0) ? 0.0 : x * y; }
float sdf_ivlo(float x) { return isnan(x) ? -uintBitsToFloat(0x7F800000u) : x; }
float sdf_ivhi(float x) { return isnan(x) ? uintBitsToFloat(0x7F800000u) : x; }
float sdf_ivsinhi(float lo, float hi) {
    // beyond 2^20 the reduction loses more than the widening covers: no information
    float m = max(abs(lo), abs(hi));
    if (!(hi - lo < 6.2831853) || !(m < 1048576.0)) return 1.0;
    float k = floor(lo / 6.28318530718) * 6.28318530718;
    lo -= k; hi -= k;
    if (floor((hi - 1.5707963268) / 6.28318530718) >= ceil((lo - 1.5707963268) / 6.28318530718)) return 1.0;
    return min(1.0, max(sin(lo), sin(hi)) + 1e-4 + 1e-6 * m);
}
float sdf_ivsinlo(float lo, float hi) { return -sdf_ivsinhi(lo + 3.14159265359, hi + 3.14159265359); }

#endif
