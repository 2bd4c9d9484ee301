/* sdflang's packet tracer for CPU devices (spec/render.md, "Packets"): appended after tracer.cl,
 * whose ray set-up, normals and shading it shares, and built with -D SDF_PACKET=1 (the host does
 * so for fixed, reference and local on CPU devices) and -D SDF_CHUNK=n (pixels per work-item). It needs
 * the entry's scene_evalv (spec/abi.md, "P_evalv"). */

#if SDF_PACKET
#ifndef SDF_CHUNK
#define SDF_CHUNK 256
#endif
#define SDF_IDLE 0
#define SDF_FRESH 1
#define SDF_MARCH 2
#define SDF_DONE 3    /* ended, its pixel not yet recorded */

/* select(a, b, m) for masks m of -1 and 0 as bit operations, which PoCL inlines (its 16-lane
 * select is a call). */
static sdfv_float sdf_pick(sdfv_float a, sdfv_float b, sdfv_int m) {
    return as_float16((as_int16(a) & ~m) | (as_int16(b) & m));
}
static sdfv_int sdf_picki(sdfv_int a, sdfv_int b, sdfv_int m) { return (a & ~m) | (b & m); }
/* fabs(x), and fmax(t, 1e-3f) for t that is not NaN (a marching ray's t never is) */
static sdfv_float sdf_abs(sdfv_float x) { return as_float16(as_int16(x) & (sdfv_int)(0x7fffffff)); }
static sdfv_float sdf_tmin(sdfv_float t) { return sdf_pick(t, (sdfv_float)(1e-3f), t < 1e-3f); }

#if SDF_STRATEGY == 7
/* The brick of lane l where it walks and lies in the map, else the unbounded brick (as
 * sdf_march_local's). */
static void sdf_gather(__global const float4 *bricks, sdfv_int idx, sdfv_int want, sdfv_float *fmin_,
                       sdfv_float *fmax_, sdfv_float *lmax) {
    int li[16], lw[16];
    float a[16], b[16], c[16];
    vstore16(idx, 0, li), vstore16(want, 0, lw);
    for (int l = 0; l < 16; ++l) {
        const float4 q = lw[l] ? bricks[li[l]] : (float4)(-INFINITY, INFINITY, INFINITY, 0.0f);
        a[l] = q.x, b[l] = q.y, c[l] = q.z;
    }
    *fmin_ = vload16(0, a), *fmax_ = vload16(0, b), *lmax = vload16(0, c);
}
#endif

/* The packet tracer of CPU devices (spec/render.md, "Packets"): sdf_trace's fixed, reference and
 * local strategies for a chunk of SDF_CHUNK consecutive pixels of a row per work-item (global
 * size ceil(width / SDF_CHUNK), rows), marched 16 rays at a time in 16-lane values through
 * scene_evalv, so that a CPU runs the rays in its vector units where a per-ray loop stays
 * scalar. A lane whose ray ends takes the chunk's next ray, so the lanes stay busy until the
 * chunk runs out. Every lane does what sdf_trace does for its pixel, in the same operations and
 * order, so the images, depths and counts are sdf_trace's bit for bit. The normals are central
 * differences 16 hit pixels at a time; the rays' set-up and the shading run pixel by pixel. */
__kernel void sdf_trace_packet(const scene_params params, const float16 cam, const float16 opt, const float16 shade,
                               __global const float4 *bricks, const int4 bdims, const float4 bsize,
                               const int width, const int height, const int row0, const int max_steps, const int every_n,
                               __global float4 *color, __global float4 *normal_depth, __global uint4 *counts) {
    (void)bricks, (void)bdims, (void)bsize, (void)every_n;
    const int x0 = SDF_CHUNK * (int)get_global_id(0), y = row0 + (int)get_global_id(1);
    if (x0 >= width || y >= height) {
        return;
    }
    const int count = min(SDF_CHUNK, width - x0);
    const float3 eye = cam.s012;
    const float inv_l = opt.s6, precision = opt.s7;
#if SDF_STRATEGY == 6
    const float factor = opt.sf;
#else
    const float factor = 1.0f;
#endif
    /* per pixel: the ray, its span, and the march's end (t, hit, steps, evaluations, bricks skipped) */
    float pt[SDF_CHUNK], pend[SDF_CHUNK], prx[SDF_CHUNK], pry[SDF_CHUNK], prz[SDF_CHUNK];
    int ph[SDF_CHUNK], ps[SDF_CHUNK], pe[SDF_CHUNK], pk[SDF_CHUNK], queue[SDF_CHUNK];
    int rays = 0;  /* the pixels whose ray meets the box, in order */
    for (int k = 0; k < count; ++k) {
        const float3 rd = sdf_ray_dir(cam, x0 + k, y, width, height);
        const float2 span = sdf_march_span(eye, rd, opt);
        prx[k] = rd.x, pry[k] = rd.y, prz[k] = rd.z, pt[k] = span.x, pend[k] = span.y;
        ph[k] = 0, ps[k] = 0, pe[k] = 0, pk[k] = 0;
        if (span.x <= span.y) {
            queue[rays++] = k;
        }
    }
    const sdfv_int lane = (sdfv_int)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    const sdfv_float ex = (sdfv_float)(eye.x), ey = (sdfv_float)(eye.y), ez = (sdfv_float)(eye.z);
    sdfv_float t = (sdfv_float)(0.0f), d = (sdfv_float)(0.0f), s = (sdfv_float)(1.0f), t_end = (sdfv_float)(0.0f);
    sdfv_float dx = (sdfv_float)(0.0f), dy = (sdfv_float)(0.0f), dz = (sdfv_float)(0.0f);
    sdfv_int state = (sdfv_int)(SDF_IDLE), steps = (sdfv_int)(0), hit = (sdfv_int)(0), evals = (sdfv_int)(0);
#if SDF_STRATEGY == 7
    /* local: the brick each lane is in, whether d is stale (bricks crossed since), the bricks
     * skipped, 1 / rd */
    const sdfv_float lox = (sdfv_float)(opt.s0), loy = (sdfv_float)(opt.s1), loz = (sdfv_float)(opt.s2);
    const sdfv_float szx = (sdfv_float)(bsize.x), szy = (sdfv_float)(bsize.y), szz = (sdfv_float)(bsize.z);
    sdfv_int cx = (sdfv_int)(0), cy = (sdfv_int)(0), cz = (sdfv_int)(0), stale = (sdfv_int)(0), skipped = (sdfv_int)(0);
    sdfv_float ix = (sdfv_float)(0.0f), iy = (sdfv_float)(0.0f), iz = (sdfv_float)(0.0f);
#endif
    int lpix[16], next = 0;
    for (int l = 0; l < 16; ++l) {
        lpix[l] = -1;  /* an empty lane, "ended" so that the first refill fills it */
    }
    state = (sdfv_int)(SDF_DONE);
    bool refill = true;
    while (any(state != SDF_IDLE)) {
        if (refill) {  /* record the ended rays, give their lanes the next rays */
            float lt[16];
            int lstate[16], lsteps[16], lhit[16], levals[16];
            vstore16(t, 0, lt), vstore16(state, 0, lstate), vstore16(steps, 0, lsteps), vstore16(hit, 0, lhit);
            vstore16(evals, 0, levals);
#if SDF_STRATEGY == 7
            int lskip[16];
            vstore16(skipped, 0, lskip);
#endif
            for (int l = 0; l < 16; ++l) {
                if (lstate[l] == SDF_DONE) {
                    const int k0 = lpix[l];
                    if (lpix[l] >= 0) {
                        pt[k0] = lt[l], ph[k0] = lhit[l], ps[k0] = lsteps[l], pe[k0] = levals[l];
#if SDF_STRATEGY == 7
                        pk[k0] = lskip[l];
#endif
                    }
                    const sdfv_int m = lane == l;
                    if (next < rays) {
                        const int k = queue[next++];
                        lpix[l] = k;
                        t = sdf_pick(t, (sdfv_float)(pt[k]), m), t_end = sdf_pick(t_end, (sdfv_float)(pend[k]), m);
                        dx = sdf_pick(dx, (sdfv_float)(prx[k]), m), dy = sdf_pick(dy, (sdfv_float)(pry[k]), m);
                        dz = sdf_pick(dz, (sdfv_float)(prz[k]), m);
                        state = sdf_picki(state, (sdfv_int)(SDF_FRESH), m);
                        steps = sdf_picki(steps, (sdfv_int)(0), m), hit = sdf_picki(hit, (sdfv_int)(0), m);
                        evals = sdf_picki(evals, (sdfv_int)(0), m);
#if SDF_STRATEGY == 7
                        skipped = sdf_picki(skipped, (sdfv_int)(0), m);
                        ix = sdf_pick(ix, (sdfv_float)(1.0f / prx[k]), m), iy = sdf_pick(iy, (sdfv_float)(1.0f / pry[k]), m);
                        iz = sdf_pick(iz, (sdfv_float)(1.0f / prz[k]), m);
#endif
                    } else {
                        lpix[l] = -1;
                        state = sdf_picki(state, (sdfv_int)(SDF_IDLE), m);
                    }
                }
            }
            if (!any(state != SDF_IDLE)) {
                break;
            }
        }
        /* lanes ended but not recorded keep their values */
        const sdfv_float dn = scene_evalv(ex + t * dx, ey + t * dy, ez + t * dz, &params) * inv_l;
        const sdfv_int fresh = state == SDF_FRESH, live = fresh | (state == SDF_MARCH);
        d = sdf_pick(d, dn, live);
        evals -= live;  /* masks are -1 */
        s = sdf_pick(s, sdf_pick((sdfv_float)(1.0f), (sdfv_float)(-1.0f), dn < 0.0f), fresh);
#if SDF_CUT
        const sdfv_int cut = fresh & (dn < 0.0f) & (t > 0.0f);  /* the cut face of the sample */
        hit = sdf_picki(hit, (sdfv_int)(2), cut);
#else
        const sdfv_int cut = (sdfv_int)(0);
#endif
        const sdfv_int march = live & ~cut;
#if SDF_STRATEGY == 7
        {   /* sdf_march_local's loop until each lane ends or needs an evaluation */
            const sdfv_int start = fresh & ~cut;
            cx = sdf_picki(cx, clamp(convert_int16_rtn((ex + t * dx - lox) / szx), (sdfv_int)(0), (sdfv_int)(bdims.x - 1)), start);
            cy = sdf_picki(cy, clamp(convert_int16_rtn((ey + t * dy - loy) / szy), (sdfv_int)(0), (sdfv_int)(bdims.y - 1)), start);
            cz = sdf_picki(cz, clamp(convert_int16_rtn((ez + t * dz - loz) / szz), (sdfv_int)(0), (sdfv_int)(bdims.z - 1)), start);
            stale &= ~march;  /* every marching lane has d at its t now */
            sdfv_int walk = march, ended = cut;
            while (any(walk)) {
                const sdfv_int limit = walk & (steps >= max_steps);
                const sdfv_int nan = d != d;
                const sdfv_int found = walk & ~limit & ~stale & ((sdf_abs(d) < precision * sdf_tmin(t)) | nan);
                hit = sdf_picki(hit, (sdfv_int)(1) & ~nan, found);
                const sdfv_int stop = limit | found | (walk & ~limit & ~found & (t > t_end));
                /* a grazing ray that ran out of steps right at the surface (d is INFINITY where stale) */
                hit = sdf_picki(hit, (sdfv_int)(1), limit & ~stale & (hit == 0) & (sdf_abs(d) < 10.0f * precision * sdf_tmin(t))
                                                     & (t <= t_end));
                ended |= stop;
                walk &= ~stop;
                if (!any(walk)) {
                    break;
                }
                const sdfv_int in = (cx >= 0) & (cy >= 0) & (cz >= 0) & (cx < bdims.x) & (cy < bdims.y) & (cz < bdims.z);
                sdfv_float bmin, bmax, bl;
                sdf_gather(bricks, (cz * bdims.y + cy) * bdims.x + cx, walk & in, &bmin, &bmax, &bl);
                const sdfv_float blox = lox + szx * convert_float16(cx), bhix = lox + szx * convert_float16(cx + 1);
                const sdfv_float bloy = loy + szy * convert_float16(cy), bhiy = loy + szy * convert_float16(cy + 1);
                const sdfv_float bloz = loz + szz * convert_float16(cz), bhiz = loz + szz * convert_float16(cz + 1);
                const sdfv_float fx = (sdf_pick(blox, bhix, dx > 0.0f) - ex) * ix;
                const sdfv_float fy = (sdf_pick(bloy, bhiy, dy > 0.0f) - ey) * iy;
                const sdfv_float fz = (sdf_pick(bloz, bhiz, dz > 0.0f) - ez) * iz;
                const sdfv_float t_exit = sdf_pick((sdfv_float)(INFINITY), fmin(fmin(fx, fy), fz), in);
                const sdfv_int ax = (fx <= fy) & (fx <= fz), ay = ~ax & (fy <= fz), az = ~ax & ~ay;
                const sdfv_int nx = cx + (ax & sdf_picki((sdfv_int)(1), (sdfv_int)(-1), dx < 0.0f));
                const sdfv_int ny = cy + (ay & sdf_picki((sdfv_int)(1), (sdfv_int)(-1), dy < 0.0f));
                const sdfv_int nz = cz + (az & sdf_picki((sdfv_int)(1), (sdfv_int)(-1), dz < 0.0f));
                const sdfv_int skip = walk & (sdf_pick(-bmax, bmin, s > 0.0f) * inv_l > precision * fmax(t_exit, 1e-3f));
                skipped -= skip;
                t = sdf_pick(t, fmax(t, t_exit), skip);
                cx = sdf_picki(cx, nx, skip), cy = sdf_picki(cy, ny, skip), cz = sdf_picki(cz, nz, skip);
                stale |= skip;
                const sdfv_int step = walk & ~skip & ~stale;  /* the rest: a step, or the value after crossing bricks */
                steps -= step;
                const sdfv_float rel = bl * inv_l;
                const sdfv_float stretch = sdf_pick((sdfv_float)(1.0f), 1.0f / fmax(rel, 1e-6f), rel < 1.0f);
                const sdfv_float plain = s * d;
                const sdfv_float t_next = t + plain * stretch, t_plain = t + plain;
                const sdfv_int beyond = t_next >= t_exit, far = beyond & (t_plain > t_exit), at = beyond & ~far;
                const sdfv_float tn = sdf_pick(sdf_pick(t_next, t_plain, far), fmax(t, t_exit), at);
                cx = sdf_picki(cx, sdf_picki(convert_int16_rtn((ex + tn * dx - lox) / szx), nx, at), step & beyond);
                cy = sdf_picki(cy, sdf_picki(convert_int16_rtn((ey + tn * dy - loy) / szy), ny, at), step & beyond);
                cz = sdf_picki(cz, sdf_picki(convert_int16_rtn((ez + tn * dz - loz) / szz), nz, at), step & beyond);
                t = sdf_pick(t, tn, step);
                walk = skip;
            }
            state = sdf_picki(state, (sdfv_int)(SDF_MARCH), march & ~ended);
            state = sdf_picki(state, (sdfv_int)(SDF_DONE), ended);
            refill = !any(state == SDF_MARCH) || (next < rays && any(ended));
        }
#else
        /* sdf_trace's loop, one turn: the step limit, the hit test, the box's end, a step */
        const sdfv_int limit = march & (steps >= max_steps);
        const sdfv_float ad = sdf_abs(d), tm = sdf_tmin(t);
        hit = sdf_picki(hit, (sdfv_int)(1), limit & (ad < 10.0f * precision * tm) & (t <= t_end));
        const sdfv_int nan = d != d;
        const sdfv_int found = march & ~limit & ((ad < precision * tm) | nan);
        hit = sdf_picki(hit, (sdfv_int)(1) & ~nan, found);
        const sdfv_int done = cut | limit | found | (march & (t > t_end));
        const sdfv_int step = march & ~done;
        state = sdf_picki(sdf_picki(state, (sdfv_int)(SDF_MARCH), step), (sdfv_int)(SDF_DONE), done);
        steps -= step;
        t = sdf_pick(t, t + s * d * factor, step);
        refill = !any(step) || (next < rays && any(done));  /* (waiting for 4 or 8 ended lanes was no faster) */
#endif
    }
    /* the normals: central differences at the hit pixels, 16 at a time */
    float pnx[SDF_CHUNK], pny[SDF_CHUNK], pnz[SDF_CHUNK];
    int hits = 0, order[SDF_CHUNK];
    for (int k = 0; k < count; ++k) {
        if (ph[k] == 1) {
            order[hits++] = k;
        }
    }
    const float h = shade.s7;
    for (int g = 0; g < hits; g += 16) {
        float lt[16], lx[16], ly[16], lz[16];
        for (int l = 0; l < 16; ++l) {
            const int k = order[min(g + l, hits - 1)];
            lt[l] = pt[k], lx[l] = prx[k], ly[l] = pry[k], lz[l] = prz[k];
        }
        t = vload16(0, lt), dx = vload16(0, lx), dy = vload16(0, ly), dz = vload16(0, lz);
        const sdfv_float px = ex + t * dx, py = ey + t * dy, pz = ez + t * dz;
        float gx[16], gy[16], gz[16];
        vstore16(scene_evalv(px + h, py + 0.0f, pz + 0.0f, &params) - scene_evalv(px - h, py - 0.0f, pz - 0.0f, &params), 0, gx);
        vstore16(scene_evalv(px + 0.0f, py + h, pz + 0.0f, &params) - scene_evalv(px - 0.0f, py - h, pz - 0.0f, &params), 0, gy);
        vstore16(scene_evalv(px + 0.0f, py + 0.0f, pz + h, &params) - scene_evalv(px - 0.0f, py - 0.0f, pz - h, &params), 0, gz);
        for (int l = 0; l < 16 && g + l < hits; ++l) {
            pnx[order[g + l]] = gx[l], pny[order[g + l]] = gy[l], pnz[order[g + l]] = gz[l];
        }
    }
    for (int k = 0; k < count; ++k) {
        const float3 rd = (float3)(prx[k], pry[k], prz[k]);
        float3 n = (float3)(0.0f, 0.0f, 0.0f);
        if (ph[k] == 1) {
            n = sdf_unit_normal((float3)(pnx[k], pny[k], pnz[k]), rd);
        } else if (ph[k] == 2) {
            n = sdf_cut_normal(eye + pt[k] * rd, opt.s012, opt.s345);
        }
        sdf_finish(&params, inv_l, opt, shade, eye, rd, pt[k], ph[k], n, (uint4)((uint)pe[k], 0u, (uint)ps[k], (uint)pk[k]),
                   (y - row0) * width + x0 + k, color, normal_depth, counts);
    }
}
#endif
