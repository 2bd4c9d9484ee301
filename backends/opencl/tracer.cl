/* sdflang's OpenCL sphere tracer (spec/render.md): Algorithm 1 of the seed (Sec. 2.2) with the
 * step strategies of its Table 1, Lambertian shading, optional soft shadows and ambient
 * occlusion, and per-pixel statistics.
 *
 * It is appended to an entry compiled with `sdfc compile --target opencl --prefix scene`, so it
 * calls `scene_eval(px, py, pz, &params)` with a `scene_params` struct; nothing else is
 * specific to the entry. The host (sdflang/render.py) builds it with
 *   -D SDF_STRATEGY=n   0 fixed, 1 bisection, 2 adaptive (every step), 3 every-N,
 *                       4 gated-fmod (eq. 12), 5 gated-level (eq. 13), 6 reference,
 *                       7 local (steps by a brick map of box bounds, kernel sdf_bricks)
 *   -D SDF_SHADOWS=0|1, -D SDF_AO=0|1, -D SDF_CUT=0|1, -D SDF_OVERLAP=0|1,
 *   -D SDF_FORWARD=0|1 (the gradient check by forward instead of central differences),
 *   -D SDF_PACKET=0|1, -D SDF_CHUNK=n (packets.cl, appended after this file: the packet kernel)
 * The traced field is u = f / L with L the entry's Lipschitz bound at the params, so a step of
 * |u| never crosses the surface. bisection over-relaxes the step (reverting where it may have
 * jumped a thin feature); the adaptive strategies (Algorithm 1) multiply it by a step factor
 * 1 / lerp(delta_min, 1, clamp(gain |grad u|, 0, 1)) >= 1 where the local gradient is below the
 * bound. Both bisect back to the surface when a step crosses it.
 *
 * opt (float16):
 *   s0-s2 box lo, s3-s5 box hi, s6 1/L, s7 precision, s8 t_min, s9 t_max,
 *   sa grad eps, sb delta_min, sc gradient gain, sd band, se gate scale, sf step factor
 *   (bisection's over-relaxation, the reference's fraction)
 * shade (float16):
 *   s0-s2 light direction (unit), s3 ambient, s4-s6 albedo, s7 normal eps,
 *   s8 shadow softness k, s9 ao step, sa-sf unused
 * cam (float16): s0-s2 eye, s3-s5 forward, s6-s8 right, s9-sb up, sc tan(fov / 2), sd aspect
 * bricks, bdims, bsize (local only; other strategies pass one unused brick): the box [lo, hi]
 * cut into bdims.x * bdims.y * bdims.z bricks of edge bsize.xyz, x fastest; brick c holds
 * scene_box over [lo + bsize c - bsize.w, lo + bsize (c + 1) + bsize.w] as (fmin, fmax, Lmax, 0)
 */

#ifndef SDF_STRATEGY
#define SDF_STRATEGY 0
#endif
#ifndef SDF_SHADOWS
#define SDF_SHADOWS 0
#endif
#ifndef SDF_AO
#define SDF_AO 0
#endif
#ifndef SDF_CUT
#define SDF_CUT 1
#endif
#ifndef SDF_OVERLAP
#define SDF_OVERLAP 1
#endif
#ifndef SDF_FORWARD
#define SDF_FORWARD 1
#endif

#define SDF_BISECT_STEPS 6

typedef struct {
    const scene_params *params;
    float inv_l;
    uint evals;      /* field evaluations while marching (bisection included) */
    uint grads;      /* gradient checks (6 evaluations each, 3 with forward differences) */
    uint skipped;    /* bricks crossed without an evaluation (local) */
} sdf_tracer;

static float sdf_u(sdf_tracer *tr, float3 p) {
    tr->evals += 1u;
    return scene_eval(p.x, p.y, p.z, tr->params) * tr->inv_l;
}

static float sdf_f(const scene_params *params, float3 p) {
    return scene_eval(p.x, p.y, p.z, params);
}

/* ComputeGridScale of Algorithm 1: the local gradient of u by central differences, mapped to
 * [0, 1] (1: as steep as the bound allows). */
static float sdf_grid_scale(sdf_tracer *tr, float3 p, float d, float eps, float gain) {
    tr->grads += 1u;
    const float3 dx = (float3)(eps, 0.0f, 0.0f), dy = (float3)(0.0f, eps, 0.0f), dz = (float3)(0.0f, 0.0f, eps);
#if SDF_FORWARD
    /* forward differences from the value at p, which the march already has: 3 evaluations */
    const float inv = tr->inv_l / eps;
    const float f0 = d / tr->inv_l;
    const float gx = (sdf_f(tr->params, p + dx) - f0) * inv;
    const float gy = (sdf_f(tr->params, p + dy) - f0) * inv;
    const float gz = (sdf_f(tr->params, p + dz) - f0) * inv;
#else
    const float inv = tr->inv_l / (2.0f * eps);
    const float gx = (sdf_f(tr->params, p + dx) - sdf_f(tr->params, p - dx)) * inv;
    const float gy = (sdf_f(tr->params, p + dy) - sdf_f(tr->params, p - dy)) * inv;
    const float gz = (sdf_f(tr->params, p + dz) - sdf_f(tr->params, p - dz)) * inv;
#endif
    const float g = sqrt(gx * gx + gy * gy + gz * gz);
    return isnan(g) ? 1.0f : clamp(g * gain, 0.0f, 1.0f);
}

/* The gates D(p) of eq. 12 and 13, on q = p * gate_scale, with a band for the equalities. */
static bool sdf_gate(float3 p, float scale, float band) {
    const float3 q = p * scale;
#if SDF_STRATEGY == 4
    /* fmod(x, n) = x - n trunc(x / n), here without the exact library routine (a gate only) */
    const float3 n = (float3)(7.0f, 11.0f, 5.0f);
    const float3 r = fabs(q - n * trunc(q / n));
    return r.y < band || (r.z < band && r.x < band);
#else
    /* only a gate: the hardware approximations are accurate enough and much cheaper */
    const float g = native_sin(q.x) * native_cos(q.y) + native_sin(q.y) * native_cos(q.z) + native_sin(q.z) * native_cos(q.x);
    return fabs(g - 0.5f) < band;
#endif
}

/* The ray's span inside the box [lo, hi]: (t_enter, t_exit), empty when t_enter > t_exit. */
static float2 sdf_box_span(float3 ro, float3 rd, float3 lo, float3 hi) {
    const float3 inv = 1.0f / rd;
    const float3 a = (lo - ro) * inv, b = (hi - ro) * inv;
    const float3 tmin = fmin(a, b), tmax = fmax(a, b);
    return (float2)(fmax(fmax(tmin.x, tmin.y), tmin.z), fmin(fmin(tmax.x, tmax.y), tmax.z));
}

#if SDF_STRATEGY == 7
/* The brick map of the local strategy: scene_box over each brick of the box, widened by
 * bsize.w on every side (so that a point rounded onto a neighbouring brick's face stays in the
 * box bounded). One work-item per brick: work-item (i, j, k) takes brick step * (i, j, k) and
 * writes it at (k * ny + j) * nx + i of the global size (step 1: the whole map; the host also
 * times a sparse sample of bricks, to price a map before it builds one). */
__kernel void sdf_bricks(const scene_params params, const float16 opt, const int4 step, const float4 bsize,
                         __global float4 *bricks) {
    const int i = (int)get_global_id(0), j = (int)get_global_id(1), k = (int)get_global_id(2);
    const int nx = (int)get_global_size(0), ny = (int)get_global_size(1);
    const int3 c = step.xyz * (int3)(i, j, k);
    const float3 a = opt.s012 + bsize.xyz * convert_float3(c) - bsize.w;
    const float3 b = opt.s012 + bsize.xyz * convert_float3(c + 1) + bsize.w;
    float r[3];
    scene_box(a.x, a.y, a.z, b.x, b.y, b.z, &params, r);
    bricks[(k * ny + j) * nx + i] = (float4)(r[0], r[1], r[2], 0.0f);
}

/* The local strategy (spec/render.md, "local"): the ray walks the brick map. A brick where the
 * field keeps the ray's starting sign with margin (|u| above the hit test's precision * t all
 * the way to the brick's exit) is crossed without an evaluation, to the next brick along the
 * exit axis; in any other brick the ray takes steps of |f| / min(Lmax, L), never past the
 * brick's exit (where its Lmax stops holding) unless a plain step |f| / L goes further. The hit
 * test is fixed's, on u = f / L. */
static void sdf_march_local(sdf_tracer *tr, float3 eye, float3 rd, float t_end, float precision, int max_steps,
                            __global const float4 *bricks, int3 dims, float3 lo, float3 size,
                            float *t_io, float *d_io, int *hit_io, int *steps_io) {
    float t = *t_io, d = *d_io;
    int hit = 0, steps = 0;
    const float s = d < 0.0f ? -1.0f : 1.0f;
    const float3 inv = 1.0f / rd;
    const int3 dir = (int3)(rd.x < 0.0f ? -1 : 1, rd.y < 0.0f ? -1 : 1, rd.z < 0.0f ? -1 : 1);
    int3 c = clamp(convert_int3_rtn((eye + t * rd - lo) / size), (int3)(0, 0, 0), dims - 1);
    bool stale = false;  /* d is not the value at t (after crossing bricks) */
    while (steps < max_steps) {
        if (!stale && (fabs(d) < precision * fmax(t, 1e-3f) || isnan(d))) {
            hit = isnan(d) ? 0 : 1;  /* fixed's order: the hit test, then the box's end */
            break;
        }
        if (t > t_end) {
            break;
        }
        const bool inside = all(c >= (int3)(0, 0, 0)) && all(c < dims);
        /* past the grid's faces by rounding, still before t_end: plain steps, as fixed */
        const float4 b = inside ? bricks[(c.z * dims.y + c.y) * dims.x + c.x] : (float4)(-INFINITY, INFINITY, INFINITY, 0.0f);
        const float3 blo = lo + size * convert_float3(c), bhi = lo + size * convert_float3(c + 1);
        const float3 far = (select(blo, bhi, rd > 0.0f) - eye) * inv;  /* where each slab ends */
        const float t_exit = inside ? fmin(fmin(far.x, far.y), far.z) : INFINITY;
        const int axis = far.x <= far.y && far.x <= far.z ? 0 : (far.y <= far.z ? 1 : 2);
        const int3 next = c + (axis == 0 ? (int3)(dir.x, 0, 0) : (axis == 1 ? (int3)(0, dir.y, 0) : (int3)(0, 0, dir.z)));
        if ((s > 0.0f ? b.x : -b.y) * tr->inv_l > precision * fmax(t_exit, 1e-3f)) {
            tr->skipped += 1u;  /* no surface and no hit test that passes in this brick */
            t = fmax(t, t_exit);
            c = next;
            stale = true;
            continue;
        }
        if (stale) {
            d = sdf_u(tr, eye + t * rd);
            stale = false;
            continue;  /* the hit test at the new t */
        }
        steps += 1;
        /* L / Lmax: the brick's slope bound in u's units is Lmax / L */
        const float rel = b.z * tr->inv_l;
        const float factor = rel < 1.0f ? 1.0f / fmax(rel, 1e-6f) : 1.0f;
        const float plain = s * d;
        float t_next = t + plain * factor;
        if (t_next >= t_exit) {
            if (t + plain > t_exit) {
                t_next = t + plain;
                c = convert_int3_rtn((eye + t_next * rd - lo) / size);
            } else {
                t_next = fmax(t, t_exit);
                c = next;
            }
        }
        t = t_next;
        d = sdf_u(tr, eye + t * rd);
    }
    if (stale) {
        d = INFINITY;  /* crossed the last bricks without a hit: a miss */
    }
    if (hit == 0 && steps >= max_steps && fabs(d) < 10.0f * precision * fmax(t, 1e-3f) && t <= t_end) {
        hit = 1;  /* a grazing ray that ran out of steps right at the surface */
    }
    *t_io = t;
    *d_io = d;
    *hit_io = hit;
    *steps_io = steps;
}
#endif

/* The unit normal from the central differences n, turned towards the viewer. */
static float3 sdf_unit_normal(float3 n, float3 rd) {
    const float len = length(n);
    const float3 u = len > 0.0f && !isnan(len) ? n / len : (float3)(0.0f, 0.0f, 0.0f);
    return dot(u, rd) > 0.0f ? -u : u;  /* seen from inside */
}

static float3 sdf_normal(const scene_params *params, float3 p, float h, float3 rd) {
    const float3 dx = (float3)(h, 0.0f, 0.0f), dy = (float3)(0.0f, h, 0.0f), dz = (float3)(0.0f, 0.0f, h);
    const float3 n = (float3)(sdf_f(params, p + dx) - sdf_f(params, p - dx),
                              sdf_f(params, p + dy) - sdf_f(params, p - dy),
                              sdf_f(params, p + dz) - sdf_f(params, p - dz));
    return sdf_unit_normal(n, rd);
}

/* The part of the ray that is marched: its span inside the box, from --t-min to --t-max. */
static float2 sdf_march_span(float3 eye, float3 rd, const float16 opt) {
    float2 span = sdf_box_span(eye, rd, opt.s012, opt.s345);
    return (float2)(fmax(fmax(span.x, 0.0f), opt.s8), fmin(span.y, opt.s9));
}

/* The primary ray of pixel (x, y). */
static float3 sdf_ray_dir(const float16 cam, int x, int y, int width, int height) {
    const float sx = (2.0f * ((float)x + 0.5f) / (float)width - 1.0f) * cam.sc * cam.sd;
    const float sy = (1.0f - 2.0f * ((float)y + 0.5f) / (float)height) * cam.sc;
    return normalize(cam.s345 + sx * cam.s678 + sy * cam.s9ab);
}

/* The normal of the box's face nearest to p (a ray that enters the box inside the solid shows it). */
static float3 sdf_cut_normal(float3 p, float3 lo, float3 hi) {
    const float3 e = fmin(fabs(p - lo), fabs(hi - p));
    const float3 side = (float3)(p.x - lo.x < hi.x - p.x ? -1.0f : 1.0f, p.y - lo.y < hi.y - p.y ? -1.0f : 1.0f,
                                 p.z - lo.z < hi.z - p.z ? -1.0f : 1.0f);
    return e.x <= e.y && e.x <= e.z ? (float3)(side.x, 0.0f, 0.0f)
        : (e.y <= e.z ? (float3)(0.0f, side.y, 0.0f) : (float3)(0.0f, 0.0f, side.z));
}

/* Shading at the ray's end (n: the unit normal where it hit) and the pixel's outputs. */
static void sdf_finish(const scene_params *params, float inv_l, const float16 opt, const float16 shade, float3 eye,
                       float3 rd, float t, int hit, float3 n, uint4 cnt, int idx, __global float4 *color,
                       __global float4 *normal_depth, __global uint4 *counts) {
    float3 rgb = (float3)(0.0f, 0.0f, 0.0f);
    if (hit) {
        const float3 p = eye + t * rd;
        const float3 l = shade.s012;
        float lit = fmax(dot(n, l), 0.0f);
#if SDF_SHADOWS
        if (lit > 0.0f) {
            float res = 1.0f, ts = 4.0f * shade.s7 + opt.s7;
            const float2 sspan = sdf_box_span(p, l, opt.s012, opt.s345);
            for (int k = 0; k < 96 && ts < sspan.y; ++k) {
                const float h = sdf_f(params, p + n * 2.0f * shade.s7 + ts * l) * inv_l;
                if (h < 1e-4f) {
                    res = 0.0f;
                    break;
                }
                res = fmin(res, shade.s8 * h / ts);
                ts += fmax(h, 1e-3f);
            }
            lit *= clamp(res, 0.0f, 1.0f);
        }
#endif
        float occ = 1.0f;
#if SDF_AO
        {
            float sum = 0.0f, w = 1.0f;
            for (int k = 1; k <= 5; ++k) {
                const float h = shade.s9 * (float)k;
                const float dk = sdf_f(params, p + h * n) * inv_l;
                sum += w * (h - fmin(dk, h));
                w *= 0.6f;
            }
            occ = clamp(1.0f - 1.5f * sum / shade.s9, 0.0f, 1.0f);
        }
#endif
        rgb = shade.s456 * (shade.s3 * occ + (1.0f - shade.s3) * lit);
    }
    color[idx] = (float4)(rgb, (float)hit);
    normal_depth[idx] = (float4)(n, hit ? t : INFINITY);
    counts[idx] = cnt;
}

__kernel void sdf_trace(const scene_params params, const float16 cam, const float16 opt, const float16 shade,
                        __global const float4 *bricks, const int4 bdims, const float4 bsize,
                        const int width, const int height, const int row0, const int max_steps, const int every_n,
                        __global float4 *color, __global float4 *normal_depth, __global uint4 *counts) {
    const int x = (int)get_global_id(0), y = row0 + (int)get_global_id(1);
    if (x >= width || y >= height) {
        return;
    }
    const int idx = (y - row0) * width + x;
    const float3 eye = cam.s012;
    const float3 rd = sdf_ray_dir(cam, x, y, width, height);
    const float3 lo = opt.s012, hi = opt.s345;

    sdf_tracer tr = { &params, opt.s6, 0u, 0u, 0u };
    const float precision = opt.s7;
    const float2 span = sdf_march_span(eye, rd, opt);
    int hit = 0;          /* 0 miss, 1 surface, 2 cut face of the box */
    int steps = 0;
    float t = span.x;
    float3 n = (float3)(0.0f, 0.0f, 0.0f);
    if (span.x <= span.y) {
        float d = sdf_u(&tr, eye + t * rd);
        const float s = d < 0.0f ? -1.0f : 1.0f;
#if SDF_CUT
        /* entering the box inside the solid: the cut face of the sample */
        if (d < 0.0f && t > 0.0f) {
            hit = 2;
            n = sdf_cut_normal(eye + t * rd, lo, hi);
        }
#endif
#if SDF_STRATEGY == 7
        if (hit == 0) {
            sdf_march_local(&tr, eye, rd, span.y, precision, max_steps, bricks, bdims.xyz, lo, bsize.xyz,
                            &t, &d, &hit, &steps);
        }
#endif
#if SDF_STRATEGY == 1
        float relax = opt.sf;
#endif
#if SDF_STRATEGY != 0 && SDF_STRATEGY < 6
        bool settled = false;  /* after a crossing: plain steps only */
#endif
#if SDF_STRATEGY >= 2 && SDF_STRATEGY <= 5
        float last_scale = hit ? 1.0f : sdf_grid_scale(&tr, eye + t * rd, d, opt.sa, opt.sc);
#endif
        for (int i = 0; i < max_steps && hit == 0 && SDF_STRATEGY != 7; ++i) {
            if (fabs(d) < precision * fmax(t, 1e-3f) || isnan(d)) {
                hit = isnan(d) ? 0 : 1;
                break;
            }
            if (t > span.y) {
                break;
            }
            steps += 1;
#if SDF_STRATEGY == 0
            const float factor = 1.0f;
#elif SDF_STRATEGY == 1
            const float factor = relax;
#elif SDF_STRATEGY == 6 || SDF_STRATEGY == 7
            const float factor = SDF_STRATEGY == 6 ? opt.sf : 1.0f;  /* 7: sdf_march_local marched the ray */
#else
            bool check = true;
#if SDF_STRATEGY == 3
            check = (i % every_n) == 0;
#elif SDF_STRATEGY == 4 || SDF_STRATEGY == 5
            check = sdf_gate(eye + t * rd, opt.se, opt.sd);
#endif
            if (check) {
                last_scale = sdf_grid_scale(&tr, eye + t * rd, d, opt.sa, opt.sc);
            }
#if SDF_OVERLAP
            /* head-on towards a surface of slope g (= scale / gain), a step of F |u| keeps the
             * spheres overlapping only for F <= 2 / (1 + g): longer steps would be reverted */
            const float factor = fmin(1.0f / mix(opt.sb, 1.0f, last_scale), 2.0f / (1.0f + last_scale / opt.sc));
#else
            const float factor = 1.0f / mix(opt.sb, 1.0f, last_scale);
#endif
#endif
#if SDF_STRATEGY != 0 && SDF_STRATEGY < 6
            const float step_factor = settled ? 1.0f : factor;
#else
            const float step_factor = factor;
#endif
            float t_next = t + s * d * step_factor;
            float d_next = sdf_u(&tr, eye + t_next * rd);
#if SDF_STRATEGY >= 1 && SDF_STRATEGY <= 5 && SDF_OVERLAP
            /* the overlap check of over-relaxed sphere tracing (Keinert et al. 2014): |u| bounds
             * the distance to the surface at both ends, so when those two spheres overlap the
             * step skipped nothing; when they do not, it may have jumped a thin feature: take
             * the plain step instead (bisection then stays at factor 1) */
            if (step_factor > 1.0f && fabs(d) + fabs(d_next) < fabs(d) * step_factor && d_next * s >= 0.0f) {
#if SDF_STRATEGY == 1
                relax = 1.0f;
#endif
                t_next = t + s * d;
                d_next = sdf_u(&tr, eye + t_next * rd);
            }
#endif
#if SDF_STRATEGY != 0 && SDF_STRATEGY < 6
            if (d_next * s < 0.0f) {
                /* the step crossed the surface: bisect [t, t_next] on the sign, then finish with
                 * plain steps from the outer end, which converge on the surface as fixed does */
                float a = t, b = t_next, da = d;
                for (int k = 0; k < SDF_BISECT_STEPS; ++k) {
                    const float m = 0.5f * (a + b);
                    const float dm = sdf_u(&tr, eye + m * rd);
                    if (dm * s < 0.0f) {
                        b = m;
                    } else {
                        a = m;
                        da = dm;
                    }
                }
                t = a;
                d = da;
                settled = true;
                continue;
            }
#endif
            t = t_next;
            d = d_next;
        }
        if (SDF_STRATEGY != 7 && hit == 0 && steps >= max_steps && fabs(d) < 10.0f * precision * fmax(t, 1e-3f)
            && t <= span.y) {
            hit = 1;  /* a grazing ray that ran out of steps right at the surface */
        }
    }
    if (hit == 1) {
        n = sdf_normal(&params, eye + t * rd, shade.s7, rd);
    }
    sdf_finish(&params, tr.inv_l, opt, shade, eye, rd, t, hit, n, (uint4)(tr.evals, tr.grads, (uint)steps, tr.skipped),
               idx, color, normal_depth, counts);
}
