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
#include <stdint.h>
#include <string.h>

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

/* one row by the plain path: its lanes of four, then row_terms (inlined into the vector path
 * too, for the rows left over from its tiles of four) */
static inline __attribute__((always_inline)) void
row_plain(const terms_t *t, Py_ssize_t i, Py_ssize_t nb)
{
    const double *z = t->Z + i * t->zr, *G = t->H + 1;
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

static void kernel_plain(const terms_t *t)
{
    for (Py_ssize_t i = 0; i < t->n_rows; ++i)
        row_plain(t, i, t->n_g / 4 * 4);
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
    for (; i < t->n_rows; ++i)  /* the rows left over: the plain path's */
        row_plain(t, i, nb);
}
#endif

static int use_avx2 = 0;

static const char *FIELDS[4] = {"Z", "H", "margin", "shift"};

/* a native float64 array's buffer, or a one-line error naming the field and what it got */
static int get(PyObject *obj, Py_buffer *view, int i)
{
    int ndim = i < 2 ? 2 : 1, out = i >= 2;
    int flags = PyBUF_FORMAT | (out ? PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE : PyBUF_STRIDES);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        PyObject *type, *value, *tb;
        PyErr_Fetch(&type, &value, &tb);
        PyErr_Format(PyExc_TypeError, "tube_kernel.terms: %s (%s) is not usable: %S; "
                     "expected a %s%d-d float64 array", FIELDS[i], Py_TYPE(obj)->tp_name,
                     value ? value : Py_None, out ? "writable C-contiguous " : "", ndim);
        Py_XDECREF(type);
        Py_XDECREF(value);
        Py_XDECREF(tb);
        return -1;
    }
    const char *f = view->format ? view->format : "B";
    int native = strcmp(f, "d") == 0 || strcmp(f, "@d") == 0 || strcmp(f, "=d") == 0
#if PY_LITTLE_ENDIAN
        || strcmp(f, "<d") == 0
#else
        || strcmp(f, ">d") == 0
#endif
        ;
    if (view->ndim != ndim || !native || view->itemsize != sizeof(double)
            || (uintptr_t)view->buf % _Alignof(double)) {
        PyErr_Format(PyExc_TypeError, "tube_kernel.terms: %s is a %d-d array of format '%s'"
                     "%s; expected a %d-d float64 array (native byte order, aligned)",
                     FIELDS[i], view->ndim, f,
                     (uintptr_t)view->buf % _Alignof(double) ? " at an unaligned address" : "",
                     ndim);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* the bytes an array's buffer spans, [lo, hi) */
static void span(const Py_buffer *v, char **lo, char **hi)
{
    char *a = v->buf, *b = v->buf;
    for (int k = 0; k < v->ndim; ++k) {
        if (v->shape[k] == 0) {
            *lo = *hi = v->buf;
            return;
        }
        Py_ssize_t step = (v->shape[k] - 1) * (v->strides ? v->strides[k] : v->itemsize);
        if (step < 0)
            a += step;
        else
            b += step;
    }
    *lo = a;
    *hi = b + v->itemsize;
}

static int check(Py_buffer *b)
{
    const Py_ssize_t D = sizeof(double);
    const Py_buffer *Z = &b[0], *H = &b[1];
    if (Z->shape[1] != H->shape[0] || H->shape[1] < 1) {
        PyErr_Format(PyExc_ValueError, "tube_kernel.terms: H has shape (%zd, %zd) for Z of "
                     "shape (%zd, %zd); expected (%zd, 1 + n_g)", H->shape[0], H->shape[1],
                     Z->shape[0], Z->shape[1], Z->shape[1]);
        return -1;
    }
    if (H->shape[1] > 1 && H->strides[1] != D) {
        PyErr_Format(PyExc_ValueError, "tube_kernel.terms: H's columns are %zd bytes apart; "
                     "expected contiguous rows (%zd bytes: a C-ordered H)", H->strides[1], D);
        return -1;
    }
    if (Z->strides[0] % D || Z->strides[1] % D || H->strides[0] % D) {
        PyErr_Format(PyExc_ValueError, "tube_kernel.terms: strides Z (%zd, %zd), H (%zd, .) "
                     "bytes; expected multiples of %zd", Z->strides[0], Z->strides[1],
                     H->strides[0], D);
        return -1;
    }
    for (int i = 2; i < 4; ++i)
        if (b[i].shape[0] != Z->shape[0]) {
            PyErr_Format(PyExc_ValueError, "tube_kernel.terms: %s has length %zd; expected "
                         "%zd (Z's rows)", FIELDS[i], b[i].shape[0], Z->shape[0]);
            return -1;
        }
    for (int i = 2; i < 4; ++i)  /* an output must not share memory with another array */
        for (int k = 0; k < 4; ++k) {
            char *lo_i, *hi_i, *lo_k, *hi_k;
            if (k == i || (k > i && k >= 2))
                continue;
            span(&b[i], &lo_i, &hi_i);
            span(&b[k], &lo_k, &hi_k);
            if (lo_i < hi_k && lo_k < hi_i) {
                PyErr_Format(PyExc_ValueError, "tube_kernel.terms: %s overlaps %s in memory; "
                             "expected separate arrays", FIELDS[i], FIELDS[k]);
                return -1;
            }
        }
    return 0;
}

static void run(const Py_buffer *b, int vector)
{
    const Py_ssize_t D = sizeof(double);
    terms_t t = {b[0].shape[0], b[0].shape[1], b[1].shape[1] - 1, b[0].strides[0] / D,
                 b[0].strides[1] / D, b[1].strides[0] / D, b[0].buf, b[1].buf, b[2].buf,
                 b[3].buf};
    Py_BEGIN_ALLOW_THREADS
#ifdef HAVE_AVX2_PATH
    if (vector && use_avx2)
        kernel_avx2(&t);
    else
#endif
        kernel_plain(&t);
    (void)vector;
    Py_END_ALLOW_THREADS
}

static PyObject *call(PyObject *const *args, Py_ssize_t nargs, int vector)
{
    if (nargs != 4) {
        PyErr_Format(PyExc_TypeError, "tube_kernel.terms: %zd arguments given; expected 4 "
                     "(Z, H, margin, shift)", nargs);
        return NULL;
    }
    Py_buffer b[4];
    int got = 0;
    while (got < 4 && get(args[got], &b[got], got) == 0)
        ++got;
    int ok = got == 4 && check(b) == 0;
    if (ok)
        run(b, vector);
    for (int i = 0; i < got; ++i)
        PyBuffer_Release(&b[i]);
    return ok ? Py_NewRef(Py_None) : NULL;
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
