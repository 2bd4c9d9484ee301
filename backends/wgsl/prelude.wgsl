// sdflang WGSL prelude: what WGSL lacks for sdflang's semantics (sdflang/evaluate.py is the
// reference), written as the GLSL prelude is (backends/glsl/prelude.glsl). Float only. WGSL has no
// ?: (select(f, t, c) evaluates both), no isnan or isinf (bit tests here), no infinity literal
// (bitcast) and no out parameters (pointers).

// Infinity and NaN from private variables: a const-expression that gives either is a shader-creation
// error in WGSL (browsers' compilers reject it), a value read at run time is not.
var<private> sdf_inf_bits: u32 = 0x7F800000u;
var<private> sdf_nan_bits: u32 = 0x7FC00000u;
fn sdf_inf() -> f32 { return bitcast<f32>(sdf_inf_bits); }
fn sdf_nan() -> f32 { return bitcast<f32>(sdf_nan_bits); }
fn sdf_isnan(x: f32) -> bool { return (bitcast<u32>(x) & 0x7FFFFFFFu) > 0x7F800000u; }
fn sdf_isinf(x: f32) -> bool { return (bitcast<u32>(x) & 0x7FFFFFFFu) == 0x7F800000u; }
fn sdf_signbit(x: f32) -> bool { return (bitcast<u32>(x) >> 31u) != 0u; }

// 1 or -1, and x itself for zeros and NaN.
fn sdf_sign(x: f32) -> f32 { return select(select(x, -1.0f, x < 0.0f), 1.0f, x > 0.0f); }

// Written out (not WGSL's %) so every implementation computes the same expression.
fn sdf_mod(x: f32, y: f32) -> f32 { return x - y * floor(x / y); }
// C's fmod: the remainder of truncated division, with the sign of x. x - n y with n y split
// exactly into hi + lo (Dekker), then a correction: exact while the quotient is below 2^24.
fn sdf_fmod(x: f32, y: f32) -> f32 {
    if (sdf_isnan(x) || sdf_isnan(y) || sdf_isinf(x) || y == 0.0f) {
        return sdf_nan();
    }
    if (sdf_isinf(y) || x == 0.0f) {
        return x;
    }
    let n = trunc(x / y);
    let cn = 4097.0f * n;
    let nh = cn - (cn - n);
    let nl = n - nh;
    let cy = 4097.0f * y;
    let yh = cy - (cy - y);
    let yl = y - yh;
    let hi = n * y;
    let lo = ((nh * yh - hi) + nh * yl + nl * yh) + nl * yl;
    var r = (x - hi) - lo;
    let ay = abs(y);
    let s = select(ay, -ay, x < 0.0f);
    if (r != 0.0f && (r < 0.0f) != (x < 0.0f)) {
        r += s;
    }
    if (abs(r) >= ay) {
        r -= s;
    }
    return r;
}

// C's pow for negative bases with integral exponents, signed zeros and NaN.
fn sdf_pow(x: f32, y: f32) -> f32 {
    if (x == 1.0f || y == 0.0f || (x == -1.0f && sdf_isinf(y))) {
        return 1.0f;
    }
    if (sdf_isnan(x) || sdf_isnan(y)) {
        return sdf_nan();
    }
    let odd = floor(y) == y && floor(y * 0.5f) * 2.0f != y;
    let negative_base = sdf_signbit(x);
    if (x == 0.0f) {
        let r = select(select(sdf_inf(), 0.0f, y > 0.0f), 1.0f, y == 0.0f);
        return select(r, -r, negative_base && odd);
    }
    if (x > 0.0f) {
        return pow(x, y);
    }
    if (sdf_isinf(x)) {
        let r = select(0.0f, sdf_inf(), y > 0.0f);
        return select(r, -r, odd);
    }
    if (floor(y) != y) {
        return sdf_nan();
    }
    let r = pow(-x, y);
    return select(r, -r, odd);
}

// atan, atan2, asin and acos written out (Cephes' atanf polynomial, C's conventions at zeros).
fn sdf_atan(x: f32) -> f32 {
    let ax = abs(x);
    var base = 0.0f;
    var z = ax;
    if (ax > 2.414213562373095f) {
        base = 1.5707963267948966f;
        z = -1.0f / ax;
    } else if (ax > 0.4142135623730950f) {
        base = 0.7853981633974483f;
        z = (ax - 1.0f) / (ax + 1.0f);
    }
    let zz = z * z;
    let r = base + ((((8.05374449538e-2f * zz - 1.38776856032e-1f) * zz + 1.99777106478e-1f) * zz
                     - 3.33329491539e-1f) * zz * z + z);
    return select(r, -r, x < 0.0f);
}

fn sdf_atan2(y: f32, x: f32) -> f32 {
    let y_negative = sdf_signbit(y);
    let x_negative = sdf_signbit(x);
    if (sdf_isnan(x) || sdf_isnan(y)) {
        return x + y;
    }
    if (sdf_isinf(x) && sdf_isinf(y)) {
        let r = select(0.7853981633974483f, 2.356194490192345f, x < 0.0f);
        return select(r, -r, y_negative);
    }
    if (y == 0.0f) {
        let r = select(0.0f, 3.141592653589793f, x_negative);
        return select(r, -r, y_negative);
    }
    if (x == 0.0f) {
        return select(1.5707963267948966f, -1.5707963267948966f, y_negative);
    }
    var a = sdf_atan(y / x);
    if (x < 0.0f) {
        a += select(3.141592653589793f, -3.141592653589793f, y_negative);
    }
    return a;
}

fn sdf_asin(x: f32) -> f32 { return sdf_atan2(x, sqrt((1.0f - x) * (1.0f + x))); }
fn sdf_acos(x: f32) -> f32 { return sdf_atan2(sqrt((1.0f - x) * (1.0f + x)), x); }

// min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0.
fn sdf_smin(a: f32, b: f32, k: f32) -> f32 {
    let h = max(k - abs(a - b), 0.0f);
    return select(min(a, b), min(a, b) - h * h * 0.25f / k, k > 0.0f);
}

// The distance from a point (cell units) to the nearest cell outside its 2x2x2 (around the
// nearest corner) or 3x3x3 neighbourhood: the clamp of min reductions.
fn sdf_reach_axis2(c: f32) -> f32 { return 1.0f - abs(c - floor(c + 0.5f)); }
fn sdf_reach_axis3(c: f32) -> f32 { let f = floor(c); return min(c - f + 1.0f, f + 2.0f - c); }
fn sdf_reach2(x: f32, y: f32, z: f32) -> f32 { return min(min(sdf_reach_axis2(x), sdf_reach_axis2(y)), sdf_reach_axis2(z)); }
fn sdf_reach3(x: f32, y: f32, z: f32) -> f32 { return min(min(sdf_reach_axis3(x), sdf_reach_axis3(y)), sdf_reach_axis3(z)); }

// Float to integer: truncation toward zero, saturating at the ends of the range, NaN -> 0.
fn sdf_f2i(x: f32) -> i32 {
    return select(select(select(i32(x), i32(-2147483648), x <= -2147483648.0f), 2147483647i, x >= 2147483648.0f), 0i,
                  sdf_isnan(x));
}
fn sdf_f2u(x: f32) -> u32 {
    return select(select(u32(x), 4294967295u, x >= 4294967296.0f), 0u, sdf_isnan(x) || x <= 0.0f);
}

fn sdf_iabs(a: i32) -> i32 { return select(a, i32(0u - u32(a)), a < 0i); }
fn sdf_idiv(a: i32, b: i32) -> i32 {
    if (b == 0i) { return 0i; }
    if (b == -1i) { return i32(0u - u32(a)); }
    return a / b;
}
fn sdf_irem(a: i32, b: i32) -> i32 {
    if (b == 0i || b == -1i) { return 0i; }
    return a - (a / b) * b;
}
fn sdf_udiv(a: u32, b: u32) -> u32 { return select(a / max(b, 1u), 0u, b == 0u); }
fn sdf_urem(a: u32, b: u32) -> u32 { return select(a % max(b, 1u), 0u, b == 0u); }
fn sdf_isign(a: i32) -> i32 { return select(select(0i, -1i, a < 0i), 1i, a > 0i); }

// Interval helpers of the runtime Lipschitz bound (spec/lipschitz.md): a product that takes
// 0 * inf as 0, NaN ends widened to the whole line, the ends of sin over [lo, hi] (widened).
fn sdf_ivp(x: f32, y: f32) -> f32 { return select(x * y, 0.0f, x == 0.0f || y == 0.0f); }
fn sdf_ivlo(x: f32) -> f32 { return select(x, -sdf_inf(), sdf_isnan(x)); }
fn sdf_ivhi(x: f32) -> f32 { return select(x, sdf_inf(), sdf_isnan(x)); }
// Outward rounding of the box bound's ends (P_box): x widened below or above by 2^-20 of itself and
// the least normal number, more than the rounding of one operation.
fn sdf_boxdn(x: f32) -> f32 { return x * select(1.00000095367431640625f, 0.99999904632568359375f, x > 0.0f) - 1.1754944e-38f; }
fn sdf_boxup(x: f32) -> f32 { return x * select(0.99999904632568359375f, 1.00000095367431640625f, x > 0.0f) + 1.1754944e-38f; }
fn sdf_ivsinhi(lo: f32, hi: f32) -> f32 {
    // beyond 2^20 the reduction loses more than the widening covers: no information
    let m = max(abs(lo), abs(hi));
    let wide = !(hi - lo < 6.2831853f && m < 1048576.0f);
    let k = floor(lo / 6.28318530718f) * 6.28318530718f;
    let l = lo - k;
    let h = hi - k;
    let peak = floor((h - 1.5707963268f) / 6.28318530718f) >= ceil((l - 1.5707963268f) / 6.28318530718f);
    return select(min(1.0f, max(sin(l), sin(h)) + 1e-4f + 1e-6f * m), 1.0f, wide || peak);
}
fn sdf_ivsinlo(lo: f32, hi: f32) -> f32 { return -sdf_ivsinhi(lo + 3.14159265359f, hi + 3.14159265359f); }

// sdflang's own float32 math, `--math fast` (spec/abi.md, "Math modes"): the same operations as
// the C, OpenCL and GLSL preludes and sdflang/fastmath.py, so the bits are theirs wherever the
// implementation evaluates float expressions as written (WGSL cannot forbid fused multiply-adds).
fn sdf_fast_clamp_r(r: f32) -> f32 { return select(select(r, -0.8f, r < -0.8f), 0.8f, r > 0.8f); }
// x - j pi/2 with j = roundEven(x 2/pi), pi/2 in four parts; q = j mod 4.
fn sdf_fast_reduce(x: f32, q: ptr<function, f32>) -> f32 {
    let xr = select(0.0f, x, abs(x) < 1073741824.0f);  // |x| >= 2^30, NaN: no digits of the angle left
    let j = round(xr * 0.63661975f);
    var r = xr - j * 1.5703125f;
    r = r - j * 0.0004825592f;
    r = r - j * 1.2665987e-06f;
    r = r - j * 9.920935e-10f;
    *q = j - 4.0f * floor(j * 0.25f);
    return r;
}
fn sdf_fast_sinpoly(r: f32) -> f32 {
    let z = r * r;
    var p = -0.00019515296f * z + 0.008332161f;
    p = p * z + -0.16666655f;
    return p * z * r + r;
}
fn sdf_fast_cospoly(r: f32) -> f32 {
    let z = r * r;
    var p = 2.4433157e-05f * z + -0.0013887316f;
    p = p * z + 0.041666646f;
    return p * z * z - 0.5f * z + 1.0f;
}
fn sdf_fast_sincos(x: f32, sin_x: ptr<function, f32>, cos_x: ptr<function, f32>) {
    var q: f32;
    let r = sdf_fast_clamp_r(sdf_fast_reduce(x, &q));
    let s = sdf_fast_sinpoly(r);
    let c = sdf_fast_cospoly(r);
    let odd = q == 1.0f || q == 3.0f;
    let ss = select(s, c, odd);
    let cc = select(c, s, odd);
    *sin_x = select(ss, -ss, q >= 2.0f) + (x - x);
    *cos_x = select(cc, -cc, q == 1.0f || q == 2.0f) + (x - x);
}
fn sdf_fast_sin(x: f32) -> f32 { var s: f32; var c: f32; sdf_fast_sincos(x, &s, &c); return s; }
fn sdf_fast_cos(x: f32) -> f32 { var s: f32; var c: f32; sdf_fast_sincos(x, &s, &c); return c; }
fn sdf_fast_tan(x: f32) -> f32 {
    var q: f32;
    let r = sdf_fast_reduce(x, &q);
    let s = sdf_fast_sinpoly(r);
    let c = sdf_fast_cospoly(r);
    return select(s / c, -c / s, q == 1.0f || q == 3.0f) + (x - x);
}
// 2^n for an integral n in [-126, 127], from the bits.
fn sdf_fast_pow2(n: f32) -> f32 { return bitcast<f32>(u32(i32(n) + 127i) << 23u); }
fn sdf_fast_exp(x: f32) -> f32 {
    var xc = select(select(x, -104.0f, x < -104.0f), 89.0f, x > 89.0f);
    xc = select(xc, 0.0f, sdf_isnan(x));
    let n = round(xc * 1.442695f);
    var r = xc - n * 0.6933594f;
    r = r - n * -0.00021219444f;
    let z = r * r;
    var p = 0.00019875691f * r + 0.0013981999f;
    p = p * r + 0.008333452f;
    p = p * r + 0.041665796f;
    p = p * r + 0.16666666f;
    p = p * r + 0.5f;
    p = p * z + r + 1.0f;
    let n1 = floor(n * 0.5f);
    let n2 = n - n1;  // 2^n as two normal factors
    let res = p * sdf_fast_pow2(n1) * sdf_fast_pow2(n2);
    return select(res, x, sdf_isnan(x));
}
fn sdf_fast_log(x: f32) -> f32 {
    let sub = x < 1.1754944e-38f;
    let xs = select(x, x * 8388608.0f, sub);
    let bits = bitcast<u32>(xs);
    let e = i32((bits >> 23u) & 0xFFu) - 127i;
    var m = bitcast<f32>((bits & 0x007FFFFFu) | 0x3F800000u);
    let big = m > 1.4142135f;
    m = select(m, m * 0.5f, big);
    let ef = f32(e) + select(0.0f, 1.0f, big) - select(0.0f, 23.0f, sub);
    let f = m - 1.0f;
    let z = f * f;
    var p = 0.070376836f * f + -0.1151461f;
    p = p * f + 0.116769984f;
    p = p * f + -0.12420141f;
    p = p * f + 0.14249323f;
    p = p * f + -0.16668057f;
    p = p * f + 0.20000714f;
    p = p * f + -0.24999994f;
    p = p * f + 0.3333333f;
    var y = p * f * z;
    y = y + ef * -0.00021219444f;
    y = y - 0.5f * z;
    var res = f + y;
    res = res + ef * 0.6933594f;
    res = select(res, -sdf_inf(), x == 0.0f);
    res = select(res, sdf_inf(), x == sdf_inf());
    return select(res, sdf_nan(), x < 0.0f || sdf_isnan(x));
}
fn sdf_fast_atanpoly(t: f32) -> f32 {
    let z = t * t;
    var p = 0.080537446f * z + -0.13877685f;
    p = p * z + 0.19977711f;
    p = p * z + -0.3333295f;
    return p * z * t + t;
}
fn sdf_fast_atan(x: f32) -> f32 {
    let a = abs(x);
    let big = a > 2.4142137f;
    let mid = a > 0.41421357f;
    let t = select(select(a, (a - 1.0f) / (a + 1.0f), mid), -1.0f / a, big);
    let y0 = select(select(0.0f, 0.7853982f, mid), 1.5707964f, big);
    let r = y0 + sdf_fast_atanpoly(t);
    return select(r, -r, sdf_signbit(x));
}
fn sdf_fast_atan2(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let mx = select(ay, ax, ax > ay);
    let mn = select(ax, ay, ax > ay);
    let a = select(select(mn / mx, 1.0f, mn == mx), 0.0f, mx == 0.0f);
    let mid = a > 0.41421357f;
    let t = select(a, (a - 1.0f) / (a + 1.0f), mid);
    var r = select(0.0f, 0.7853982f, mid) + sdf_fast_atanpoly(t);
    r = select(r, 1.5707964f - r, ay > ax);
    r = select(r, 3.1415927f - r, sdf_signbit(x));
    r = select(r, -r, sdf_signbit(y));
    return select(r, x + y, sdf_isnan(x) || sdf_isnan(y));
}
fn sdf_fast_asin(x: f32) -> f32 { return sdf_fast_atan2(x, sqrt((1.0f - x) * (1.0f + x))); }
fn sdf_fast_acos(x: f32) -> f32 { return sdf_fast_atan2(sqrt((1.0f - x) * (1.0f + x)), x); }
// C's pow: exp(y log|x|), the sign of odd integral powers of negative bases, and C99 Annex F's
// special cases (pow(x, 0) = pow(1, y) = 1 even for NaN, (-1)^(+-inf) = 1).
fn sdf_fast_pow(x: f32, y: f32) -> f32 {
    let ax = abs(x);
    var r = sdf_fast_exp(y * sdf_fast_log(ax));
    let integral = floor(y) == y;
    let odd = (y - 2.0f * floor(y * 0.5f)) == 1.0f;
    r = select(r, -r, sdf_signbit(x) && odd);
    r = select(r, sdf_nan(), x < 0.0f && !integral && !sdf_isinf(x));
    r = select(r, 1.0f, ax == 1.0f && sdf_isinf(y));
    r = select(r, 1.0f, x == 1.0f);
    return select(r, 1.0f, y == 0.0f);
}
