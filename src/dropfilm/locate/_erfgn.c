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

#if defined(__SSE2__)
#include <emmintrin.h>
#define SIMD2 1
/* Two profiles at once (one in each SSE2 lane): the same operations in the same order as ne_kernel, so
   the same numbers bit for bit; the exponential is the C library's, lane by lane. pa ... pq: each profile's
   parameters, two values (the two profiles'). */
static inline __attribute__((always_inline)) void
ne2_kernel(const int fix_s, const int free_d, const int free_q, Py_ssize_t J, const double *p0, const double *p1,
           const double *x0p, const double *x1p, const double *pa, const double *pc, const double *px0,
           const double *ps, const double *pd, const double *pq, double *A0, double *A1, double *b0, double *b1,
           double *rr0, double *rr1)
{
    const int n = 3 + !fix_s + free_d + free_q;
    __m128d acc[MAXP * MAXP], bb[MAXP], r2 = _mm_setzero_pd(), col[MAXP];
    for (int u = 0; u < MAXP * MAXP; u++)
        acc[u] = _mm_setzero_pd();
    for (int u = 0; u < MAXP; u++)
        bb[u] = _mm_setzero_pd();
    const __m128d a = _mm_set_pd(pa[1], pa[0]), c = _mm_set_pd(pc[1], pc[0]), x0 = _mm_set_pd(px0[1], px0[0]);
    const __m128d s = _mm_set_pd(ps[1], ps[0]), d = _mm_set_pd(pd[1], pd[0]), q = _mm_set_pd(pq[1], pq[0]);
    const __m128d zero = _mm_setzero_pd(), one = _mm_set1_pd(1.0), half = _mm_set1_pd(0.5);
    const __m128d absmask = _mm_castsi128_pd(_mm_set1_epi64x(0x7fffffffffffffffLL));
    const __m128d mcs = _mm_div_pd(_mm_xor_pd(c, _mm_set1_pd(-0.0)), s);       /* -c / s */
    for (Py_ssize_t j = 0; j < J; j++) {
        const __m128d y = _mm_sub_pd(_mm_set_pd(x1p[j], x0p[j]), x0);
        const __m128d z = _mm_div_pd(y, s);
        __m128d dens = _mm_mul_pd(_mm_mul_pd(z, _mm_set1_pd(-0.5)), z);
        double de[2];
        _mm_storeu_pd(de, dens);
        dens = _mm_set_pd(exp(de[1]), exp(de[0]));
        __m128d t = _mm_add_pd(_mm_mul_pd(_mm_and_pd(z, absmask), _mm_set1_pd(AS_P)), one);
        t = _mm_div_pd(one, t);
        __m128d h = _mm_mul_pd(_mm_set1_pd(AS_A0), t);
        h = _mm_mul_pd(_mm_add_pd(h, _mm_set1_pd(AS_A1)), t);
        h = _mm_mul_pd(_mm_add_pd(h, _mm_set1_pd(AS_A2)), t);
        h = _mm_mul_pd(_mm_add_pd(h, _mm_set1_pd(AS_A3)), t);
        h = _mm_mul_pd(_mm_add_pd(h, _mm_set1_pd(AS_A4)), t);
        h = _mm_mul_pd(h, dens);
        h = _mm_mul_pd(h, half);
        const __m128d neg = _mm_cmplt_pd(z, zero);
        const __m128d phi = _mm_or_pd(_mm_and_pd(neg, h), _mm_andnot_pd(neg, _mm_sub_pd(one, h)));
        dens = _mm_mul_pd(dens, _mm_set1_pd(INV_SQRT2PI));
        const __m128d rampc = _mm_add_pd(_mm_mul_pd(y, phi), _mm_mul_pd(s, dens));
        const __m128d parab = _mm_mul_pd(half, _mm_add_pd(_mm_mul_pd(_mm_add_pd(_mm_mul_pd(y, y), _mm_mul_pd(s, s)), phi),
                                                          _mm_mul_pd(_mm_mul_pd(y, s), dens)));
        const __m128d dcs = _mm_mul_pd(dens, mcs);
        const __m128d model = _mm_add_pd(_mm_add_pd(_mm_add_pd(a, _mm_mul_pd(c, phi)), _mm_mul_pd(d, rampc)),
                                         _mm_mul_pd(q, parab));
        const __m128d r = _mm_sub_pd(_mm_set_pd(p1[j], p0[j]), model);
        int k = 0;
        col[k++] = one;
        col[k++] = phi;
        col[k++] = _mm_sub_pd(_mm_sub_pd(dcs, _mm_mul_pd(d, phi)), _mm_mul_pd(q, rampc));
        if (!fix_s)
            col[k++] = _mm_add_pd(_mm_add_pd(_mm_mul_pd(dcs, z), _mm_mul_pd(d, dens)), _mm_mul_pd(_mm_mul_pd(q, s), phi));
        if (free_d)
            col[k++] = rampc;
        if (free_q)
            col[k++] = parab;
        for (int u = 0; u < n; u++) {
            bb[u] = _mm_add_pd(bb[u], _mm_mul_pd(col[u], r));
            for (int v = u; v < n; v++)
                acc[u * n + v] = _mm_add_pd(acc[u * n + v], _mm_mul_pd(col[u], col[v]));
        }
        r2 = _mm_add_pd(r2, _mm_mul_pd(r, r));
    }
    double lanes[2];
    for (int u = 0; u < n; u++) {
        _mm_storeu_pd(lanes, bb[u]);
        b0[u] = lanes[0];
        b1[u] = lanes[1];
        for (int v = u; v < n; v++) {
            _mm_storeu_pd(lanes, acc[u * n + v]);
            A0[u * n + v] = A0[v * n + u] = lanes[0];
            A1[u * n + v] = A1[v * n + u] = lanes[1];
        }
    }
    _mm_storeu_pd(lanes, r2);
    *rr0 = lanes[0];
    *rr1 = lanes[1];
}

#define NE2_MODE(fs, fd, fq) \
    static void ne2_##fs##fd##fq(Py_ssize_t J, const double *p0, const double *p1, const double *x0p, \
                                 const double *x1p, const double *pa, const double *pc, const double *px0, \
                                 const double *ps, const double *pd, const double *pq, double *A0, double *A1, \
                                 double *b0, double *b1, double *rr0, double *rr1) \
    { ne2_kernel(fs, fd, fq, J, p0, p1, x0p, x1p, pa, pc, px0, ps, pd, pq, A0, A1, b0, b1, rr0, rr1); }
NE2_MODE(0, 0, 0) NE2_MODE(0, 0, 1) NE2_MODE(0, 1, 0) NE2_MODE(0, 1, 1)
NE2_MODE(1, 0, 0) NE2_MODE(1, 0, 1) NE2_MODE(1, 1, 0) NE2_MODE(1, 1, 1)

typedef void (*ne2_fn)(Py_ssize_t, const double *, const double *, const double *, const double *, const double *,
                       const double *, const double *, const double *, const double *, const double *, double *,
                       double *, double *, double *, double *, double *);
static const ne2_fn NE2[8] = {ne2_000, ne2_001, ne2_010, ne2_011, ne2_100, ne2_101, ne2_110, ne2_111};
#endif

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

#ifdef SIMD2
#define LANES 2
#else
#define LANES 1
#endif

/* The normal equations of the w (<= LANES) profiles idx[0 .. w-1]. */
static void evaluate(const Mode *m, const double *P, const double *X, const Py_ssize_t *idx, int w, const double *a,
                     const double *c, const double *x0, const double *s, const double *d, const double *q,
                     double A[][MAXP * MAXP], double st[][MAXP], double *rr)
{
    const Py_ssize_t J = m->J;
#ifdef SIMD2
    if (w == 2) {
        const Py_ssize_t e0 = idx[0], e1 = idx[1];
        const double pa[2] = {a[e0], a[e1]}, pc[2] = {c[e0], c[e1]}, px[2] = {x0[e0], x0[e1]};
        const double ps[2] = {s[e0], s[e1]}, pd[2] = {d[e0], d[e1]}, pq[2] = {q[e0], q[e1]};
        NE2[(m->fix_s ? 4 : 0) + (m->free_d ? 2 : 0) + (m->free_q ? 1 : 0)](
            J, P + e0 * J, P + e1 * J, m->x_shared ? X : X + e0 * J, m->x_shared ? X : X + e1 * J, pa, pc, px, ps,
            pd, pq, A[0], A[1], st[0], st[1], rr, rr + 1);
        return;
    }
#endif
    for (int l = 0; l < w; l++) {
        const Py_ssize_t e = idx[l];
        normal_equations(m, P + e * J, m->x_shared ? X : X + e * J, a[e], c[e], x0[e], s[e], d[e], q[e], A[l],
                         st[l], rr + l);
    }
}

/* One Gauss-Newton step of a profile (the solved step ``st``), as the NumPy code takes it: the edge's
   step clipped to 1.5 px, the blur's to half its value and to [s_lo, s_hi]. Returns whether the profile is
   still moving (its edge or blur changed by 1e-3 px or more, and the step is finite). */
static int take_step(const Mode *m, const double *st, double *a, double *c, double *x0, double *s, double *d,
                     double *q, double s_lo, double s_hi)
{
    const double dx = np_min(np_max(st[2], -1.5), 1.5);
    *a = *a + st[0];
    *c = *c + st[1];
    *x0 = *x0 + dx;
    int moving = !(fabs(dx) < 1e-3);
    if (!m->fix_s) {
        const double ss = *s;
        *s = np_min(np_max(ss + np_min(np_max(st[3], -0.5 * ss), 0.5 * ss), s_lo), s_hi);
        moving |= fabs(*s - ss) >= 1e-3;
    }
    if (m->free_d)
        *d = *d + st[m->cd];
    if (m->free_q)
        *q = *q + st[m->cq];
    return moving && isfinite(dx);
}

static int check(Py_buffer *buf, Py_ssize_t n, const char *what)
{
    if (buf->len != n * (Py_ssize_t)sizeof(double)) {
        PyErr_Format(PyExc_ValueError, "_erfgn: %s has %zd bytes, expected %zd", what, buf->len,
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
        Py_ssize_t *idx = PyMem_RawMalloc((size_t)(E > 0 ? E : 1) * sizeof(Py_ssize_t));
        if (idx == NULL) {
            PyErr_NoMemory();
            ok = 0;
        }
        if (ok) {
        Py_BEGIN_ALLOW_THREADS
        /* The NumPy code's schedule: every profile steps while more than half are still moving (the
           converged ones too), then only those still moving; a profile stops moving once its edge (and
           blur) change by less than 1e-3 px, or on a non-finite step. */
        Py_ssize_t n_act = E;
        memset(act, 1, (size_t)E);
        for (int it = 0; it < iterations && n_act > 0; it++) {
            if (2 * n_act > E)
                memset(act, 1, (size_t)E);
            Py_ssize_t list_n = 0;
            for (Py_ssize_t e = 0; e < E; e++)
                if (act[e])
                    idx[list_n++] = e;
            n_act = 0;
            for (Py_ssize_t k = 0; k < list_n; k += LANES) {
                const int w = (int)(list_n - k < LANES ? list_n - k : LANES);
                double A[LANES][MAXP * MAXP], st[LANES][MAXP], rr[LANES];
                evaluate(&m, P, X, idx + k, w, a, c, x0, s, d, q, A, st, rr);
                for (int l = 0; l < w; l++) {
                    const Py_ssize_t e = idx[k + l];
                    solve(n, A[l], st[l]);
                    const int moving = take_step(&m, st[l], a + e, c + e, x0 + e, s + e, d + e, q + e, s_lo, s_hi);
                    act[e] = (unsigned char)moving;
                    n_act += moving;
                }
            }
        }
        /* the standard errors and the residuals at the final parameters of all */
        for (Py_ssize_t e = 0; e < E; e++)
            idx[e] = e;
        for (Py_ssize_t k = 0; k < E; k += LANES) {
            const int w = (int)(E - k < LANES ? E - k : LANES);
            double A[LANES][MAXP * MAXP], st[LANES][MAXP], rr[LANES];
            evaluate(&m, P, X, idx + k, w, a, c, x0, s, d, q, A, st, rr);
            for (int l = 0; l < w; l++) {
                memset(st[l], 0, sizeof st[l]);
                st[l][2] = 1.0;
                solve(n, A[l], st[l]);
                cov[k + l] = st[l][2];
                rss[k + l] = rr[l];
            }
        }
        Py_END_ALLOW_THREADS
        }
        PyMem_RawFree(idx);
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

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_erfgn", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__erfgn(void) { return PyModule_Create(&module); }
