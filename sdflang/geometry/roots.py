"""The root of the field along each crossing lattice edge, in C (mesh.project's loop, per vertex).

mesh.project finds, for every vertex, the root of ``max(f, box) - level`` on its lattice edge:
secant steps on the last two points, regula falsi with the Illinois rule where a secant step
would leave the bracket. This is the same iteration written per vertex in C beside the entry's
double-precision code (Sampler.point_source), so that a vertex costs its few evaluations and
nothing else; mesh.project runs the numpy form where there is no compiled point code (the numpy
backend). Both stop at ``|F| <= rel |F(hi) - F(lo)|`` (a distance of about ``rel h`` along the
edge, whatever the field's slope) or a bracket narrower than 1e-12 of the edge.
"""

from __future__ import annotations


def source(eval_fn: str, params_type: str) -> str:
    """C for ``sdf_roots``, calling ``eval_fn(x, y, z, const params_type *)`` in double."""
    return f"""
#include <math.h>
static double sdf_root_field(const double *x, const {params_type} *p, const double *box, int near,
                             double level) {{
    double f = {eval_fn}(x[0], x[1], x[2], p) - level;
    if (near) {{
        int a;
        for (a = 0; a < 3; a++) {{
            double d = fmax(box[a] - x[a], x[a] - box[a + 3]);
            f = fmax(f, d);
        }}
    }}
    return f;
}}

/* base: the n vertices' lower nodes (n, 3), moved in place to their roots along axis[i]; t: the
   start on the edge; f_lo, f_hi: the sampled values at the edge's ends; near[i]: the vertex is
   within two voxels of the box's faces (only there can the box term win). */
void sdf_roots(double *base, const long *axis, const double *t0, const double *f_lo0,
               const double *f_hi0, const unsigned char *near, long n, const {params_type} *p,
               const double *box, double h, double rel, double level, long steps);
void sdf_roots(double *base, const long *axis, const double *t0, const double *f_lo0,
               const double *f_hi0, const unsigned char *near, long n, const {params_type} *p,
               const double *box, double h, double rel, double level, long steps) {{
    long i, it;
    for (i = 0; i < n; i++) {{
        double *b = base + 3 * i, x[3];
        long a = axis[i];
        double t = t0[i], lo = 0.0, hi = 1.0, flo = f_lo0[i], fhi = f_hi0[i];
        double tp = NAN, fp = NAN, tol = rel * fabs(fhi - flo);  /* rel of the edge: a distance of rel h */
        int side = -1;
        for (it = 0; it < steps; it++) {{
            double fx, falsi, secant, den, ds;
            x[0] = b[0]; x[1] = b[1]; x[2] = b[2];
            x[a] += h * t;
            fx = sdf_root_field(x, p, box, near[i], level);
            if (fabs(fx) <= tol) break;
            if ((fx < 0.0) == (flo < 0.0)) {{  /* the root is above t */
                if (side == 0) fhi *= 0.5;    /* Illinois: an end kept twice has its value halved */
                lo = t; flo = fx; side = 0;
            }} else {{
                if (side == 1) flo *= 0.5;
                hi = t; fhi = fx; side = 1;
            }}
            if (!(hi - lo > 1e-12)) break;
            den = fhi - flo;
            falsi = den != 0.0 ? (lo * fhi - hi * flo) / den : 0.0;
            if (!(den != 0.0 && falsi > lo && falsi < hi)) falsi = 0.5 * (lo + hi);
            ds = fx - fp;
            secant = ds != 0.0 ? t - fx * (t - tp) / ds : NAN;
            tp = t; fp = fx;
            t = isfinite(secant) && ds != 0.0 && secant > lo && secant < hi ? secant : falsi;
        }}
        b[a] += h * t;
    }}
}}
"""
