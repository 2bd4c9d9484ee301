// sdflang GLSL prelude: what GLSL lacks for sdflang's semantics (sdflang/evaluate.py is the
// reference). Valid in GLSL 4.50 and GLSL ES 3.00. Float only.
#ifndef SDFLANG_PRELUDE_GLSL
#define SDFLANG_PRELUDE_GLSL

// Written out (not GLSL's mod) so every implementation computes the same expression.
float sdf_mod(float x, float y) { return x - y * floor(x / y); }
// C's fmod: the remainder of truncated division, with the sign of x.
float sdf_fmod(float x, float y) { return x - y * trunc(x / y); }

// C's pow for negative bases with integral exponents (GLSL leaves pow(x < 0, y) undefined).
float sdf_pow(float x, float y) {
    if (x >= 0.0) {
        return x == 0.0 ? (y == 0.0 ? 1.0 : (y > 0.0 ? 0.0 : uintBitsToFloat(0x7F800000u))) : pow(x, y);
    }
    if (floor(y) != y) {
        return uintBitsToFloat(0x7FC00000u);
    }
    float r = pow(-x, y);
    return (floor(y * 0.5) * 2.0 == y) ? r : -r;
}

// min(a, b) - max(k - |a - b|, 0)^2 / (4 k); plain min for k <= 0.
float sdf_smin(float a, float b, float k) {
    float h = max(k - abs(a - b), 0.0);
    return k > 0.0 ? min(a, b) - h * h * 0.25 / k : min(a, b);
}

int sdf_iabs(int a) { return a < 0 ? int(0u - uint(a)) : a; }
int sdf_idiv(int a, int b) { return b == 0 ? 0 : (b == -1 ? int(0u - uint(a)) : a / b); }
int sdf_irem(int a, int b) { return (b == 0 || b == -1) ? 0 : a - (a / b) * b; }
uint sdf_udiv(uint a, uint b) { return b == 0u ? 0u : a / b; }
uint sdf_urem(uint a, uint b) { return b == 0u ? 0u : a % b; }

#endif
