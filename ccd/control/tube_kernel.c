/* The mission tube's margins and shifts in one pass: a CPython extension (ccd.compile).
 *
 * terms(Z, H, margin, shift): for each row i of Z (n_rows, n_h) and the tube's matrix
 * H (n_h, 1 + n_g), H[:, 0] its centre and H[:, 1:] its generators,
 *     margin[i] = sum_j |Z[i, :] H[:, 1 + j]|,    shift[i] = Z[i, :] H[:, 0].
 * numpy forms the product Z H (n_rows x n_g doubles, up to 240 kB on the dual tank's last
 * steps) and reads it twice more for |.| and the sums; here each product is summed as it is
 * made, nothing is written but the results (docs/performance.md). Every row's sum is taken
 * in one fixed order for a given n_g (four lanes of generators, the lanes added pairwise,
 * then the generators left over in order), so a result depends only on its inputs.
 * Where the CPU has AVX2 and FMA (checked at run time) four rows by eight generators are
 * computed at once; elsewhere (and in terms_plain) the same operations in plain C, fma
 * included: the two paths give the same bits.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>

typedef struct {
    Py_ssize_t n_rows, n_h, n_g;
    Py_ssize_t zr, zc;   /* Z's strides (elements) between rows and between columns */
    Py_ssize_t hr;       /* H's stride (elements) between rows (columns are contiguous) */
    const double *Z, *H;
    double *margin, *shift;
} terms_t;

/* one row's terms, the order of the vector path's sums (lanes of four, then the rest) */
/* (inlined: in the vector path its fma is the CPU's instruction, not libm's call) */
static inline __attribute__((always_inline)) void
row_terms(const terms_t *t, Py_ssize_t i, Py_ssize_t j0, double lanes_sum)
{
    const double *z = t->Z + i * t->zr, *G = t->H + 1;
    double s = lanes_sum, c = 0.0;
    for (Py_ssize_t j = j0; j < t->n_g; ++j) {
        double q = 0.0;
        for (Py_ssize_t d = 0; d < t->n_h; ++d)
            q = fma(z[d * t->zc], G[d * t->hr + j], q);
        s += fabs(q);
    }
    for (Py_ssize_t d = 0; d < t->n_h; ++d)
        c = fma(z[d * t->zc], t->H[d * t->hr], c);
    t->margin[i] = s;
    t->shift[i] = c;
}

static void kernel_plain(const terms_t *t)
{
    Py_ssize_t nb = t->n_g / 4 * 4;
    const double *G = t->H + 1;
    for (Py_ssize_t i = 0; i < t->n_rows; ++i) {
        const double *z = t->Z + i * t->zr;
        double a[4] = {0.0, 0.0, 0.0, 0.0};
        for (Py_ssize_t j = 0; j < nb; j += 4)
            for (int l = 0; l < 4; ++l) {
                double q = 0.0;
                for (Py_ssize_t d = 0; d < t->n_h; ++d)
                    q = fma(z[d * t->zc], G[d * t->hr + j + l], q);
                a[l] += fabs(q);
            }
        row_terms(t, i, nb, (a[0] + a[1]) + (a[2] + a[3]));
    }
}

#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define HAVE_AVX2_PATH 1

__attribute__((target("avx2,fma")))
static void kernel_avx2(const terms_t *t)
{
    /* four rows by eight generators a pass (15 of the 16 vector registers), each row's four
     * lanes taking the generators j, j + 4, j + 8, ... in order, as the plain path's */
    Py_ssize_t n8 = t->n_g / 8 * 8, nb = t->n_g / 4 * 4, i = 0, zr = t->zr, hr = t->hr;
    const double *G = t->H + 1;
    const __m256d sign = _mm256_set1_pd(-0.0);
    for (; i + 4 <= t->n_rows; i += 4) {
        const double *z = t->Z + i * zr;
        __m256d a0 = _mm256_setzero_pd(), a1 = a0, a2 = a0, a3 = a0;
        for (Py_ssize_t j = 0; j < n8; j += 8) {
            __m256d l0 = _mm256_setzero_pd(), l1 = l0, l2 = l0, l3 = l0;
            __m256d u0 = l0, u1 = l0, u2 = l0, u3 = l0;
            for (Py_ssize_t d = 0; d < t->n_h; ++d) {
                const double *g = G + d * hr + j, *zd = z + d * t->zc;
                __m256d h0 = _mm256_loadu_pd(g), h1 = _mm256_loadu_pd(g + 4), b;
                b = _mm256_broadcast_sd(zd);
                l0 = _mm256_fmadd_pd(b, h0, l0);
                u0 = _mm256_fmadd_pd(b, h1, u0);
                b = _mm256_broadcast_sd(zd + zr);
                l1 = _mm256_fmadd_pd(b, h0, l1);
                u1 = _mm256_fmadd_pd(b, h1, u1);
                b = _mm256_broadcast_sd(zd + 2 * zr);
                l2 = _mm256_fmadd_pd(b, h0, l2);
                u2 = _mm256_fmadd_pd(b, h1, u2);
                b = _mm256_broadcast_sd(zd + 3 * zr);
                l3 = _mm256_fmadd_pd(b, h0, l3);
                u3 = _mm256_fmadd_pd(b, h1, u3);
            }
            a0 = _mm256_add_pd(_mm256_add_pd(a0, _mm256_andnot_pd(sign, l0)),
                               _mm256_andnot_pd(sign, u0));
            a1 = _mm256_add_pd(_mm256_add_pd(a1, _mm256_andnot_pd(sign, l1)),
                               _mm256_andnot_pd(sign, u1));
            a2 = _mm256_add_pd(_mm256_add_pd(a2, _mm256_andnot_pd(sign, l2)),
                               _mm256_andnot_pd(sign, u2));
            a3 = _mm256_add_pd(_mm256_add_pd(a3, _mm256_andnot_pd(sign, l3)),
                               _mm256_andnot_pd(sign, u3));
        }
        if (nb > n8) {  /* a last block of four generators */
            __m256d l0 = _mm256_setzero_pd(), l1 = l0, l2 = l0, l3 = l0;
            for (Py_ssize_t d = 0; d < t->n_h; ++d) {
                const double *zd = z + d * t->zc;
                __m256d h0 = _mm256_loadu_pd(G + d * hr + n8);
                l0 = _mm256_fmadd_pd(_mm256_broadcast_sd(zd), h0, l0);
                l1 = _mm256_fmadd_pd(_mm256_broadcast_sd(zd + zr), h0, l1);
                l2 = _mm256_fmadd_pd(_mm256_broadcast_sd(zd + 2 * zr), h0, l2);
                l3 = _mm256_fmadd_pd(_mm256_broadcast_sd(zd + 3 * zr), h0, l3);
            }
            a0 = _mm256_add_pd(a0, _mm256_andnot_pd(sign, l0));
            a1 = _mm256_add_pd(a1, _mm256_andnot_pd(sign, l1));
            a2 = _mm256_add_pd(a2, _mm256_andnot_pd(sign, l2));
            a3 = _mm256_add_pd(a3, _mm256_andnot_pd(sign, l3));
        }
        double a[4][4];
        _mm256_storeu_pd(a[0], a0);
        _mm256_storeu_pd(a[1], a1);
        _mm256_storeu_pd(a[2], a2);
        _mm256_storeu_pd(a[3], a3);
        for (int r = 0; r < 4; ++r)
            row_terms(t, i + r, nb, (a[r][0] + a[r][1]) + (a[r][2] + a[r][3]));
    }
    for (; i < t->n_rows; ++i) {  /* the rows left over: the plain path's sums */
        const double *z = t->Z + i * t->zr;
        double a[4] = {0.0, 0.0, 0.0, 0.0};
        for (Py_ssize_t j = 0; j < nb; j += 4)
            for (int l = 0; l < 4; ++l) {
                double q = 0.0;
                for (Py_ssize_t d = 0; d < t->n_h; ++d)
                    q = fma(z[d * t->zc], G[d * t->hr + j + l], q);
                a[l] += fabs(q);
            }
        row_terms(t, i, nb, (a[0] + a[1]) + (a[2] + a[3]));
    }
}
#endif

static int use_avx2 = 0;

static int get(PyObject *obj, Py_buffer *view, int flags, int ndim, const char *name)
{
    if (PyObject_GetBuffer(obj, view, flags | PyBUF_FORMAT) < 0)
        return -1;
    if (view->ndim != ndim || view->itemsize != sizeof(double) || view->format == NULL
            || strcmp(view->format, "d") != 0) {
        PyErr_Format(PyExc_TypeError, "tube_kernel.terms: %s must be a %d-d float64 array",
                     name, ndim);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *call(PyObject *const *args, Py_ssize_t nargs, int vector)
{
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError,
                        "tube_kernel.terms: expected 4 arguments (Z, H, margin, shift)");
        return NULL;
    }
    Py_buffer bz, bh, bm, bs;
    if (get(args[0], &bz, PyBUF_STRIDES, 2, "Z") < 0)
        return NULL;
    if (get(args[1], &bh, PyBUF_STRIDES, 2, "H") < 0) {
        PyBuffer_Release(&bz);
        return NULL;
    }
    if (get(args[2], &bm, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 1, "margin") < 0) {
        PyBuffer_Release(&bz);
        PyBuffer_Release(&bh);
        return NULL;
    }
    if (get(args[3], &bs, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE, 1, "shift") < 0) {
        PyBuffer_Release(&bz);
        PyBuffer_Release(&bh);
        PyBuffer_Release(&bm);
        return NULL;
    }
    PyObject *result = NULL;
    Py_ssize_t D = sizeof(double);
    if (bz.shape[1] != bh.shape[0] || bh.shape[1] < 1 || bh.strides[1] != D
            || bm.shape[0] != bz.shape[0] || bs.shape[0] != bz.shape[0]
            || bz.strides[0] % D || bz.strides[1] % D || bh.strides[0] % D) {
        PyErr_Format(PyExc_ValueError,
                     "tube_kernel.terms: Z (%zd, %zd), H (%zd, %zd), margin (%zd,), shift "
                     "(%zd,): expected Z (n, m), H (m, 1 + n_g) with contiguous rows, "
                     "margin and shift (n,)", bz.shape[0], bz.shape[1], bh.shape[0],
                     bh.shape[1], bm.shape[0], bs.shape[0]);
        goto done;
    }
    terms_t t = {bz.shape[0], bz.shape[1], bh.shape[1] - 1, bz.strides[0] / D,
                 bz.strides[1] / D, bh.strides[0] / D, bz.buf, bh.buf, bm.buf, bs.buf};
    Py_BEGIN_ALLOW_THREADS
#ifdef HAVE_AVX2_PATH
    if (vector && use_avx2)
        kernel_avx2(&t);
    else
#endif
        kernel_plain(&t);
    Py_END_ALLOW_THREADS
    result = Py_NewRef(Py_None);
done:
    PyBuffer_Release(&bz);
    PyBuffer_Release(&bh);
    PyBuffer_Release(&bm);
    PyBuffer_Release(&bs);
    return result;
}


static PyObject *terms(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return call(args, nargs, 1);
}

static PyObject *terms_plain(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    (void)self;
    return call(args, nargs, 0);
}

static PyObject *has_vector(PyObject *self, PyObject *unused)
{
    (void)self;
    (void)unused;
    return PyBool_FromLong(use_avx2);
}

static PyMethodDef methods[] = {
    {"terms", (PyCFunction)(void (*)(void))terms, METH_FASTCALL,
     "terms(Z, H, margin, shift): each row's margin and shift, written into the last two."},
    {"terms_plain", (PyCFunction)(void (*)(void))terms_plain, METH_FASTCALL,
     "terms_plain(Z, H, margin, shift): terms without the vector path (the same bits)."},
    {"has_vector", has_vector, METH_NOARGS, "has_vector(): whether terms takes the AVX2 path here."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, .m_name = MODULE_NAME, .m_size = -1, .m_methods = methods,
};

#define INIT_NAME(name) PyInit_##name
#define INIT(name) INIT_NAME(name)

PyMODINIT_FUNC INIT(MODULE_SYMBOL)(void)
{
#ifdef HAVE_AVX2_PATH
    __builtin_cpu_init();
    use_avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
#endif
    return PyModule_Create(&module);
}
