"""The C kernel of the decimator (decimate.py): greedy edge collapses under the error bound.

It is compiled into one library with the entry's field in double (the generated C, as
Sampler.points evaluates it), so that the collapse loop evaluates the field without leaving C.
decimate.py prepends ``dq_field`` (the field at points) and documents the algorithm; the
constants are spec/geometry.md's ("Decimation"). The geometric and field checks of a collapse
are in decimate_checks_c.py; this module has the types, the quadrics, the heap, the collapse and
the entry point ``sdf_decimate``.
"""

from .decimate_checks_c import CHECKS

_HEAD = r"""
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define DQ_COS_FLIP 0.2     /* a new face's unit normal . the old one's, at least */
#define DQ_QMIN 0.02        /* face quality 4 sqrt(3) A / (sum of squared edges): at least, or the old face's */
#define DQ_PROJ_STEPS 12    /* Newton steps onto the surface */
#define DQ_PROJ_TOL 1e-5    /* of h: the first-order distance of a placed vertex */
#define DQ_KINK_COS 0.9    /* dq_kinks, dq_corners: gradients that differ by more than 25.8 degrees */
#define DQ_FACING -0.1     /* dq_facing: a new face's normal . the unit gradient at its vertices, above */
#define DQ_EARLY 3.0        /* reject early when |F| / |grad F at the vertex| > DQ_EARLY * E at a sample */

typedef struct { double cost; int u, v; unsigned su, sv; } dq_entry;

typedef struct { void *p; long cap; } dq_buf;

typedef struct {
    long nv, nf;
    double *P; const double *P0;
    unsigned char *mask, *valive, *falive, *orig;
    int *F;
    double *Q;
    double *N, *S;  /* per vertex: the unit gradient of f and f / |grad f| (dq_kinks) */
    unsigned *stamp, *mark; unsigned mark_id;
    long *vf_start; int *vf_count; int *pool; long pool_len, pool_cap;
    int *pt_next, *f_head;
    dq_entry *heap; long heap_len, heap_cap;
    double E, Es, h, level, box[6], center[3], fd;
    int K;  /* the samples' barycentric grid has step 1 / K */
    const void *params;
    dq_buf sp, sv, pr, bv, df, gv, win, gather, assign, cn, fan;  /* scratch */
    long counts[12];
    double max_field, max_point;
    int oom;
} dq_ctx;

/* b's storage for n items of size item (grown by doubling); NULL and c->oom when out of memory */
static void *dq_need(dq_ctx *c, dq_buf *b, long n, size_t item) {
    if (n > b->cap) {
        long cap = b->cap > 0 ? b->cap : 256;
        while (cap < n) cap *= 2;
        void *q = realloc(b->p, (size_t)cap * item);
        if (!q) { c->oom = 1; return NULL; }
        b->p = q;
        b->cap = cap;
    }
    return b->p;
}

/* F = max(f - level, box) at n points */
static void dq_eval(dq_ctx *c, const double *pts, double *out, long n) {
    dq_field(pts, out, n, c->params);
    for (long i = 0; i < n; ++i) {
        const double *p = pts + 3 * i;
        double b = -INFINITY;
        for (int a = 0; a < 3; ++a) {
            double t0 = c->box[a] - p[a], t1 = p[a] - c->box[a + 3];
            if (t0 > b) b = t0;
            if (t1 > b) b = t1;
        }
        double f = out[i] - c->level;
        out[i] = (f > b || f != f) ? f : b;
    }
}

/* ---- quadrics: a00 a01 a02 a11 a12 a22 b0 b1 b2 c, in coordinates relative to the box centre ---- */
static double dq_qcost(const double *q, const double *y) {
    double ax = q[0] * y[0] + q[1] * y[1] + q[2] * y[2];
    double ay = q[1] * y[0] + q[3] * y[1] + q[4] * y[2];
    double az = q[2] * y[0] + q[4] * y[1] + q[5] * y[2];
    double e = y[0] * ax + y[1] * ay + y[2] * az + 2.0 * (q[6] * y[0] + q[7] * y[1] + q[8] * y[2]) + q[9];
    return e > 0.0 ? e : 0.0;
}

static void dq_fix(const dq_ctx *c, int m, double *y) {   /* coordinates on the box planes of mask m */
    for (int a = 0; a < 3; ++a) {
        if (m & (1 << (2 * a))) y[a] = c->box[a] - c->center[a];
        if (m & (2 << (2 * a))) y[a] = c->box[a + 3] - c->center[a];
    }
}

/* The new vertex of collapsing u, v (before projection), on the planes of m: the quadric's
   optimum over the free coordinates where it is well conditioned and near the edge, else the
   best of the midpoint and the endpoints. Returns the quadric cost; x gets absolute coordinates. */
static double dq_place(const dq_ctx *c, int u, int v, int m, double *x) {
    double q[10], A[3][3], b[3], yu[3], yv[3], ym[3], y[3];
    for (int i = 0; i < 10; ++i) q[i] = c->Q[10L * u + i] + c->Q[10L * v + i];
    A[0][0] = q[0]; A[0][1] = A[1][0] = q[1]; A[0][2] = A[2][0] = q[2];
    A[1][1] = q[3]; A[1][2] = A[2][1] = q[4]; A[2][2] = q[5];
    b[0] = q[6]; b[1] = q[7]; b[2] = q[8];
    double len2 = 0.0;
    for (int a = 0; a < 3; ++a) {
        yu[a] = c->P[3L * u + a] - c->center[a];
        yv[a] = c->P[3L * v + a] - c->center[a];
        ym[a] = 0.5 * (yu[a] + yv[a]);
        len2 += (yu[a] - yv[a]) * (yu[a] - yv[a]);
        y[a] = ym[a];
    }
    dq_fix(c, m, yu); dq_fix(c, m, yv); dq_fix(c, m, ym); dq_fix(c, m, y);
    int R[3], nr = 0;
    for (int a = 0; a < 3; ++a)
        if (!(m & (3 << (2 * a)))) R[nr++] = a;
    double tr = q[0] + q[3] + q[5];
    int ok = 0;
    if (nr > 0 && tr > 0.0) {
        double M[3][3], r[3];
        for (int i = 0; i < nr; ++i) {
            r[i] = -b[R[i]];
            for (int a = 0; a < 3; ++a)
                if (m & (3 << (2 * a))) r[i] -= A[R[i]][a] * y[a];
            for (int j = 0; j < nr; ++j) M[i][j] = A[R[i]][R[j]];
        }
        double s[3];
        if (nr == 1) {
            if (M[0][0] > 1e-12 * tr) { s[0] = r[0] / M[0][0]; ok = 1; }
        } else if (nr == 2) {
            double det = M[0][0] * M[1][1] - M[0][1] * M[1][0], t2 = M[0][0] + M[1][1];
            if (det > 1e-10 * t2 * t2) {
                s[0] = (r[0] * M[1][1] - M[0][1] * r[1]) / det;
                s[1] = (M[0][0] * r[1] - M[1][0] * r[0]) / det;
                ok = 1;
            }
        } else {
            double c00 = M[1][1] * M[2][2] - M[1][2] * M[2][1];
            double c01 = M[1][2] * M[2][0] - M[1][0] * M[2][2];
            double c02 = M[1][0] * M[2][1] - M[1][1] * M[2][0];
            double det = M[0][0] * c00 + M[0][1] * c01 + M[0][2] * c02;
            if (det > 1e-10 * tr * tr * tr) {
                double c11 = M[0][0] * M[2][2] - M[0][2] * M[2][0];
                double c12 = M[0][2] * M[1][0] - M[0][0] * M[1][2];
                double c22 = M[0][0] * M[1][1] - M[0][1] * M[1][0];
                s[0] = (c00 * r[0] + c01 * r[1] + c02 * r[2]) / det;
                s[1] = (c01 * r[0] + c11 * r[1] + c12 * r[2]) / det;
                s[2] = (c02 * r[0] + c12 * r[1] + c22 * r[2]) / det;
                ok = 1;
            }
        }
        if (ok) {
            double d2 = 0.0;
            for (int i = 0; i < nr; ++i) {
                y[R[i]] = s[i];
                d2 += (s[i] - ym[R[i]]) * (s[i] - ym[R[i]]);
            }
            if (!(d2 <= len2)) ok = 0;  /* far from the edge (or not finite): ill conditioned */
        }
    }
    double best = ok ? dq_qcost(q, y) : INFINITY;
    const double *cand[3] = {ym, yu, yv};
    double yb[3];
    memcpy(yb, y, sizeof yb);
    for (int k = 0; k < 3; ++k) {
        double e = dq_qcost(q, cand[k]);
        if (e < best) { best = e; memcpy(yb, cand[k], sizeof yb); }
    }
    for (int a = 0; a < 3; ++a) x[a] = yb[a] + c->center[a];
    return best;
}

static int dq_conflict(int m) { return (m & (m >> 1) & 0x15) != 0; }

/* ---- the heap of edges: (cost, u, v) ascending ---- */
static int dq_less(const dq_entry *a, const dq_entry *b) {
    if (a->cost != b->cost) return a->cost < b->cost;
    if (a->u != b->u) return a->u < b->u;
    return a->v < b->v;
}

static void dq_push(dq_ctx *c, int u, int v) {
    if (u > v) { int t = u; u = v; v = t; }
    int m = c->mask[u] | c->mask[v];
    if (dq_conflict(m)) return;
    double x[3];
    dq_entry e = {dq_place(c, u, v, m, x), u, v, c->stamp[u], c->stamp[v]};
    if (c->heap_len == c->heap_cap) {
        long cap = c->heap_cap > 0 ? 2 * c->heap_cap : 1024;
        dq_entry *q = realloc(c->heap, (size_t)cap * sizeof(dq_entry));
        if (!q) { c->oom = 1; return; }
        c->heap = q;
        c->heap_cap = cap;
    }
    long i = c->heap_len++;
    while (i > 0) {
        long p = (i - 1) / 2;
        if (!dq_less(&e, &c->heap[p])) break;
        c->heap[i] = c->heap[p];
        i = p;
    }
    c->heap[i] = e;
}

static dq_entry dq_pop(dq_ctx *c) {
    dq_entry top = c->heap[0], last = c->heap[--c->heap_len];
    long i = 0, n = c->heap_len;
    for (;;) {
        long l = 2 * i + 1, r = l + 1, s = i;
        const dq_entry *best = &last;
        if (l < n && dq_less(&c->heap[l], best)) { s = l; best = &c->heap[l]; }
        if (r < n && dq_less(&c->heap[r], best)) { s = r; }
        if (s == i) break;
        c->heap[i] = c->heap[s];
        i = s;
    }
    if (n > 0) c->heap[i] = last;
    return top;
}
"""

_LOOP = r"""static void dq_list_remove(dq_ctx *c, int v, int f) {
    int *L = c->pool + c->vf_start[v], n = c->vf_count[v], j = 0;
    for (int i = 0; i < n; ++i)
        if (L[i] != f) L[j++] = L[i];
    c->vf_count[v] = j;
}

/* room for n more entries at the pool's end: the live lists copied together first, then grown */
static int dq_pool_room(dq_ctx *c, long n) {
    if (c->pool_len + n <= c->pool_cap) return 1;
    long total = 0;
    for (long v = 0; v < c->nv; ++v) if (c->valive[v]) total += c->vf_count[v];
    long cap = c->pool_cap;
    while (cap < 2 * (total + n)) cap *= 2;
    int *np = malloc((size_t)cap * sizeof(int));
    if (!np) { c->oom = 1; return 0; }
    long k = 0;
    for (long v = 0; v < c->nv; ++v) {
        if (!c->valive[v]) continue;
        memcpy(np + k, c->pool + c->vf_start[v], (size_t)c->vf_count[v] * sizeof(int));
        c->vf_start[v] = k;
        k += c->vf_count[v];
    }
    free(c->pool);
    c->pool = np; c->pool_len = k; c->pool_cap = cap;
    return 1;
}

/* Collapse edge (u, v) into u when every check passes (spec/geometry.md, "Decimation"); 1 when done. */
static int dq_collapse(dq_ctx *c, int u, int v) {
    int *fu = c->pool + c->vf_start[u], *fv = c->pool + c->vf_start[v];
    int nu = c->vf_count[u], nvv = c->vf_count[v];
    int shared[2], ns = 0;
    for (int i = 0; i < nu; ++i)
        if (dq_has(c->F + 3L * fu[i], v)) { if (ns == 2) { ns = 3; break; } shared[ns++] = fu[i]; }
    if (ns != 2) { c->counts[4]++; return 0; }
    int opp[2];
    for (int s = 0; s < 2; ++s) {
        const int *t = c->F + 3L * shared[s];
        opp[s] = (t[0] != u && t[0] != v) ? t[0] : (t[1] != u && t[1] != v) ? t[1] : t[2];
    }
    /* the link condition: u and v have exactly the two opposite vertices as common neighbours */
    unsigned id = (c->mark_id += 2);
    for (int i = 0; i < nu; ++i) for (int k = 0; k < 3; ++k) c->mark[c->F[3L * fu[i] + k]] = id;
    int common = 0;
    for (int i = 0; i < nvv; ++i)
        for (int k = 0; k < 3; ++k) {
            int w = c->F[3L * fv[i] + k];
            if (w != u && w != v && c->mark[w] == id) { common++; c->mark[w] = id + 1; }
        }
    int nn = nu + nvv - 4;  /* the new vertex's faces */
    if (common != 2 || opp[0] == opp[1] || c->vf_count[opp[0]] <= 3 || c->vf_count[opp[1]] <= 3 || nn < 3) {
        c->counts[4]++;
        return 0;
    }
    int m = c->mask[u] | c->mask[v];
    if (dq_conflict(m)) { c->counts[4]++; return 0; }
    double x[3], gx;
    dq_place(c, u, v, m, x);
    double dx = dq_project(c, x, m, &gx);
    if (!(dx <= DQ_PROJ_TOL * c->h)) { c->counts[5]++; return 0; }
    int *nf = dq_need(c, &c->fan, 3L * nn, sizeof(int));  /* per new face: the face, w1, w2 */
    double *cn = dq_need(c, &c->cn, 3L * nn, sizeof(double));
    if (!nf || !cn) return 0;
    int k = 0;
    for (int side = 0; side < 2; ++side) {
        const int *L = side ? fv : fu;
        int n = side ? nvv : nu;
        for (int i = 0; i < n; ++i) {
            int f = L[i];
            if (f == shared[0] || f == shared[1]) continue;
            const int *t = c->F + 3L * f;
            int r = (t[0] == u || t[0] == v) ? 0 : (t[1] == u || t[1] == v) ? 1 : 2;
            int w1 = t[(r + 1) % 3], w2 = t[(r + 2) % 3];
            const double *p1 = c->P + 3L * w1, *p2 = c->P + 3L * w2, *po = c->P + 3L * t[r];
            double n0[3], n1[3];
            dq_cross(po, p1, p2, n0);
            dq_cross(x, p1, p2, n1);
            double l0 = sqrt(n0[0] * n0[0] + n0[1] * n0[1] + n0[2] * n0[2]);
            double l1 = sqrt(n1[0] * n1[0] + n1[1] * n1[1] + n1[2] * n1[2]);
            double q0 = dq_quality(po, p1, p2, n0), q1 = dq_quality(x, p1, p2, n1);
            if (!(l1 > 0.0) || !(n0[0] * n1[0] + n0[1] * n1[1] + n0[2] * n1[2] > DQ_COS_FLIP * l0 * l1) ||
                !(q1 >= (q0 < DQ_QMIN ? q0 : DQ_QMIN)) || !(q1 > 1e-9)) {
                c->counts[6]++;
                return 0;
            }
            nf[3 * k] = f; nf[3 * k + 1] = w1; nf[3 * k + 2] = w2;
            for (int a = 0; a < 3; ++a) cn[3 * k + a] = n1[a] / l1;
            k++;
        }
    }
    /* the input vertices the region stands for: each within E of one of the new faces */
    long ng = 0;
    for (int side = 0; side < 2; ++side) {
        const int *L = side ? fv : fu;
        int n = side ? nvv : nu;
        for (int i = 0; i < n; ++i) {
            if (side && (L[i] == shared[0] || L[i] == shared[1])) continue;  /* in fu too */
            for (int p = c->f_head[L[i]]; p >= 0; p = c->pt_next[p]) {
                int *g = dq_need(c, &c->gather, ng + 3, sizeof(int));
                if (!g) return 0;
                g[ng++] = p;
            }
        }
    }
    int *gather = dq_need(c, &c->gather, ng + 3, sizeof(int));
    int *assign = dq_need(c, &c->assign, ng + 3, sizeof(int));
    if (!gather || !assign) return 0;
    if (c->orig[u]) gather[ng++] = u;
    if (c->orig[v]) gather[ng++] = v;
    double worst_pt = 0.0, E2 = c->E * c->E;
    for (long g = 0; g < ng; ++g) {
        const double *p = c->P0 + 3L * gather[g];
        double best = INFINITY;
        int bi = 0;
        for (int j = 0; j < nn; ++j) {
            double d2 = dq_dist2(p, x, c->P + 3L * nf[3 * j + 1], c->P + 3L * nf[3 * j + 2]);
            if (d2 < best) { best = d2; bi = j; }
        }
        if (!(best <= E2)) { c->counts[7]++; return 0; }
        assign[g] = bi;
        if (best > worst_pt) worst_pt = best;
    }
    /* the field at the region's new samples: x, each spoke from x at 1/K ... (K - 1)/K, each new
       face's interior points of the barycentric grid of step 1/K, its opposite edge's where that
       is an edge of the input, the crease points of chamfers at the box's edges, then each new
       face's centroid; the grids of step 1/4 of the faces near the box */
    long nb = 0;  /* new faces with a vertex on a box plane */
    for (int j = 0; j < nn; ++j) nb += (m | c->mask[nf[3 * j + 1]] | c->mask[nf[3 * j + 2]]) != 0;
    int K = c->K;
    long n = 1 + (long)(K * K + 6) * nn + 15 * nb;  /* at most */
    double *sp = dq_need(c, &c->sp, 3 * n, sizeof(double));
    if (!sp || !dq_need(c, &c->sv, 7 * n, sizeof(double)) || !dq_need(c, &c->pr, 18 * n, sizeof(double)) ||
        !dq_need(c, &c->win, n, sizeof(int)) || !dq_need(c, &c->bv, n, sizeof(double)) ||
        !dq_need(c, &c->df, n, sizeof(double)) || !dq_need(c, &c->gv, 3 * n, sizeof(double)))
        return 0;
    memcpy(sp, x, 3 * sizeof(double));
    long s = 1;
    for (int j = 0; j < nn; ++j) {
        const double *p1 = c->P + 3L * nf[3 * j + 1];
        for (int t = 1; t < K; ++t, ++s)
            for (int a = 0; a < 3; ++a) sp[3 * s + a] = x[a] + (double)t / K * (p1[a] - x[a]);
    }
    for (int i = 1; i < K; ++i)
        for (int l = 1; i + l < K; ++l) {
            int r = K - i - l;
            if (3 * i == K && 3 * l == K) continue;  /* the centroid: below */
            for (int j = 0; j < nn; ++j, ++s) {
                const double *p1 = c->P + 3L * nf[3 * j + 1], *p2 = c->P + 3L * nf[3 * j + 2];
                for (int a = 0; a < 3; ++a) sp[3 * s + a] = ((double)r * x[a] + (double)i * p1[a] + (double)l * p2[a]) / K;
            }
        }
    for (int j = 0; j < nn; ++j) {  /* an edge of the input (both ends in place): never sampled yet */
        int w1 = nf[3 * j + 1], w2 = nf[3 * j + 2];
        if (!c->orig[w1] || !c->orig[w2]) continue;  /* else a spoke of an earlier collapse: sampled then */
        for (int t = 1; t < K; ++t, ++s)
            for (int a = 0; a < 3; ++a) sp[3 * s + a] = c->P[3L * w1 + a] + (double)t / K * (c->P[3L * w2 + a] - c->P[3L * w1 + a]);
    }
    for (int j = 0; j < nn; ++j) {
        int mf = m | c->mask[nf[3 * j + 1]] | c->mask[nf[3 * j + 2]];
        if (mf & (mf - 1))
            s += dq_creases(c, x, c->P + 3L * nf[3 * j + 1], c->P + 3L * nf[3 * j + 2], mf, sp + 3 * s);
    }
    long cfrom = s;
    for (int j = 0; j < nn; ++j, ++s) {
        const double *p1 = c->P + 3L * nf[3 * j + 1], *p2 = c->P + 3L * nf[3 * j + 2];
        for (int a = 0; a < 3; ++a) sp[3 * s + a] = (x[a] + p1[a] + p2[a]) / 3.0;
    }
    long g0 = s;
    if (!dq_grid_ready) dq_grid_init();
    for (int j = 0; j < nn; ++j) {
        if (!(m | c->mask[nf[3 * j + 1]] | c->mask[nf[3 * j + 2]])) continue;
        const double *p1 = c->P + 3L * nf[3 * j + 1], *p2 = c->P + 3L * nf[3 * j + 2];
        for (int k = 0; k < 15; ++k, ++s)
            for (int a = 0; a < 3; ++a) sp[3 * s + a] = dq_grid[k][0] * x[a] + dq_grid[k][1] * p1[a] + dq_grid[k][2] * p2[a];
    }
    n = s;
    double worst = 0.0;
    if (!dq_samples(c, n, g0, gx, cn, cfrom, nn, &worst) || !dq_facing(c, m, nf, nn, cn) || !dq_kinks(c, x, nf, nn, &worst) ||
        !dq_corners(c, x, nf, nn, &worst) ||
        !dq_crossings(c, g0, nb, &worst))
        return 0;
    double sx = ((const double *)c->sv.p)[0], *gx3 = c->gv.p, lx = sqrt(gx3[0] * gx3[0] + gx3[1] * gx3[1] + gx3[2] * gx3[2]);
    /* commit */
    for (int a = 0; a < 3; ++a) {
        c->P[3L * u + a] = x[a];
        c->N[3L * u + a] = lx > 0.0 ? gx3[a] / lx : 0.0;
    }
    c->S[u] = lx > 0.0 ? sx / lx : 0.0;
    for (int i = 0; i < 10; ++i) c->Q[10L * u + i] += c->Q[10L * v + i];
    c->mask[u] = (unsigned char)m;
    c->orig[u] = c->orig[v] = 0;
    c->valive[v] = 0;
    c->stamp[u]++; c->stamp[v]++;
    c->falive[shared[0]] = c->falive[shared[1]] = 0;
    for (int i = 0; i < nu; ++i) c->f_head[fu[i]] = -1;
    for (int i = 0; i < nvv; ++i) c->f_head[fv[i]] = -1;
    for (long g = 0; g < ng; ++g) {
        int f = nf[3 * assign[g]];
        c->pt_next[gather[g]] = c->f_head[f];
        c->f_head[f] = gather[g];
    }
    for (int i = 0; i < nvv; ++i) {
        int *t = c->F + 3L * fv[i];
        for (int a = 0; a < 3; ++a) if (t[a] == v) t[a] = u;
    }
    dq_list_remove(c, opp[0], shared[0]);
    dq_list_remove(c, opp[1], shared[1]);
    c->vf_count[v] = 0;
    if (!dq_pool_room(c, nn)) return 0;
    for (int j = 0; j < nn; ++j) c->pool[c->pool_len + j] = nf[3 * j];
    c->vf_start[u] = c->pool_len;
    c->vf_count[u] = nn;
    c->pool_len += nn;
    if (dx > worst) worst = dx;
    if (worst > c->max_field) c->max_field = worst;
    if (sqrt(worst_pt) > c->max_point) c->max_point = sqrt(worst_pt);
    for (int j = 0; j < nn; ++j) dq_push(c, u, nf[3 * j + 1]);
    return 1;
}

static void dq_free(dq_ctx *c) {
    free(c->Q); free(c->orig); free(c->stamp); free(c->mark); free(c->vf_start); free(c->vf_count);
    free(c->pool); free(c->pt_next); free(c->f_head); free(c->heap);
    free(c->sp.p); free(c->sv.p); free(c->pr.p); free(c->bv.p); free(c->df.p); free(c->gv.p); free(c->win.p); free(c->gather.p); free(c->assign.p); free(c->cn.p); free(c->fan.p);
}

/* Decimate the closed mesh (P, F) in place. cfg: E, the bound at the field's samples, h, level, box (6), passes. mask: the box
   planes each vertex lies on (bit 2a: the low plane of axis a, 2a + 1: the high one); N, S: each
   vertex's unit gradient of f and f / |grad f| (updated for the new vertices). Out:
   valive, falive; assign: for each input vertex, the face it is within E of (-1: still a
   vertex at its input position); counts (status 0 or 1 for out of memory, collapses, passes,
   candidates, and rejections by kind); stats: the largest first-order distance at an accepted
   sample, the largest distance of an input vertex to its face. */
void sdf_decimate(double *P, const double *P0, long nv, int *F, long nf, unsigned char *mask, double *N,
                  double *S, unsigned char *valive, unsigned char *falive, int *assign_out, const double *cfg,
                  const void *params, long *counts, double *stats);
void sdf_decimate(double *P, const double *P0, long nv, int *F, long nf, unsigned char *mask, double *N,
                  double *S, unsigned char *valive, unsigned char *falive, int *assign_out, const double *cfg,
                  const void *params, long *counts, double *stats) {
    dq_ctx ctx, *c = &ctx;
    memset(c, 0, sizeof ctx);
    c->nv = nv; c->nf = nf; c->P = P; c->P0 = P0; c->F = F; c->mask = mask; c->N = N; c->S = S;
    c->valive = valive; c->falive = falive; c->params = params;
    c->E = cfg[0]; c->Es = cfg[1]; c->h = cfg[2]; c->level = cfg[3];
    for (int i = 0; i < 6; ++i) c->box[i] = cfg[4 + i];
    for (int a = 0; a < 3; ++a) c->center[a] = 0.5 * (c->box[a] + c->box[a + 3]);
    c->fd = 1e-5 * c->h;
    long passes = (long)cfg[10];
    c->K = (int)cfg[11];
    c->Q = calloc((size_t)nv * 10, sizeof(double));
    c->orig = malloc((size_t)nv);
    c->stamp = calloc((size_t)nv, sizeof(unsigned));
    c->mark = calloc((size_t)nv, sizeof(unsigned));
    c->vf_start = malloc((size_t)nv * sizeof(long));
    c->vf_count = calloc((size_t)nv, sizeof(int));
    c->pool_cap = 6 * nf + 1024;
    c->pool = malloc((size_t)c->pool_cap * sizeof(int));
    c->pt_next = malloc((size_t)nv * sizeof(int));
    c->f_head = malloc((size_t)nf * sizeof(int));
    if (!c->Q || !c->orig || !c->stamp || !c->mark || !c->vf_start || !c->vf_count || !c->pool ||
        !c->pt_next || !c->f_head) {
        counts[0] = 1;
        dq_free(c);
        return;
    }
    memset(c->orig, 1, (size_t)nv);
    memset(valive, 1, (size_t)nv);
    memset(falive, 1, (size_t)nf);
    for (long i = 0; i < nv; ++i) c->pt_next[i] = -1;
    for (long f = 0; f < nf; ++f) c->f_head[f] = -1;
    /* each face's plane, weighted by its area, into its vertices' quadrics */
    for (long f = 0; f < nf; ++f) {
        const int *t = F + 3 * f;
        double n[3];
        dq_cross(P + 3L * t[0], P + 3L * t[1], P + 3L * t[2], n);
        double l = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
        if (!(l > 0.0)) continue;
        double w = 0.5 * l, d = 0.0;
        for (int a = 0; a < 3; ++a) { n[a] /= l; d -= n[a] * (P[3L * t[0] + a] - c->center[a]); }
        double q[10] = {n[0] * n[0], n[0] * n[1], n[0] * n[2], n[1] * n[1], n[1] * n[2], n[2] * n[2],
                        d * n[0], d * n[1], d * n[2], d * d};
        for (int k = 0; k < 3; ++k)
            for (int i = 0; i < 10; ++i) c->Q[10L * t[k] + i] += w * q[i];
    }
    for (long f = 0; f < 3 * nf; ++f) c->vf_count[F[f]]++;
    long acc = 0;
    for (long v = 0; v < nv; ++v) { c->vf_start[v] = acc; acc += c->vf_count[v]; c->vf_count[v] = 0; }
    for (long f = 0; f < nf; ++f)
        for (int k = 0; k < 3; ++k) { int v = F[3 * f + k]; c->pool[c->vf_start[v] + c->vf_count[v]++] = (int)f; }
    c->pool_len = acc;
    long done = 0, tried = 0, pass = 0;
    for (; pass < passes && !c->oom; ++pass) {
        c->heap_len = 0;
        for (long f = 0; f < nf; ++f) {
            if (!falive[f]) continue;
            for (int k = 0; k < 3; ++k) {
                int a = F[3 * f + k], b = F[3 * f + (k + 1) % 3];
                if (a < b) dq_push(c, a, b);
            }
        }
        long before = done;
        while (c->heap_len > 0 && !c->oom) {
            dq_entry e = dq_pop(c);
            if (!valive[e.u] || !valive[e.v] || e.su != c->stamp[e.u] || e.sv != c->stamp[e.v]) continue;
            tried++;
            done += dq_collapse(c, e.u, e.v);
        }
        if (done - before == 0) { pass++; break; }
    }
    for (long i = 0; i < nv; ++i) assign_out[i] = c->orig[i] && valive[i] ? -1 : -2;
    for (long f = 0; f < nf; ++f)
        if (falive[f])
            for (int p = c->f_head[f]; p >= 0; p = c->pt_next[p]) assign_out[p] = (int)f;
    counts[0] = c->oom;
    counts[1] = done; counts[2] = pass; counts[3] = tried;
    for (int i = 4; i < 12; ++i) counts[i] = c->counts[i];
    stats[0] = c->max_field;
    stats[1] = c->max_point;
    dq_free(c);
}
"""

SOURCE = _HEAD + CHECKS + _LOOP
