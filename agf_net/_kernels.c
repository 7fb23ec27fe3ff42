/* Compiled pair kernels of agf-net (optional; agf_net/kernels.py loads them, NumPy otherwise).
 *
 * The same arithmetic as the NumPy kernels of agf_net/mechanics.py, operation by operation and
 * in the same order, so that both give the same bits:
 *   - pair vectors dr = x_j - x_i, minimum image  dr -= L * rint(dr * (1/L))  (Box.minimum_image),
 *   - r = hypot(dx, dy)  (np.hypot calls the C library's hypot),
 *   - the harmonic law  x = 1 - r/d,  e = (0.5 x) x,  de = (-1 x) / d  (agf_net/pair.py),
 *   - force coefficient  coef = de / r  where the pair interacts, else 0,
 *   - forces summed per disk in the order of the pair list's scatter matrix (CSR, entries
 *     +-1, as SciPy's csr_matvecs sums them: y += a * x, row by row, in stored order),
 *   - stiffness blocks K = a n n^T-style entries  a dx dx + t, (a dx) dy, a dy dy + t  with
 *     a = (V'' - t) / (r r), and the Hessian's data as the product M @ K.ravel() of the
 *     pattern assembler's CSR matrix (SciPy's csr_matvec: sum = 0; sum += Ax * x).
 * Built with -ffp-contract=off (no fused multiply-adds), like the NumPy loops it mirrors.
 *
 * Only the buffer protocol is used (no NumPy C API): arguments are C-contiguous buffers whose
 * dtypes the Python callers (agf_net/kernels.py, mechanics.py, solvers/newton.py) choose.  Every
 * kernel checks the item sizes and lengths of its buffers (ValueError).  The index arrays it
 * follows (pairs, the scatter's and the Hessian map's columns, CSC rows) are checked once, where
 * they are built (agf_net.kernels.check_index): a per-call check cost 6 % of an equilibrium.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

typedef struct { Py_buffer b[24]; int n; } Bufs;

static int get(Bufs *s, PyObject *o, int writable, void **ptr)
{
    if (PyObject_GetBuffer(o, &s->b[s->n], writable ? PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS : PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    *ptr = s->b[s->n].buf;
    s->n++;
    return 0;
}

static void release(Bufs *s)
{
    for (int k = 0; k < s->n; k++) PyBuffer_Release(&s->b[k]);
    s->n = 0;
}

/* Is buffer k of s an array of count items of itemsize bytes?  Else ValueError (buffers released):
 * the kernels read and write exactly these extents. */
static int sized(Bufs *s, int k, Py_ssize_t itemsize, Py_ssize_t count)
{
    if (s->b[k].itemsize == itemsize && s->b[k].len == itemsize * count)
        return 0;
    PyErr_Format(PyExc_ValueError, "agf_net._kernels: argument buffer %d has %zd bytes in items of %zd, "
                 "expected %zd items of %zd", k, s->b[k].len, s->b[k].itemsize, count, itemsize);
    release(s);
    return -1;
}


/* pair_forces(pos, i, j, bonded, dij, box, scatter_indptr, scatter_indices,
 *             dr, r, on, coef, e_on, forces) -> number of interacting pairs
 *
 * pos (N,2) f8; i, j (P,) i8; bonded (P,) bool; dij (P,) f8; box = (Lx, 1/Lx, px, Ly, 1/Ly, py)
 * scatter: the (N, P) CSR of mechanics._scatter_matrix (int32 indptr/indices; its weights, +1
 * for a pair's first disk and -1 for its second, are implied);
 * outputs: dr (P,2), r (P,), on (P,) bool, coef (P,), e_on (P,) (energies of the interacting
 * pairs, compacted in pair order: their sum is taken by NumPy), forces (N,2).
 */
static PyObject *pair_forces(PyObject *self, PyObject *args)
{
    PyObject *o[13];
    double Lx, iLx, Ly, iLy;
    int px, py;
    if (!PyArg_ParseTuple(args, "OOOOO(ddiddi)OOOOOOOO", &o[0], &o[1], &o[2], &o[3], &o[4],
                          &Lx, &iLx, &px, &Ly, &iLy, &py,
                          &o[5], &o[6], &o[7], &o[8], &o[9], &o[10], &o[11], &o[12]))
        return NULL;
    Bufs s = {.n = 0};
    const double *pos, *dij;
    const int64_t *pi, *pj;
    const unsigned char *bonded;
    const int32_t *sptr, *sidx;
    double *dr, *r, *coef, *e_on, *forces;
    unsigned char *on;
    if (get(&s, o[0], 0, (void **)&pos) || get(&s, o[1], 0, (void **)&pi) || get(&s, o[2], 0, (void **)&pj)
        || get(&s, o[3], 0, (void **)&bonded) || get(&s, o[4], 0, (void **)&dij)
        || get(&s, o[5], 0, (void **)&sptr) || get(&s, o[6], 0, (void **)&sidx)
        || get(&s, o[7], 1, (void **)&dr) || get(&s, o[8], 1, (void **)&r) || get(&s, o[9], 1, (void **)&on)
        || get(&s, o[10], 1, (void **)&coef) || get(&s, o[11], 1, (void **)&e_on)
        || get(&s, o[12], 1, (void **)&forces)) {
        release(&s);
        return NULL;
    }
    const Py_ssize_t P = s.b[4].len / 8, N = s.b[5].len / 4 - 1;
    if (N < 0 || sized(&s, 0, 8, 2 * N) || sized(&s, 1, 8, P) || sized(&s, 2, 8, P) || sized(&s, 3, 1, P)
        || sized(&s, 4, 8, P) || sized(&s, 5, 4, N + 1) || sized(&s, 6, 4, 2 * P) || sized(&s, 7, 8, 2 * P)
        || sized(&s, 8, 8, P) || sized(&s, 9, 1, P) || sized(&s, 10, 8, P) || sized(&s, 11, 8, P)
        || sized(&s, 12, 8, 2 * N))
        return NULL;
    Py_ssize_t m = 0;
    for (Py_ssize_t p = 0; p < P; p++) {
        const int64_t a = pi[p], b = pj[p];
        double dx = pos[2 * b] - pos[2 * a];
        double dy = pos[2 * b + 1] - pos[2 * a + 1];
        if (px) dx -= Lx * rint(dx * iLx);
        if (py) dy -= Ly * rint(dy * iLy);
        dr[2 * p] = dx;
        dr[2 * p + 1] = dy;
        const double rp = hypot(dx, dy);
        r[p] = rp;
        const double d = dij[p];
        const int act = bonded[p] || rp < d;
        on[p] = (unsigned char)act;
        if (act) {
            const double x = 1.0 - rp / d;
            e_on[m++] = 0.5 * x * x;
            coef[p] = (-1.0 * x / d) / rp;
        } else {
            coef[p] = 0.0;
        }
    }
    for (Py_ssize_t q = 0; q < N; q++) {
        double fx = 0.0, fy = 0.0;
        for (int32_t k = sptr[q]; k < sptr[q + 1]; k++) {
            const int32_t p = sidx[k];
            const double gx = coef[p] * dr[2 * p], gy = coef[p] * dr[2 * p + 1];
            if (pi[p] == q) {  /* the scatter's weight is +1 for the pair's first disk, -1 for its second */
                fx += gx;
                fy += gy;
            } else {
                fx += -gx;
                fy += -gy;
            }
        }
        forces[2 * q] = fx;
        forces[2 * q + 1] = fy;
    }
    release(&s);
    return PyLong_FromSsize_t(m);
}

/* hessian_data(dr, r, on, coef, d2e, M_indptr, M_indices, M_data, K, data, idx64,
 *              extra, extra_dst, extra_src) -> None
 *
 * K (4P,) scratch: the stiffness blocks of mechanics.pair_stiffness, row-major 2x2 per pair;
 * data (nnz,): written with M @ K (M: the PatternAssembler's CSR; its indptr and indices are
 * both int32, or both int64 when idx64); then, unless extra is None,
 * data[extra_dst] += extra[extra_src] (int64 index arrays, distinct destinations).
 */
static PyObject *hessian_data(PyObject *self, PyObject *args)
{
    PyObject *o[13];
    int idx64;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOpOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7],
                          &o[8], &o[9], &idx64, &o[10], &o[11], &o[12]))
        return NULL;
    Bufs s = {.n = 0};
    const double *dr, *r, *coef, *d2e, *mdata;
    const unsigned char *on;
    const void *mptr, *midx;
    double *K, *data;
    if (get(&s, o[0], 0, (void **)&dr) || get(&s, o[1], 0, (void **)&r) || get(&s, o[2], 0, (void **)&on)
        || get(&s, o[3], 0, (void **)&coef) || get(&s, o[4], 0, (void **)&d2e)
        || get(&s, o[5], 0, (void **)&mptr) || get(&s, o[6], 0, (void **)&midx)
        || get(&s, o[7], 0, (void **)&mdata) || get(&s, o[8], 1, (void **)&K) || get(&s, o[9], 1, (void **)&data)) {
        release(&s);
        return NULL;
    }
    const Py_ssize_t P = s.b[1].len / 8, nnz = s.b[9].len / 8, isz = idx64 ? 8 : 4;
    const Py_ssize_t nm = s.b[7].len / 8;
    if (sized(&s, 0, 8, 2 * P) || sized(&s, 1, 8, P) || sized(&s, 2, 1, P) || sized(&s, 3, 8, P)
        || sized(&s, 4, 8, P) || sized(&s, 5, isz, nnz + 1) || sized(&s, 6, isz, nm) || sized(&s, 7, 8, nm)
        || sized(&s, 8, 8, 4 * P) || sized(&s, 9, 8, nnz))
        return NULL;
    for (Py_ssize_t p = 0; p < P; p++) {
        const double t = coef[p];
        double a = 0.0;
        if (on[p]) a = (d2e[p] - t) / (r[p] * r[p]);
        const double dx = dr[2 * p], dy = dr[2 * p + 1];
        const double kxy = a * dx * dy;
        K[4 * p] = a * (dx * dx) + t;
        K[4 * p + 1] = kxy;
        K[4 * p + 2] = kxy;
        K[4 * p + 3] = a * (dy * dy) + t;
    }
    if (idx64) {
        const int64_t *ip = (const int64_t *)mptr, *ix = (const int64_t *)midx;
        for (Py_ssize_t q = 0; q < nnz; q++) {
            double sum = 0.0;
            for (int64_t k = ip[q]; k < ip[q + 1]; k++) sum += mdata[k] * K[ix[k]];
            data[q] = sum;
        }
    } else {
        const int32_t *ip = (const int32_t *)mptr, *ix = (const int32_t *)midx;
        for (Py_ssize_t q = 0; q < nnz; q++) {
            double sum = 0.0;
            for (int32_t k = ip[q]; k < ip[q + 1]; k++) sum += mdata[k] * K[ix[k]];
            data[q] = sum;
        }
    }
    if (o[10] != Py_None) {
        const double *extra;
        const int64_t *dst, *src;
        if (get(&s, o[10], 0, (void **)&extra) || get(&s, o[11], 0, (void **)&dst) || get(&s, o[12], 0, (void **)&src)) {
            release(&s);
            return NULL;
        }
        const Py_ssize_t ne = s.b[s.n - 2].len / 8, nx = s.b[s.n - 3].len / 8;
        if (sized(&s, s.n - 3, 8, nx) || sized(&s, s.n - 2, 8, ne) || sized(&s, s.n - 1, 8, ne))
            return NULL;
        for (Py_ssize_t k = 0; k < ne; k++) data[dst[k]] += extra[src[k]];
    }
    release(&s);
    Py_RETURN_NONE;
}

/* y = A x for the symmetric A whose lower triangle (sorted CSC, int32 indices, each column
 * starting at its diagonal d) is given: as solvers.linalg.lower_symmetric_matvec computes it,
 * y = 0; y += L x (SciPy's csc_matvec); y += L^T x (csr_matvec on the same arrays); y -= d * x. */
static void lower_matvec(const int32_t *ip, const int32_t *ix, const double *a, const double *d,
                         const double *x, double *y, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++) y[i] = 0.0;
    for (Py_ssize_t j = 0; j < n; j++) {
        const double xj = x[j];
        for (int32_t k = ip[j]; k < ip[j + 1]; k++) y[ix[k]] += a[k] * xj;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        double sum = y[i];
        for (int32_t k = ip[i]; k < ip[i + 1]; k++) sum += a[k] * x[ix[k]];
        y[i] = sum - d[i] * x[i];
    }
}

/* max_norm2(v) -> float: max_i (v_i0 v_i0 + v_i1 v_i1) of an (N, 2) array, NaN if any is NaN
 * (mechanics.max_norm2's bits); 0-length arrays are the caller's business. */
static PyObject *max_norm2(PyObject *self, PyObject *arg)
{
    Py_buffer b;
    if (PyObject_GetBuffer(arg, &b, PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    const double *v = (const double *)b.buf;
    const Py_ssize_t N = b.len / 16;
    if (b.itemsize != 8 || b.len != 16 * N) {
        PyBuffer_Release(&b);
        PyErr_SetString(PyExc_ValueError, "agf_net._kernels: max_norm2 needs an (N, 2) float64 array");
        return NULL;
    }
    double m = -INFINITY;
    int nan = 0;
    for (Py_ssize_t i = 0; i < N; i++) {
        const double q = v[2 * i] * v[2 * i] + v[2 * i + 1] * v[2 * i + 1];
        if (q != q) nan = 1;
        else if (q > m) m = q;
    }
    PyBuffer_Release(&b);
    return PyFloat_FromDouble(nan ? NAN : m);
}

/* half_top_two(pos, ref) -> float: half the sum of the two largest |pos_i - ref_i| (the bits of
 * PairList.update's einsum, partition and square roots; NaN if any displacement is NaN). */
static PyObject *half_top_two(PyObject *self, PyObject *args)
{
    PyObject *o[2];
    if (!PyArg_ParseTuple(args, "OO", &o[0], &o[1]))
        return NULL;
    Bufs s = {.n = 0};
    const double *a, *b;
    if (get(&s, o[0], 0, (void **)&a) || get(&s, o[1], 0, (void **)&b)) {
        release(&s);
        return NULL;
    }
    const Py_ssize_t N = s.b[0].len / 16;
    if (sized(&s, 0, 8, 2 * N) || sized(&s, 1, 8, 2 * N))
        return NULL;
    double t1 = -INFINITY, t2 = -INFINITY;  /* largest, second largest */
    int nan = 0;
    for (Py_ssize_t i = 0; i < N; i++) {
        const double dx = a[2 * i] - b[2 * i], dy = a[2 * i + 1] - b[2 * i + 1];
        const double q = dx * dx + dy * dy;
        if (q != q) nan = 1;
        else if (q > t1) { t2 = t1; t1 = q; }
        else if (q > t2) t2 = q;
    }
    release(&s);
    return PyFloat_FromDouble(nan ? NAN : 0.5 * (pow(t2, 0.5) + pow(t1, 0.5)));  /* ** 0.5 in Python is pow */
}

/* Dot product with four partial sums (a fixed order: the same bits on every machine). */
static double dot(const double *a, const double *b, Py_ssize_t n)
{
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    Py_ssize_t i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += a[i] * b[i];
        s1 += a[i + 1] * b[i + 1];
        s2 += a[i + 2] * b[i + 2];
        s3 += a[i + 3] * b[i + 3];
    }
    for (; i < n; i++) s0 += a[i] * b[i];
    return (s0 + s1) + (s2 + s3);
}

/* pcg(indptr, indices, data, diag, eta, maxiter, solve, x, r, p, Ap) -> (converged, iterations)
 *
 * Conjugate gradients on A s = r (A: the symmetric matrix of a lower-triangle CSC with int32
 * indices, diag its diagonal), preconditioned by z = solve(r) (a Python callable returning a new
 * float64 array, the current Cholesky factorisation), from s = 0 with r given (r = -g on entry);
 * the loop of NewtonSolver._pcg, step by step: stop at |r| <= eta |r_0|, give up on
 * non-positive or non-finite curvature, or from the third iteration on when the last
 * contraction forecasts more than maxiter iterations.  x receives the solution.
 */
static PyObject *pcg(PyObject *self, PyObject *args)
{
    PyObject *o[4], *solve, *ox, *orr, *op, *oAp;
    double eta;
    int maxiter;
    if (!PyArg_ParseTuple(args, "OOOOdiOOOOO", &o[0], &o[1], &o[2], &o[3], &eta, &maxiter, &solve,
                          &ox, &orr, &op, &oAp))
        return NULL;
    Bufs s = {.n = 0};
    const int32_t *ip, *ix;
    const double *a, *d;
    double *x, *r, *p, *Ap;
    if (get(&s, o[0], 0, (void **)&ip) || get(&s, o[1], 0, (void **)&ix) || get(&s, o[2], 0, (void **)&a)
        || get(&s, o[3], 0, (void **)&d) || get(&s, ox, 1, (void **)&x) || get(&s, orr, 1, (void **)&r)
        || get(&s, op, 1, (void **)&p) || get(&s, oAp, 1, (void **)&Ap)) {
        release(&s);
        return NULL;
    }
    const Py_ssize_t n = s.b[3].len / 8, nm = s.b[2].len / 8;
    if (sized(&s, 0, 4, n + 1) || sized(&s, 1, 4, nm) || sized(&s, 2, 8, nm) || sized(&s, 3, 8, n)
        || sized(&s, 4, 8, n) || sized(&s, 5, 8, n) || sized(&s, 6, 8, n) || sized(&s, 7, 8, n))
        return NULL;
    double rn = sqrt(dot(r, r, n)), rn_prev = rn;
    const double tol = eta * rn;
    double rz = 0.0;
    int k = 0, ok = 0;
    for (int first = 1;; first = 0) {
        /* z = solve(r); p = z (first) or z + beta p */
        PyObject *z = PyObject_CallOneArg(solve, orr);
        if (!z) {
            release(&s);
            return NULL;
        }
        Py_buffer zb;
        if (PyObject_GetBuffer(z, &zb, PyBUF_C_CONTIGUOUS) < 0 || zb.len != n * (Py_ssize_t)sizeof(double)) {
            if (zb.obj) PyBuffer_Release(&zb);
            Py_DECREF(z);
            release(&s);
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "pcg: solve returned a wrong-sized array");
            return NULL;
        }
        const double *zz = (const double *)zb.buf;
        const double rz_new = dot(r, zz, n);
        if (first) {
            for (Py_ssize_t i = 0; i < n; i++) p[i] = zz[i];
        } else {
            const double beta = rz_new / rz;
            for (Py_ssize_t i = 0; i < n; i++) p[i] = p[i] * beta + zz[i];
        }
        PyBuffer_Release(&zb);
        Py_DECREF(z);
        rz = rz_new;
        if (k >= maxiter) break;
        k++;
        lower_matvec(ip, ix, a, d, p, Ap, n);
        const double pAp = dot(p, Ap, n);
        if (!(pAp > 0.0 && rz > 0.0 && isfinite(pAp))) break;
        const double alpha = rz / pAp;
        if (k == 1) {
            for (Py_ssize_t i = 0; i < n; i++) x[i] = alpha * p[i];
        } else {
            for (Py_ssize_t i = 0; i < n; i++) x[i] += alpha * p[i];
        }
        for (Py_ssize_t i = 0; i < n; i++) r[i] -= alpha * Ap[i];
        rn = sqrt(dot(r, r, n));
        if (rn <= tol) {
            ok = 1;
            break;
        }
        const double rate = rn / rn_prev;
        if (k >= 3 && (rate >= 1.0 || k + log(tol / rn) / log(rate) > maxiter)) break;
        if (k >= maxiter) break;
        rn_prev = rn;
    }
    release(&s);
    return Py_BuildValue("(ii)", ok, k);
}

/* Cell index of coordinate x along one axis (see pairs_within). */
static inline Py_ssize_t cell_of(double x, double lo, double size, Py_ssize_t nc)
{
    Py_ssize_t c = (Py_ssize_t)((x - lo) / size);
    return c < 0 ? 0 : (c >= nc ? nc - 1 : c);
}

/* The distinct cells among c - 1, c, c + 1 along one axis of nc cells (periodic: modulo nc;
 * free: those inside), written to out; returns their number. */
static int neighbour_cells(Py_ssize_t c0, Py_ssize_t nc, int periodic, Py_ssize_t out[3])
{
    int k = 0;
    for (int d = -1; d <= 1; d++) {
        Py_ssize_t c = c0 + d;
        if (periodic) c = (c % nc + nc) % nc;
        else if (c < 0 || c >= nc) continue;
        int dup = 0;
        for (int q = 0; q < k; q++) dup |= out[q] == c;
        if (!dup) out[k++] = c;
    }
    return k;
}

/* pairs_within(pos, box, rmax, out) -> count  (box as in pair_forces; the reciprocals unused)
 *
 * All pairs i < j with minimum-image distance squared <= rmax^2, in lexicographic (i, j) order,
 * written to out ((cap, 2) int64) while they fit; returns their number (the caller calls again
 * with room for all when it exceeds cap), or -1 for positions that are not all finite.  Cell
 * list: cells of side >= rmax (periodic axes: the box split into floor(L / rmax) cells over the
 * wrapped coordinates; free axes: the positions' range, at most about 2 N cells in all), each
 * disk against the distinct cells among the 3 x 3 around its own.
 */
static PyObject *pairs_within(PyObject *self, PyObject *args)
{
    PyObject *opos, *oout;
    double L[2], inv[2], rmax;
    int per[2];
    if (!PyArg_ParseTuple(args, "O(ddiddi)dO", &opos, &L[0], &inv[0], &per[0], &L[1], &inv[1], &per[1],
                          &rmax, &oout))
        return NULL;
    Bufs s = {.n = 0};
    const double *pos;
    int64_t *out;
    if (get(&s, opos, 0, (void **)&pos) || get(&s, oout, 1, (void **)&out)) {
        release(&s);
        return NULL;
    }
    const Py_ssize_t N = s.b[0].len / 16, cap = s.b[1].len / 16;
    if (sized(&s, 0, 8, 2 * N) || sized(&s, 1, 8, 2 * cap))
        return NULL;
    double lo[2], span[2], size[2];
    Py_ssize_t nc[2];
    for (int k = 0; k < 2; k++) {
        double mn = INFINITY, mx = -INFINITY;
        for (Py_ssize_t i = 0; i < N; i++) {
            const double x = pos[2 * i + k];
            if (!isfinite(x)) {
                release(&s);
                return PyLong_FromLong(-1);
            }
            mn = x < mn ? x : mn;
            mx = x > mx ? x : mx;
        }
        lo[k] = per[k] || !N ? 0.0 : mn;
        span[k] = per[k] ? L[k] : (N ? mx - mn : 0.0);
        double c = rmax > 0 ? floor(span[k] / rmax) : 1.0;
        nc[k] = c < 1.0 ? 1 : (c > (double)(2 * N + 16) ? 2 * N + 16 : (Py_ssize_t)c);
    }
    while (nc[0] * nc[1] > 2 * N + 16) {  /* a sparse, spread-out set: coarser cells (still >= rmax) */
        const int k = nc[0] >= nc[1] ? 0 : 1;
        nc[k] = (nc[k] + 1) / 2;
    }
    for (int k = 0; k < 2; k++) size[k] = span[k] > 0 ? span[k] / (double)nc[k] : 1.0;
    const Py_ssize_t ncell = nc[0] * nc[1];
    Py_ssize_t *start = calloc((size_t)ncell + 1, sizeof(Py_ssize_t));
    Py_ssize_t *item = malloc(sizeof(Py_ssize_t) * (size_t)(N ? N : 1));
    Py_ssize_t *cell = malloc(sizeof(Py_ssize_t) * (size_t)(N ? N : 1));
    double *w = malloc(sizeof(double) * (size_t)(N ? 2 * N : 1));
    int64_t *buf = malloc(sizeof(int64_t) * (size_t)(N ? N : 1));
    if (!start || !item || !cell || !w || !buf) {
        free(start); free(item); free(cell); free(w); free(buf);
        release(&s);
        return PyErr_NoMemory();
    }
    for (Py_ssize_t i = 0; i < N; i++) {
        for (int k = 0; k < 2; k++) {
            double x = pos[2 * i + k];
            if (per[k]) {  /* wrapped into [0, L) */
                x -= L[k] * floor(x / L[k]);
                if (x >= L[k] || x < 0.0) x = 0.0;
            }
            w[2 * i + k] = x;
        }
        cell[i] = cell_of(w[2 * i], lo[0], size[0], nc[0]) * nc[1] + cell_of(w[2 * i + 1], lo[1], size[1], nc[1]);
        start[cell[i] + 1]++;
    }
    for (Py_ssize_t c = 0; c < ncell; c++) start[c + 1] += start[c];
    {
        Py_ssize_t *fill = malloc(sizeof(Py_ssize_t) * (size_t)(ncell ? ncell : 1));
        if (!fill) {
            free(start); free(item); free(cell); free(w); free(buf);
            release(&s);
            return PyErr_NoMemory();
        }
        for (Py_ssize_t c = 0; c < ncell; c++) fill[c] = start[c];
        for (Py_ssize_t i = 0; i < N; i++) item[fill[cell[i]]++] = i;
        free(fill);
    }
    const double r2 = rmax * rmax;
    Py_ssize_t count = 0;
    for (Py_ssize_t i = 0; i < N; i++) {
        const Py_ssize_t cx = cell[i] / nc[1], cy = cell[i] % nc[1];
        Py_ssize_t nx[3], ny[3];
        const int kx = neighbour_cells(cx, nc[0], per[0], nx), ky = neighbour_cells(cy, nc[1], per[1], ny);
        Py_ssize_t m = 0;
        for (int a = 0; a < kx; a++)
            for (int b = 0; b < ky; b++) {
                const Py_ssize_t c = nx[a] * nc[1] + ny[b];
                for (Py_ssize_t t = start[c]; t < start[c + 1]; t++) {
                    const Py_ssize_t j = item[t];
                    if (j <= i) continue;
                    double dx = w[2 * j] - w[2 * i], dy = w[2 * j + 1] - w[2 * i + 1];
                    if (per[0]) dx -= L[0] * rint(dx / L[0]);
                    if (per[1]) dy -= L[1] * rint(dy / L[1]);
                    if (dx * dx + dy * dy <= r2) buf[m++] = j;
                }
            }
        for (Py_ssize_t a = 1; a < m; a++) {  /* insertion sort: a handful of partners */
            const int64_t v = buf[a];
            Py_ssize_t b = a - 1;
            while (b >= 0 && buf[b] > v) {
                buf[b + 1] = buf[b];
                b--;
            }
            buf[b + 1] = v;
        }
        for (Py_ssize_t a = 0; a < m; a++, count++)
            if (count < cap) {
                out[2 * count] = i;
                out[2 * count + 1] = buf[a];
            }
    }
    free(start); free(item); free(cell); free(w); free(buf);
    release(&s);
    return PyLong_FromSsize_t(count);
}

static PyMethodDef methods[] = {
    {"pairs_within", pairs_within, METH_VARARGS, "Pairs within a distance (cell list)."},
    {"pcg", pcg, METH_VARARGS, "Preconditioned conjugate gradients of the Newton solver."},
    {"max_norm2", max_norm2, METH_O, "Largest squared row norm of an (N, 2) array."},
    {"half_top_two", half_top_two, METH_VARARGS, "Half the sum of the two largest displacements."},
    {"pair_forces", pair_forces, METH_VARARGS, "Pair geometry, energies and forces (see agf_net/kernels.py)."},
    {"hessian_data", hessian_data, METH_VARARGS, "Stiffness blocks and the Hessian's CSC data (see agf_net/kernels.py)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernels", NULL, -1, methods};

/* API: the version of these kernels' calling conventions, checked by agf_net/kernels.py (a stale
 * build of another version is not used); bump it with kernels.API when they change. */
PyMODINIT_FUNC PyInit__kernels(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m && PyModule_AddIntConstant(m, "API", 2) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
