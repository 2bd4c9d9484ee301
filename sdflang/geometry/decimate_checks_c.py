"""The checks of one edge collapse, in C (decimate_c.py compiles them into the decimator): the
placement of the new vertex on the surface (Newton steps), triangle shape, the distance of a point
to a triangle, and the field's first-order distance at a new region's samples, at the kinks of
the structure's sharp edges and corners and at the creases of the box's cut (spec/geometry.md,
"Decimation").
"""

CHECKS = r"""
/* ---- geometry ---- */
static void dq_cross(const double *a, const double *b, const double *p, double *n) {  /* (b - a) x (p - a) */
    double e1[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]}, e2[3] = {p[0] - a[0], p[1] - a[1], p[2] - a[2]};
    n[0] = e1[1] * e2[2] - e1[2] * e2[1];
    n[1] = e1[2] * e2[0] - e1[0] * e2[2];
    n[2] = e1[0] * e2[1] - e1[1] * e2[0];
}

static double dq_quality(const double *a, const double *b, const double *p, const double *n) {
    double s = 0.0;
    for (int k = 0; k < 3; ++k)
        s += (b[k] - a[k]) * (b[k] - a[k]) + (p[k] - b[k]) * (p[k] - b[k]) + (a[k] - p[k]) * (a[k] - p[k]);
    double area2 = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    return s > 0.0 ? 2.0 * sqrt(3.0) * area2 / s : 0.0;
}

/* the squared distance from p to triangle (a, b, q) (Ericson, Real-Time Collision Detection 5.1.5) */
static double dq_dist2(const double *p, const double *a, const double *b, const double *q) {
    double ab[3], ac[3], ap[3], r[3];
    for (int k = 0; k < 3; ++k) { ab[k] = b[k] - a[k]; ac[k] = q[k] - a[k]; ap[k] = p[k] - a[k]; }
    double d1 = ab[0] * ap[0] + ab[1] * ap[1] + ab[2] * ap[2], d2 = ac[0] * ap[0] + ac[1] * ap[1] + ac[2] * ap[2];
    if (d1 <= 0 && d2 <= 0) { memcpy(r, a, sizeof r); goto done; }
    double bp[3];
    for (int k = 0; k < 3; ++k) bp[k] = p[k] - b[k];
    double d3 = ab[0] * bp[0] + ab[1] * bp[1] + ab[2] * bp[2], d4 = ac[0] * bp[0] + ac[1] * bp[1] + ac[2] * bp[2];
    if (d3 >= 0 && d4 <= d3) { memcpy(r, b, sizeof r); goto done; }
    double vc = d1 * d4 - d3 * d2;
    if (vc <= 0 && d1 >= 0 && d3 <= 0) {
        double t = d1 / (d1 - d3);
        for (int k = 0; k < 3; ++k) r[k] = a[k] + t * ab[k];
        goto done;
    }
    double cp[3];
    for (int k = 0; k < 3; ++k) cp[k] = p[k] - q[k];
    double d5 = ab[0] * cp[0] + ab[1] * cp[1] + ab[2] * cp[2], d6 = ac[0] * cp[0] + ac[1] * cp[1] + ac[2] * cp[2];
    if (d6 >= 0 && d5 <= d6) { memcpy(r, q, sizeof r); goto done; }
    double vb = d5 * d2 - d1 * d6;
    if (vb <= 0 && d2 >= 0 && d6 <= 0) {
        double t = d2 / (d2 - d6);
        for (int k = 0; k < 3; ++k) r[k] = a[k] + t * ac[k];
        goto done;
    }
    double va = d3 * d6 - d5 * d4;
    if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) {
        double t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        for (int k = 0; k < 3; ++k) r[k] = b[k] + t * (q[k] - b[k]);
        goto done;
    }
    {
        double den = 1.0 / (va + vb + vc), v = vb * den, w = vc * den;
        for (int k = 0; k < 3; ++k) r[k] = a[k] + ab[k] * v + ac[k] * w;
    }
done:
    return (p[0] - r[0]) * (p[0] - r[0]) + (p[1] - r[1]) * (p[1] - r[1]) + (p[2] - r[2]) * (p[2] - r[2]);
}

/* Newton steps onto F = 0 from x, moving only the coordinates that mask m leaves free (central
   differences); the first-order distance |F| / |grad F| at the final x, and |grad F| there. */
static double dq_project(dq_ctx *c, double *x, int m, double *gnorm) {
    double pts[21], val[7], dist = INFINITY;
    *gnorm = 0.0;
    for (int it = 0; it < DQ_PROJ_STEPS; ++it) {
        for (int k = 0; k < 7; ++k) memcpy(pts + 3 * k, x, 3 * sizeof(double));
        for (int a = 0; a < 3; ++a) { pts[3 * (1 + a) + a] += c->fd; pts[3 * (4 + a) + a] -= c->fd; }
        dq_eval(c, pts, val, 7);
        double g[3], gg = 0.0, gt[3], gtt = 0.0;
        for (int a = 0; a < 3; ++a) {
            g[a] = (val[1 + a] - val[4 + a]) / (2.0 * c->fd);
            gg += g[a] * g[a];
            gt[a] = (m & (3 << (2 * a))) ? 0.0 : g[a];
            gtt += gt[a] * gt[a];
        }
        *gnorm = sqrt(gg);
        dist = val[0] == 0.0 ? 0.0 : fabs(val[0]) / *gnorm;
        if (!(dist > DQ_PROJ_TOL * c->h) || it == DQ_PROJ_STEPS - 1 || !(gtt > 1e-24 * gg)) break;
        double s = val[0] / gtt, len = fabs(s) * sqrt(gtt);
        if (len > c->h) s *= c->h / len;
        for (int a = 0; a < 3; ++a) x[a] -= s * gt[a];
    }
    return dist;
}

static int dq_has(const int *f, int v) { return f[0] == v || f[1] == v || f[2] == v; }

/* The box's own term at p: max over axes of (lo - x, x - hi), a distance (slope 1); g its gradient. */
static double dq_box(const dq_ctx *c, const double *p, double *g) {
    double b = -INFINITY;
    int axis = 0;
    double sign = 1.0;
    for (int a = 0; a < 3; ++a) {
        double t0 = c->box[a] - p[a], t1 = p[a] - c->box[a + 3];
        if (t0 > b) { b = t0; axis = a; sign = -1.0; }
        if (t1 > b) { b = t1; axis = a; sign = 1.0; }
    }
    g[0] = g[1] = g[2] = 0.0;
    g[axis] = sign;
    return b;
}

/* The first-order distance to the surface of F = max(f, box) at a point: inside the solid and
   the box, the smaller of the structure's |f| / |grad f| (df) and the box's -box (the box's term
   is a distance); outside, the larger of the positive parts. */
static double dq_dist(double f, double b, double df) {
    if (f <= 0.0 && b <= 0.0) return df < -b ? df : -b;
    double d = f > 0.0 ? df : 0.0;
    return b > d ? b : d;
}

/* The first-order distances (dq_dist, df by forward differences: a step of 1e-5 h straddles a
   crease of f only within 1e-5 h of it) at the n points of c->sp: 1
   when every one is at most Es and, at the nc points from cfrom on (the centroids of new faces
   whose unit normals are cn), the gradient of the nearer term has a positive component along the
   face's normal. Point 0 and the points from force on get df wherever they are (for dq_kinks,
   dq_crossings); c->sv keeps f, c->bv the box's term, c->df df (infinite where not needed) and
   c->gv the gradient of f where df is known. */
static int dq_samples(dq_ctx *c, long n, long force, double gx, const double *cn, long cfrom, long nc,
                      double *worst) {
    double *sp = c->sp.p, *sv = c->sv.p, *pr = c->pr.p, *bv = c->bv.p, *df = c->df.p, *gv = c->gv.p;
    int *win = c->win.p;
    dq_field(sp, sv, n, c->params);
    double lim = DQ_EARLY * c->Es * gx, g[3];
    long nw = 0;
    for (long i = 0; i < n; ++i) {
        double f = sv[i] - c->level, b = dq_box(c, sp + 3 * i, g);
        if (!(fabs(f > b ? f : b) <= lim)) { c->counts[9]++; return 0; }  /* far: no need for gradients */
        sv[i] = f;
        bv[i] = b;
        df[i] = INFINITY;
        if (i == 0 || !(f <= b) || f > 0.0 || -b > c->Es || i >= force || (i >= cfrom && i < cfrom + nc))
            win[nw++] = (int)i;
    }
    for (long k = 0; k < nw; ++k)
        for (int j = 0; j < 3; ++j) {
            double *q = pr + 3 * (3 * k + j);
            memcpy(q, sp + 3L * win[k], 3 * sizeof(double));
            q[j] += c->fd;
        }
    double *pv = sv + n;
    dq_field(pr, pv, 3 * nw, c->params);
    double w = 0.0;
    for (long k = 0, i; k < nw; ++k) {
        i = win[k];
        for (int a = 0; a < 3; ++a) g[a] = ((pv[3 * k + a] - c->level) - sv[i]) / c->fd;
        df[i] = sv[i] == 0.0 ? 0.0 : fabs(sv[i]) / sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
        memcpy(gv + 3 * i, g, sizeof g);
        if (i >= cfrom && i < cfrom + nc) {
            double gb[3];
            dq_box(c, sp + 3 * i, gb);
            const double *nn = cn + 3 * (i - cfrom), *gn = (df[i] <= -bv[i] || sv[i] > 0.0) ? g : gb;
            if (!(nn[0] * gn[0] + nn[1] * gn[1] + nn[2] * gn[2] > 0.0)) { c->counts[10]++; return 0; }
        }
    }
    for (long i = 0; i < n; ++i) {
        double d = dq_dist(sv[i], bv[i], df[i]);
        if (!(d <= c->Es)) { c->counts[8]++; return 0; }
        if (d > w) w = d;
    }
    *worst = w;
    return 1;
}

/* The barycentric grid of step 1/4 (15 points) and its 30 segments. */
static double dq_grid[15][3];
static int dq_seg[30][2], dq_grid_ready;

static void dq_grid_init(void) {
    int at[5][5], k = 0, s = 0;
    for (int i = 0; i <= 4; ++i)
        for (int j = 0; j <= 4 - i; ++j) {
            at[i][j] = k;
            dq_grid[k][0] = (4 - i - j) / 4.0; dq_grid[k][1] = i / 4.0; dq_grid[k][2] = j / 4.0;
            k++;
        }
    for (int i = 0; i <= 4; ++i)
        for (int j = 0; j <= 4 - i; ++j) {
            if (i + j < 4) {
                dq_seg[s][0] = at[i][j]; dq_seg[s++][1] = at[i + 1][j];
                dq_seg[s][0] = at[i][j]; dq_seg[s++][1] = at[i][j + 1];
                dq_seg[s][0] = at[i + 1][j]; dq_seg[s++][1] = at[i][j + 1];
            }
        }
    dq_grid_ready = 1;
}

/* Where the structure has a sharp edge (f = max or min of smooth pieces: a box's edges), the
   distance along a segment has a kink between its samples, where it is largest. Along each spoke
   (the new vertex, the spoke's samples, the neighbour), between consecutive points where f is the
   nearer term and the gradients differ by more than acos(DQ_KINK_COS), the tangent lines of the
   signed distance f / |grad f| at both ends are crossed: exact for flat pieces, and beyond the
   curve (an overestimate) for a smooth one; their crossing's value must be at most Es. */
static int dq_kinks(dq_ctx *c, const double *x, const int *nf, int nn, double *worst) {
    const double *sp = c->sp.p, *sv = c->sv.p, *bv = c->bv.p, *df = c->df.p, *gv = c->gv.p;
    int K = c->K;
    for (int j = 0; j < nn; ++j) {
        int w = nf[3 * j + 1];
        for (int t = 0; t < K; ++t) {
            long ia = t == 0 ? 0 : 1 + (long)j * (K - 1) + (t - 1), ib = 1 + (long)j * (K - 1) + t;
            const double *pa = t == 0 ? x : sp + 3 * ia, *pb = t == K - 1 ? c->P + 3L * w : sp + 3 * ib;
            double na[3], nb[3], sa, sb;
            if (!(df[ia] < INFINITY) || !(sv[ia] > bv[ia])) continue;
            double ga = sqrt(gv[3 * ia] * gv[3 * ia] + gv[3 * ia + 1] * gv[3 * ia + 1] + gv[3 * ia + 2] * gv[3 * ia + 2]);
            if (!(ga > 0.0)) continue;
            for (int a = 0; a < 3; ++a) na[a] = gv[3 * ia + a] / ga;
            sa = sv[ia] / ga;
            if (t == K - 1) {
                if (c->mask[w] || (c->N[3L * w] == 0.0 && c->N[3L * w + 1] == 0.0 && c->N[3L * w + 2] == 0.0))
                    continue;  /* on a box plane the box is the nearer term there */
                for (int a = 0; a < 3; ++a) nb[a] = c->N[3L * w + a];
                sb = c->S[w];
            } else {
                if (!(df[ib] < INFINITY) || !(sv[ib] > bv[ib])) continue;
                double gb = sqrt(gv[3 * ib] * gv[3 * ib] + gv[3 * ib + 1] * gv[3 * ib + 1] + gv[3 * ib + 2] * gv[3 * ib + 2]);
                if (!(gb > 0.0)) continue;
                for (int a = 0; a < 3; ++a) nb[a] = gv[3 * ib + a] / gb;
                sb = sv[ib] / gb;
            }
            if (na[0] * nb[0] + na[1] * nb[1] + na[2] * nb[2] >= DQ_KINK_COS) continue;
            double A = 0.0, B = 0.0;
            for (int a = 0; a < 3; ++a) { A += na[a] * (pb[a] - pa[a]); B += nb[a] * (pb[a] - pa[a]); }
            if (A == B) continue;
            double u = (sb - B - sa) / (A - B);
            if (!(u > 0.0 && u < 1.0)) continue;
            double v = fabs(sa + u * A);
            if (!(v <= c->Es)) { c->counts[11]++; return 0; }
            if (v > *worst) *worst = v;
        }
    }
    return 1;
}

/* A new face must face the way the surface does at its vertices: its unit normal (cn) and the
   unit gradient of f at each vertex off the box's planes (x: m = 0) are less than acos(DQ_FACING)
   apart. A triangle whose vertices lie on opposite sides of a thin wall or fibre fails; one across
   a sharp edge (gradients up to 90 degrees from its normal) passes. */
static int dq_facing(dq_ctx *c, int m, const int *nf, int nn, const double *cn) {
    const double *gv = c->gv.p;
    for (int j = 0; j < nn; ++j) {
        const double *n = cn + 3 * j;
        for (int k = 1; k <= 2; ++k) {
            int w = nf[3 * j + k];
            const double *g = c->N + 3L * w;
            if (!c->mask[w] && !(n[0] * g[0] + n[1] * g[1] + n[2] * g[2] > DQ_FACING) &&
                (g[0] != 0.0 || g[1] != 0.0 || g[2] != 0.0)) { c->counts[10]++; return 0; }
        }
        double gl = sqrt(gv[0] * gv[0] + gv[1] * gv[1] + gv[2] * gv[2]);
        if (!m && ((const double *)c->df.p)[0] < INFINITY && !(n[0] * gv[0] + n[1] * gv[1] + n[2] * gv[2] > DQ_FACING * gl)) {
            c->counts[10]++;
            return 0;
        }
    }
    return 1;
}

/* At a corner of the structure (three smooth pieces meeting), a triangle across it is farthest
   inside the triangle, where the tangent planes of f / |grad f| at its three vertices meet: where
   the vertices' gradients differ pairwise by more than acos(DQ_KINK_COS), that point of the
   triangle (when inside it) must be within Es too. */
static int dq_corners(dq_ctx *c, const double *x, const int *nf, int nn, double *worst) {
    const double *sv = c->sv.p, *bv = c->bv.p, *df = c->df.p, *gv = c->gv.p;
    double gl = sqrt(gv[0] * gv[0] + gv[1] * gv[1] + gv[2] * gv[2]);
    if (!(df[0] < INFINITY) || !(sv[0] > bv[0]) || !(gl > 0.0)) return 1;
    for (int j = 0; j < nn; ++j) {
        if (c->mask[nf[3 * j + 1]] | c->mask[nf[3 * j + 2]]) continue;  /* near the box: dq_crossings */
        const double *v[3] = {x, c->P + 3L * nf[3 * j + 1], c->P + 3L * nf[3 * j + 2]};
        const double *n[3] = {NULL, c->N + 3L * nf[3 * j + 1], c->N + 3L * nf[3 * j + 2]};
        double n0[3] = {gv[0] / gl, gv[1] / gl, gv[2] / gl}, sg[3] = {sv[0] / gl, c->S[nf[3 * j + 1]], c->S[nf[3 * j + 2]]};
        n[0] = n0;
        double d01 = 0, d02 = 0, d12 = 0;
        for (int a = 0; a < 3; ++a) { d01 += n[0][a] * n[1][a]; d02 += n[0][a] * n[2][a]; d12 += n[1][a] * n[2][a]; }
        if (!(d01 < DQ_KINK_COS && d02 < DQ_KINK_COS && d12 < DQ_KINK_COS)) continue;
        /* L_k(p) = sg_k + n_k . (p - v_k) at p = v0 + al e1 + be e2: L0 = L1, L0 = L2 */
        double e1[3], e2[3], r1 = 0, r2 = 0, a11 = 0, a12 = 0, a21 = 0, a22 = 0;
        for (int a = 0; a < 3; ++a) { e1[a] = v[1][a] - v[0][a]; e2[a] = v[2][a] - v[0][a]; }
        for (int a = 0; a < 3; ++a) {
            double m1 = n[0][a] - n[1][a], m2 = n[0][a] - n[2][a];
            a11 += m1 * e1[a]; a12 += m1 * e2[a]; a21 += m2 * e1[a]; a22 += m2 * e2[a];
            r1 += n[1][a] * (v[0][a] - v[1][a]); r2 += n[2][a] * (v[0][a] - v[2][a]);
        }
        r1 += sg[1] - sg[0]; r2 += sg[2] - sg[0];
        double det = a11 * a22 - a12 * a21;
        if (!(fabs(det) > 0.0)) continue;
        double al = (r1 * a22 - a12 * r2) / det, be = (a11 * r2 - a21 * r1) / det;
        if (!(al >= 0.0 && be >= 0.0 && al + be <= 1.0)) continue;
        double val = sg[0];
        for (int a = 0; a < 3; ++a) val += n[0][a] * (al * e1[a] + be * e2[a]);
        val = fabs(val);
        if (!(val <= c->Es)) { c->counts[11]++; return 0; }
        if (val > *worst) *worst = val;
    }
    return 1;
}

/* Near the box (a new face with a vertex on one of its planes) the distance inside the solid is
   the smaller of the structure's and the box's, largest on the crease where they are equal, which
   may pass between the samples: along each segment of the face's grid whose ends are inside, where
   |f| / |grad f| - |box| changes sign, the two are interpolated linearly to their crossing, and its
   value must be at most Es too. The nb faces' grids of 15 points start at point g0. */
static int dq_crossings(dq_ctx *c, long g0, long nb, double *worst) {
    const double *sv = c->sv.p, *bv = c->bv.p, *df = c->df.p;
    for (long f = 0; f < nb; ++f)
        for (int s = 0; s < 30; ++s) {
            long p = g0 + 15 * f + dq_seg[s][0], q = g0 + 15 * f + dq_seg[s][1];
            if (!(sv[p] <= 0.0 && bv[p] <= 0.0 && sv[q] <= 0.0 && bv[q] <= 0.0)) continue;
            double ep = df[p] + bv[p], eq = df[q] + bv[q];  /* d_f - d_box */
            if (!((ep < 0.0 && eq > 0.0) || (ep > 0.0 && eq < 0.0))) continue;
            double t = ep / (ep - eq), v = -(bv[p] + t * (bv[q] - bv[p]));
            if (!(v <= c->Es)) { c->counts[11]++; return 0; }
            if (v > *worst) *worst = v;
        }
    return 1;
}

/* Where a triangle's vertices lie on the planes of two axes (a chamfer at the box's edge), the
   box's distance over it is the smaller of two linear functions, largest on the line where they
   are equal: the points where that line crosses the triangle's edges (at most 2 per pair of
   axes) go to out; their number. */
static int dq_creases(const dq_ctx *c, const double *v0, const double *v1, const double *v2, int m, double *out) {
    const double *v[3] = {v0, v1, v2};
    int axes[3], na = 0, n = 0;
    for (int a = 0; a < 3; ++a) {
        int bits = (m >> (2 * a)) & 3;
        if (bits == 1 || bits == 2) axes[na++] = a;
    }
    for (int i = 0; i < na; ++i)
        for (int j = i + 1; j < na; ++j) {
            int a = axes[i], b = axes[j];
            double g[3];
            for (int k = 0; k < 3; ++k) {
                double da = (m >> (2 * a)) & 1 ? v[k][a] - c->box[a] : c->box[a + 3] - v[k][a];
                double db = (m >> (2 * b)) & 1 ? v[k][b] - c->box[b] : c->box[b + 3] - v[k][b];
                g[k] = da - db;
            }
            for (int k = 0; k < 3; ++k) {
                int l = (k + 1) % 3;
                if ((g[k] < 0.0 && g[l] > 0.0) || (g[k] > 0.0 && g[l] < 0.0)) {
                    double t = g[k] / (g[k] - g[l]);
                    for (int e = 0; e < 3; ++e) out[3 * n + e] = v[k][e] + t * (v[l][e] - v[k][e]);
                    n++;
                }
            }
        }
    return n;
}

"""
