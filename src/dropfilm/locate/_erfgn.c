/* Batched Gauss-Newton fits of blurred steps to edge profiles: the compiled core of
 * dropfilm.locate.edges.fit_erf_edges (which documents the model and the parameters).
 *
 * The same model, the same steps and the same stopping rule as the NumPy code in edges.py, one
 * profile at a time instead of one array pass per operation: a profile of ten samples makes an
 * array operation almost all call overhead, and a fit takes some 40 of them per iteration.
 * Without a C compiler at install time the NumPy code runs instead (the two agree to rounding).
 *
 * Each profile e has the samples P[e*J + j] at the abscissae X[e*J + j] (or X[j] when shared) and
 * the parameters a, c, x0, s, d, q (level, contrast, edge, blur, far-side slope and curvature).
 * The free parameters are a, c, x0, then s unless fixed, then d and q where free; a fixed d or q
 * enters the model with its given value (zero: absent).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

#define MAXP 6

/* Phi(z) from ez = exp(-z^2 / 2) (Abramowitz & Stegun 7.1.26), as edges._phi_from_exp */
static const double AS_P = 0.3275911 / 1.4142135623730951;
static const double AS_A0 = 1.061405429, AS_A1 = -1.453152027, AS_A2 = 1.421413741,
                    AS_A3 = -0.284496736, AS_A4 = 0.254829592;
static const double INV_SQRT2PI = 0.3989422804014327;

/* NumPy's maximum/minimum: a NaN in either gives NaN (C's fmax/fmin would drop it) */
static inline double np_max(double a, double b) { return (a != a || b != b) ? NAN : (a > b ? a : b); }
static inline double np_min(double a, double b) { return (a != a || b != b) ? NAN : (a < b ? a : b); }

typedef struct {
    Py_ssize_t J, E;
    int x_shared, fix_s, free_d, free_q, npar, cd, cq;
} Mode;

/* The normal equations A (npar x npar, full), b and the residual sum of squares of one profile. */
static inline __attribute__((always_inline)) void
ne_kernel(const int fix_s, const int free_d, const int free_q, Py_ssize_t J, const double *p, const double *x,
          double a, double c, double x0, double s, double d, double q, double *A, double *b, double *rr)
{
    const int n = 3 + !fix_s + free_d + free_q;
    double acc[MAXP * MAXP], bb[MAXP], r2 = 0.0, col[MAXP];
    memset(acc, 0, sizeof acc);
    memset(bb, 0, sizeof bb);
    const double mcs = -c / s;
    for (Py_ssize_t j = 0; j < J; j++) {
        const double y = x[j] - x0;
        const double z = y / s;
        double dens = z * -0.5;
        dens *= z;
        dens = exp(dens);
        double t = fabs(z) * AS_P + 1.0;
        t = 1.0 / t;
        double h = AS_A0 * t;
        h = (h + AS_A1) * t;
        h = (h + AS_A2) * t;
        h = (h + AS_A3) * t;
        h = (h + AS_A4) * t;
        h *= dens;
        h *= 0.5;
        const double phi = z < 0 ? h : 1.0 - h;
        dens *= INV_SQRT2PI;
        const double rampc = y * phi + s * dens;
        const double parab = 0.5 * ((y * y + s * s) * phi + y * s * dens);
        const double dcs = dens * mcs;
        const double r = p[j] - (a + c * phi + d * rampc + q * parab);
        int k = 0;
        col[k++] = 1.0;
        col[k++] = phi;
        col[k++] = dcs - d * phi - q * rampc;
        if (!fix_s)
            col[k++] = dcs * z + d * dens + q * s * phi;
        if (free_d)
            col[k++] = rampc;
        if (free_q)
            col[k++] = parab;
        for (int u = 0; u < n; u++) {
            bb[u] += col[u] * r;
            for (int v = u; v < n; v++)
                acc[u * n + v] += col[u] * col[v];
        }
        r2 += r * r;
    }
    for (int u = 0; u < n; u++) {
        b[u] = bb[u];
        for (int v = u; v < n; v++)
            A[u * n + v] = A[v * n + u] = acc[u * n + v];
    }
    *rr = r2;
}

#define NE_MODE(fs, fd, fq) \
    static void ne_##fs##fd##fq(Py_ssize_t J, const double *p, const double *x, double a, double c, double x0, \
                                double s, double d, double q, double *A, double *b, double *rr) \
    { ne_kernel(fs, fd, fq, J, p, x, a, c, x0, s, d, q, A, b, rr); }
NE_MODE(0, 0, 0) NE_MODE(0, 0, 1) NE_MODE(0, 1, 0) NE_MODE(0, 1, 1)
NE_MODE(1, 0, 0) NE_MODE(1, 0, 1) NE_MODE(1, 1, 0) NE_MODE(1, 1, 1)

typedef void (*ne_fn)(Py_ssize_t, const double *, const double *, double, double, double, double, double, double,
                      double *, double *, double *);
static const ne_fn NE[8] = {ne_000, ne_001, ne_010, ne_011, ne_100, ne_101, ne_110, ne_111};

static void normal_equations(const Mode *m, const double *p, const double *x, double a, double c, double x0,
                             double s, double d, double q, double *A, double *b, double *rr)
{
    NE[(m->fix_s ? 4 : 0) + (m->free_d ? 2 : 0) + (m->free_q ? 1 : 0)](m->J, p, x, a, c, x0, s, d, q, A, b, rr);
}

/* Gaussian elimination without pivoting, in place (as edges._solve_lists): x <- A^-1 x. A singular
   system gives non-finite entries, which the callers reject. */
static void solve(int n, double *A, double *x)
{
    for (int k = 0; k < n - 1; k++) {
        const double inv = 1.0 / A[k * n + k];
        for (int i = k + 1; i < n; i++) {
            const double f = A[i * n + k] * inv;
            for (int j = k + 1; j < n; j++)
                A[i * n + j] -= f * A[k * n + j];
            x[i] -= f * x[k];
        }
    }
    for (int k = n - 1; k >= 0; k--) {
        double acc = x[k];
        for (int j = k + 1; j < n; j++)
            acc = acc - A[k * n + j] * x[j];
        x[k] = acc / A[k * n + k];
    }
}

static int check(Py_buffer *buf, Py_ssize_t n, const char *what)
{
    if (buf->len != n * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "_erfgn.fit: %s has %zd bytes, expected %zd", what, buf->len,
                     n * (Py_ssize_t)sizeof(double));
        return 0;
    }
    return 1;
}

/* fit(P, X, a, c, x0, s, d, q, cov_x0, rss, active, J, E, x_shared, fix_s, free_d, free_q, iterations,
 *     s_lo, s_hi)
 * P (E*J) and X (E*J, or J when x_shared) float64, read; a, c, x0, s, d, q (E) float64, the starts,
 * overwritten with the fitted values; cov_x0 (E) receives (A^-1)[x0, x0] and rss (E) the residual sum
 * of squares, both at the final parameters; active (E) uint8 is scratch. */
static PyObject *fit(PyObject *self, PyObject *args)
{
    Py_buffer bP, bX, ba, bc, bx0, bs, bd, bq, bcov, brss, bact;
    Py_ssize_t J, E;
    int x_shared, fix_s, free_d, free_q, iterations;
    double s_lo, s_hi;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*w*w*w*w*w*w*w*w*w*nniiiiidd", &bP, &bX, &ba, &bc, &bx0, &bs, &bd, &bq, &bcov,
                          &brss, &bact, &J, &E, &x_shared, &fix_s, &free_d, &free_q, &iterations, &s_lo, &s_hi))
        return NULL;
    Py_buffer *all[] = {&bP, &bX, &ba, &bc, &bx0, &bs, &bd, &bq, &bcov, &brss, &bact};
    int ok = J > 0 && E >= 0 && check(&bP, E * J, "P") && check(&bX, x_shared ? J : E * J, "X");
    if (J <= 0 && !PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "_erfgn.fit: no samples");
    Py_buffer *vec[] = {&ba, &bc, &bx0, &bs, &bd, &bq, &bcov, &brss};
    const char *names[] = {"a", "c", "x0", "s", "d", "q", "cov_x0", "rss"};
    for (int i = 0; ok && i < 8; i++)
        ok = check(vec[i], E, names[i]);
    if (ok && bact.len != E) {
        PyErr_SetString(PyExc_ValueError, "_erfgn.fit: active must have E bytes");
        ok = 0;
    }
    if (ok) {
        Mode m = {J, E, x_shared, fix_s, free_d, free_q, 0, 0, 0};
        m.npar = 3 + !fix_s;
        if (free_d)
            m.cd = m.npar++;
        if (free_q)
            m.cq = m.npar++;
        const double *P = bP.buf, *X = bX.buf;
        double *a = ba.buf, *c = bc.buf, *x0 = bx0.buf, *s = bs.buf, *d = bd.buf, *q = bq.buf;
        double *cov = bcov.buf, *rss = brss.buf;
        unsigned char *act = bact.buf;
        const int n = m.npar;
        Py_BEGIN_ALLOW_THREADS
        /* The NumPy code's schedule: every profile steps while more than half are still moving (the
           converged ones too), then only those still moving; a profile stops moving once its edge (and
           blur) change by less than 1e-3 px, or on a non-finite step. */
        Py_ssize_t n_act = E;
        memset(act, 1, (size_t)E);
        for (int it = 0; it < iterations && n_act > 0; it++) {
            if (2 * n_act > E)
                memset(act, 1, (size_t)E);
            n_act = 0;
            for (Py_ssize_t e = 0; e < E; e++) {
                if (!act[e])
                    continue;
                double A[MAXP * MAXP], st[MAXP], rr;
                const double *xe = x_shared ? X : X + e * J;
                normal_equations(&m, P + e * J, xe, a[e], c[e], x0[e], s[e], d[e], q[e], A, st, &rr);
                solve(n, A, st);
                const double dx = np_min(np_max(st[2], -1.5), 1.5);
                a[e] = a[e] + st[0];
                c[e] = c[e] + st[1];
                x0[e] = x0[e] + dx;
                int moving = !(fabs(dx) < 1e-3);
                if (!fix_s) {
                    const double ss = s[e];
                    s[e] = np_min(np_max(ss + np_min(np_max(st[3], -0.5 * ss), 0.5 * ss), s_lo), s_hi);
                    moving |= fabs(s[e] - ss) >= 1e-3;
                }
                if (free_d)
                    d[e] = d[e] + st[m.cd];
                if (free_q)
                    q[e] = q[e] + st[m.cq];
                moving &= isfinite(dx) != 0;
                act[e] = (unsigned char)moving;
                n_act += moving;
            }
        }
        /* the standard errors and the residuals at the final parameters of all */
        for (Py_ssize_t e = 0; e < E; e++) {
            double A[MAXP * MAXP], st[MAXP], rr;
            const double *xe = x_shared ? X : X + e * J;
            normal_equations(&m, P + e * J, xe, a[e], c[e], x0[e], s[e], d[e], q[e], A, st, &rr);
            memset(st, 0, sizeof st);
            st[2] = 1.0;
            solve(n, A, st);
            cov[e] = st[2];
            rss[e] = rr;
        }
        Py_END_ALLOW_THREADS
    }
    for (size_t i = 0; i < sizeof all / sizeof all[0]; i++)
        PyBuffer_Release(all[i]);
    if (!ok)
        return NULL;
    Py_RETURN_NONE;
}

/* start(P, X, a, c, x0, J, E, x_shared): the cold start of each profile, as the NumPy code takes it (the
 * same sums in the same order): the levels from the first and last max(1, J // 6) samples, the edge at
 * the centroid of the absolute differences between neighbouring samples. */
static PyObject *start(PyObject *self, PyObject *args)
{
    Py_buffer bP, bX, ba, bc, bx0;
    Py_ssize_t J, E;
    int x_shared;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*w*w*w*nni", &bP, &bX, &ba, &bc, &bx0, &J, &E, &x_shared))
        return NULL;
    int ok = J > 1 && E >= 0 && check(&bP, E * J, "P") && check(&bX, x_shared ? J : E * J, "X")
             && check(&ba, E, "a") && check(&bc, E, "c") && check(&bx0, E, "x0");
    if (J <= 1 && !PyErr_Occurred())
        PyErr_SetString(PyExc_ValueError, "_erfgn.start: too few samples");
    if (ok) {
        const double *P = bP.buf, *X = bX.buf;
        double *a = ba.buf, *c = bc.buf, *x0 = bx0.buf;
        const Py_ssize_t k = J / 6 > 1 ? J / 6 : 1;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t e = 0; e < E; e++) {
            const double *p = P + e * J, *x = x_shared ? X : X + e * J;
            double lo = 0.0, hi = 0.0, gx = 0.0, g = 0.0;
            for (Py_ssize_t j = 0; j < k; j++)
                lo += p[j];
            for (Py_ssize_t j = J - k; j < J; j++)
                hi += p[j];
            for (Py_ssize_t j = 0; j + 1 < J; j++) {
                const double gj = fabs(p[j + 1] - p[j]);
                gx += gj * (0.5 * (x[j + 1] + x[j]));
                g += gj;
            }
            a[e] = lo / (double)k;
            c[e] = hi / (double)k - a[e];
            x0[e] = gx / np_max(g, 1e-12);
        }
        Py_END_ALLOW_THREADS
    }
    PyBuffer_Release(&bP);
    PyBuffer_Release(&bX);
    PyBuffer_Release(&ba);
    PyBuffer_Release(&bc);
    PyBuffer_Release(&bx0);
    if (!ok)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"fit", fit, METH_VARARGS, "Batched erf-step Gauss-Newton fits (see dropfilm.locate.edges.fit_erf_edges)."},
    {"start", start, METH_VARARGS, "The cold starts of fit (see dropfilm.locate.edges.fit_erf_edges)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_erfgn", NULL, -1, methods};

PyMODINIT_FUNC PyInit__erfgn(void) { return PyModule_Create(&module); }
