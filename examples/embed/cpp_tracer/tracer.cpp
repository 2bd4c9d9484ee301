// A C++17 host of a generated C header: an OpenMP sphere tracer on the CPU.
//
//   sdfc compile FILE.sdf --target c --prefix scene -o scene.h
//   g++ -std=c++17 -O2 -fopenmp -I. tracer.cpp -o tracer -lm
//   ./tracer image OUT.ppm WIDTH HEIGHT      the view of `sdfc render FILE.sdf` (its defaults)
//   ./tracer eval POINTS.f32 VALUES.f32       scene_eval at points (float32 x, y, z rows)
//
// It uses the header as it is: scene_defaults() for the params, scene_lipschitz() once for the
// bound L (the step is f / L, which never crosses the surface), scene_eval() per sample.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "scene.h"

namespace {

struct Vec {
    float x, y, z;
};
Vec operator+(Vec a, Vec b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
Vec operator-(Vec a, Vec b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
Vec operator*(float s, Vec a) { return {s * a.x, s * a.y, s * a.z}; }
float dot(Vec a, Vec b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
Vec cross(Vec a, Vec b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }
Vec normalize(Vec a) { return (1.0f / std::sqrt(dot(a, a))) * a; }

// sdfc render's defaults (spec/render.md)
const Vec kEye{2.2f, 1.7f, 2.6f}, kTarget{0.0f, 0.0f, 0.0f}, kUp{0.0f, 1.0f, 0.0f};
const float kFov = 40.0f, kPrecision = 1e-4f;
const Vec kLo{-1.0f, -1.0f, -1.0f}, kHi{1.0f, 1.0f, 1.0f};
const int kMaxSteps = 1500;
const Vec kLight{0.55f, 0.75f, 0.36f}, kAlbedo{0.86f, 0.80f, 0.70f}, kBackground{0.93f, 0.95f, 0.98f};
const float kAmbient = 0.18f;

float f(const scene_params &params, Vec p) { return scene_eval(p.x, p.y, p.z, &params); }

// The ray's span inside the box: [t0, t1], empty when t0 > t1.
void box_span(Vec ro, Vec rd, float &t0, float &t1) {
    const float o[3] = {ro.x, ro.y, ro.z}, d[3] = {rd.x, rd.y, rd.z};
    const float lo[3] = {kLo.x, kLo.y, kLo.z}, hi[3] = {kHi.x, kHi.y, kHi.z};
    t0 = -INFINITY;
    t1 = INFINITY;
    for (int a = 0; a < 3; ++a) {
        const float ta = (lo[a] - o[a]) / d[a], tb = (hi[a] - o[a]) / d[a];
        t0 = std::fmax(t0, std::fmin(ta, tb));
        t1 = std::fmin(t1, std::fmax(ta, tb));
    }
}

unsigned char srgb8(float linear) {
    const float x = std::fmin(std::fmax(linear, 0.0f), 1.0f);
    const float s = x <= 0.0031308f ? 12.92f * x : 1.055f * std::pow(x, 1.0f / 2.4f) - 0.055f;
    return static_cast<unsigned char>(std::lround(s * 255.0f));
}

// One pixel: the fixed strategy of sdfc render, the cut face where the ray enters the solid.
Vec shade(const scene_params &params, float inv_l, Vec eye, Vec rd) {
    float t0, t1;
    box_span(eye, rd, t0, t1);
    t0 = std::fmax(t0, 0.0f);
    if (t0 > t1) return kBackground;
    float t = t0, d = f(params, eye + t * rd) * inv_l;
    const float side = d < 0.0f ? -1.0f : 1.0f;
    int hit = 0, steps = 0;
    Vec n{0.0f, 0.0f, 0.0f};
    if (d < 0.0f && t > 0.0f) {
        hit = 2;
        const Vec p = eye + t * rd;
        const float e[3] = {std::fmin(std::fabs(p.x - kLo.x), std::fabs(kHi.x - p.x)),
                            std::fmin(std::fabs(p.y - kLo.y), std::fabs(kHi.y - p.y)),
                            std::fmin(std::fabs(p.z - kLo.z), std::fabs(kHi.z - p.z))};
        const int a = e[0] <= e[1] && e[0] <= e[2] ? 0 : (e[1] <= e[2] ? 1 : 2);
        const float pa[3] = {p.x, p.y, p.z}, lo[3] = {kLo.x, kLo.y, kLo.z}, hi[3] = {kHi.x, kHi.y, kHi.z};
        float c[3] = {0.0f, 0.0f, 0.0f};
        c[a] = pa[a] - lo[a] < hi[a] - pa[a] ? -1.0f : 1.0f;
        n = {c[0], c[1], c[2]};
    }
    for (int i = 0; i < kMaxSteps && hit == 0; ++i) {
        if (std::fabs(d) < kPrecision * std::fmax(t, 1e-3f) || std::isnan(d)) {
            hit = std::isnan(d) ? 0 : 1;
            break;
        }
        if (t > t1) break;
        steps += 1;
        t += side * d;
        d = f(params, eye + t * rd) * inv_l;
    }
    if (hit == 0 && steps >= kMaxSteps && std::fabs(d) < 10.0f * kPrecision * std::fmax(t, 1e-3f) && t <= t1) hit = 1;
    if (hit == 0) return kBackground;
    const Vec p = eye + t * rd;
    if (hit == 1) {
        const float h = 1e-3f * std::sqrt(dot(kHi - kLo, kHi - kLo));
        const Vec dx{h, 0.0f, 0.0f}, dy{0.0f, h, 0.0f}, dz{0.0f, 0.0f, h};
        n = {f(params, p + dx) - f(params, p - dx), f(params, p + dy) - f(params, p - dy),
             f(params, p + dz) - f(params, p - dz)};
        const float len = std::sqrt(dot(n, n));
        n = len > 0.0f ? (1.0f / len) * n : Vec{0.0f, 0.0f, 0.0f};
        if (dot(n, rd) > 0.0f) n = -1.0f * n;
    }
    const float lit = std::fmax(dot(n, normalize(kLight)), 0.0f);
    return (kAmbient + (1.0f - kAmbient) * lit) * kAlbedo;
}

int image(const char *path, int width, int height) {
    const scene_params params = scene_defaults();
    const float L = scene_lipschitz(&params);  // once: it reads the params only
    if (!std::isfinite(L)) {
        std::fprintf(stderr, "tracer: the entry has no Lipschitz bound at these params\n");
        return 1;
    }
    const float inv_l = L > 0.0f ? 1.0f / L : 1.0f;
    const Vec fwd = normalize(kTarget - kEye), right = normalize(cross(fwd, normalize(kUp))), up = cross(right, fwd);
    const float th = std::tan(kFov * 3.14159265f / 360.0f), aspect = static_cast<float>(width) / height;
    std::vector<unsigned char> rgb(static_cast<size_t>(width) * height * 3);
#pragma omp parallel for schedule(dynamic, 1)
    for (int y = 0; y < height; ++y) {
        for (int x = 0; x < width; ++x) {
            const float sx = (2.0f * (x + 0.5f) / width - 1.0f) * th * aspect;
            const float sy = (1.0f - 2.0f * (y + 0.5f) / height) * th;
            const Vec c = shade(params, inv_l, kEye, normalize(fwd + sx * right + sy * up));
            unsigned char *px = &rgb[(static_cast<size_t>(y) * width + x) * 3];
            px[0] = srgb8(c.x);
            px[1] = srgb8(c.y);
            px[2] = srgb8(c.z);
        }
    }
    FILE *out = std::fopen(path, "wb");
    if (!out) return 1;
    std::fprintf(out, "P6\n%d %d\n255\n", width, height);
    std::fwrite(rgb.data(), 1, rgb.size(), out);
    return std::fclose(out) == 0 ? 0 : 1;
}

int eval(const char *in_path, const char *out_path) {
    FILE *in = std::fopen(in_path, "rb");
    if (!in) return 1;
    std::vector<float> pts;
    float buf[3];
    while (std::fread(buf, sizeof(float), 3, in) == 3) pts.insert(pts.end(), buf, buf + 3);
    std::fclose(in);
    const scene_params params = scene_defaults();
    std::vector<float> values(pts.size() / 3);
#pragma omp parallel for
    for (long i = 0; i < static_cast<long>(values.size()); ++i)
        values[i] = scene_eval(pts[3 * i], pts[3 * i + 1], pts[3 * i + 2], &params);
    FILE *out = std::fopen(out_path, "wb");
    if (!out) return 1;
    std::fwrite(values.data(), sizeof(float), values.size(), out);
    return std::fclose(out) == 0 ? 0 : 1;
}

}  // namespace

int main(int argc, char **argv) {
    if (argc == 5 && std::strcmp(argv[1], "image") == 0) return image(argv[2], std::atoi(argv[3]), std::atoi(argv[4]));
    if (argc == 4 && std::strcmp(argv[1], "eval") == 0) return eval(argv[2], argv[3]);
    std::fprintf(stderr, "usage: tracer image OUT.ppm WIDTH HEIGHT | tracer eval POINTS.f32 VALUES.f32\n");
    return 2;
}
