"""The fused warm step (``horizon_step.FusedStep``) called from C: its inputs copied in, the
compiled function called, its status read and its state committed, in one call from Python.

Why: the compiled step itself takes ~0.23 ms; the Python around it took ~0.065 ms, of which about
half went to the copies in and out of its buffers (the pose, the law's inputs, the reference
window, the last plan; the law's new state, the multipliers), the status read and the finiteness
check: some twenty NumPy calls, each slow right after the compiled call has been through the
caches. Here those are one call of a small C type (a Python extension of our own, compiled once
per Python ABI into the cache like the CasADi libraries, ``compiled.load_extension``, as
``plant/rhs_shim.py`` is for the plant) that does the same copies into the same buffers and calls
the compiled ``horizon_step`` by its address in the library, with its own memory slot.

The arithmetic it adds is the heading's multiple of 2π, computed as ``mpc._turns`` computes it
(the same two IEEE operations and a round half to even: ``nearbyint``; Python's ``round`` raises on
a NaN or an infinite heading, and so does this), and the finiteness check of the solution (a sum
of squares, which is non-finite exactly when ``w @ w`` is, up to the order of summation at the edge
of overflow). Everything else is a copy, so the iterates are the bits of the Python glue's
(tests/test_horizon_step.py runs both). Without a compiler or Python's headers the Python glue
stays (``FusedStep``).
"""

from __future__ import annotations

from pathlib import Path

NAME = "sphere_track_step_call"

SOURCE = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

typedef long long int casadi_int;
typedef int (*casadi_fn)(const double** arg, double** res, casadi_int* iw, double* w, int mem);

enum { IN_S, IN_STEP, IN_REF, IN_WPREV, IN_LAMX0, IN_LAMG0, IN_PAR, IN_XLO, IN_XHI, N_IN };
enum { OUT_W, OUT_LAMX, OUT_LAMG, OUT_SNEW, OUT_CLF, OUT_CLIPPED, N_OUT };
#define N_VIEWS (N_IN + N_OUT + 2)

typedef struct {
    PyObject_HEAD
    casadi_fn fn;
    int mem;
    const double** arg;
    double** res;
    casadi_int* iw;
    double* w;
    const long long* status;   /* the library's exported status cells: code, iterations, failed QPs */
    Py_ssize_t N, ns, nw, ng;
    Py_ssize_t at_x, at_u, at_A, at_xd, at_t;  /* where each field goes in the step input */
    double* in[N_IN];
    double* out[N_OUT];
    Py_buffer views[N_VIEWS];
    int n_views;
} Warm;

static void Warm_dealloc(Warm* self) {
    for (int i = 0; i < self->n_views; ++i) PyBuffer_Release(&self->views[i]);
    PyMem_Free(self->arg);
    PyMem_Free(self->res);
    Py_TYPE(self)->tp_free((PyObject*)self);
}

/* a writable C-contiguous buffer of ``count`` items of ``itemsize`` bytes, held for the object's life */
static void* hold(Warm* self, PyObject* obj, Py_ssize_t itemsize, Py_ssize_t count, const char* what) {
    Py_buffer* v = &self->views[self->n_views];
    if (PyObject_GetBuffer(obj, v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    self->n_views++;
    if (v->itemsize != itemsize || v->len != itemsize * count) {
        PyErr_Format(PyExc_ValueError, "%s: %zd items of %zd bytes expected", what, count, itemsize);
        return NULL;
    }
    return v->buf;
}

/* Warm(fn_address, mem, sz_arg, sz_res, iw, w, status_address, (N, ns, nw, ng),
        (at_x, at_u, at_A, at_xd, at_t), inputs (9 arrays), outputs (6 arrays), sizes_in, sizes_out) */
static int Warm_init(Warm* self, PyObject* args, PyObject* kwds) {
    unsigned long long address, status;
    int mem;
    Py_ssize_t sz_arg, sz_res;
    PyObject *iw, *w, *ins, *outs, *sin, *sout;
    if (!PyArg_ParseTuple(args, "KinnOOK(nnnn)(nnnnn)OOOO", &address, &mem, &sz_arg, &sz_res, &iw, &w, &status,
                          &self->N, &self->ns, &self->nw, &self->ng, &self->at_x, &self->at_u, &self->at_A,
                          &self->at_xd, &self->at_t, &ins, &outs, &sin, &sout)) return -1;
    if (self->n_views) { PyErr_SetString(PyExc_RuntimeError, "Warm is initialised once"); return -1; }
    if (!PyTuple_Check(ins) || PyTuple_GET_SIZE(ins) != N_IN || !PyTuple_Check(outs) || PyTuple_GET_SIZE(outs) != N_OUT ||
        !PyTuple_Check(sin) || PyTuple_GET_SIZE(sin) != N_IN || !PyTuple_Check(sout) || PyTuple_GET_SIZE(sout) != N_OUT ||
        sz_arg < N_IN || sz_res < N_OUT) {
        PyErr_SetString(PyExc_ValueError, "the step function has 9 inputs and 6 outputs");
        return -1;
    }
    self->arg = PyMem_Calloc(sz_arg, sizeof(double*));
    self->res = PyMem_Calloc(sz_res, sizeof(double*));
    if (!self->arg || !self->res) { PyErr_NoMemory(); return -1; }
    self->iw = hold(self, iw, sizeof(casadi_int), PyObject_Length(iw), "iw");
    self->w = hold(self, w, sizeof(double), PyObject_Length(w), "w");
    if (!self->iw || !self->w) return -1;
    for (int i = 0; i < N_IN; ++i) {
        Py_ssize_t n = PyLong_AsSsize_t(PyTuple_GET_ITEM(sin, i));
        if (n < 0) { if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "negative size"); return -1; }
        self->in[i] = n ? hold(self, PyTuple_GET_ITEM(ins, i), sizeof(double), n, "input") : NULL;
        if (n && !self->in[i]) return -1;
        self->arg[i] = self->in[i];  /* NULL: an empty input */
    }
    for (int i = 0; i < N_OUT; ++i) {
        Py_ssize_t n = PyLong_AsSsize_t(PyTuple_GET_ITEM(sout, i));
        if (n < 0) { if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "negative size"); return -1; }
        self->out[i] = n ? hold(self, PyTuple_GET_ITEM(outs, i), sizeof(double), n, "output") : NULL;
        if (n && !self->out[i]) return -1;
        self->res[i] = self->out[i];  /* NULL: not wanted */
    }
    self->fn = (casadi_fn)(uintptr_t)address;
    self->status = (const long long*)(uintptr_t)status;
    self->mem = mem;
    return 0;
}

/* rows..rows+count of a (rows, cols) double array (any strides) into dst, row-major */
static int copy_rows(PyObject* obj, Py_ssize_t first, Py_ssize_t count, Py_ssize_t cols, double* dst, const char* what) {
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_STRIDES | PyBUF_FORMAT) < 0) return -1;
    int ok = v.itemsize == sizeof(double) && v.format && strcmp(v.format, "d") == 0 && v.ndim == 2 &&
             v.shape[1] == cols && first >= 0 && first + count <= v.shape[0];
    if (ok) {
        const char* base = (const char*)v.buf;
        for (Py_ssize_t r = 0; r < count; ++r)
            for (Py_ssize_t c = 0; c < cols; ++c)
                dst[r * cols + c] = *(const double*)(base + (first + r) * v.strides[0] + c * v.strides[1]);
    } else {
        PyErr_Format(PyExc_ValueError, "%s: rows %zd..%zd of a (rows, %zd) float64 array expected", what, first,
                     first + count, cols);
    }
    PyBuffer_Release(&v);
    return ok ? 0 : -1;
}

/* a (count,) double array (any stride) into dst */
static int copy_vec(PyObject* obj, Py_ssize_t count, double* dst, const char* what) {
    Py_buffer v;
    if (PyObject_GetBuffer(obj, &v, PyBUF_STRIDES | PyBUF_FORMAT) < 0) return -1;
    int ok = v.itemsize == sizeof(double) && v.format && strcmp(v.format, "d") == 0 && v.ndim == 1 &&
             v.shape[0] == count;
    if (ok) {
        for (Py_ssize_t i = 0; i < count; ++i) dst[i] = *(const double*)((const char*)v.buf + i * v.strides[0]);
    } else {
        PyErr_Format(PyExc_ValueError, "%s: a (%zd,) float64 array expected", what, count);
    }
    PyBuffer_Release(&v);
    return ok ? 0 : -1;
}

static double seconds(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);  /* what time.perf_counter reads */
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* warm(k, x_i, u_i, x_A, x_ref, u_ref, xdot_ref, X_plan, U_plan, w_out)
   -> (code, iterations, failed QPs, solve_ms, finite); x_ref, u_ref, xdot_ref are the whole tables */
static PyObject* Warm_call(Warm* self, PyObject* args, PyObject* kwds) {
    Py_ssize_t k;
    PyObject *x_i, *u_i, *x_A, *x_ref, *u_ref, *xdot_ref, *X_plan, *U_plan, *w_out;
    if (!PyArg_ParseTuple(args, "nOOOOOOOOO", &k, &x_i, &u_i, &x_A, &x_ref, &u_ref, &xdot_ref, &X_plan, &U_plan,
                          &w_out)) return NULL;
    const Py_ssize_t N = self->N, nX = 3 * (N + 1);
    double* step = self->in[IN_STEP];
    double* ref = self->in[IN_REF];
    double* w_prev = self->in[IN_WPREV];
    if (copy_vec(x_i, 3, step + self->at_x, "x_i") < 0) return NULL;
    if (self->ns) {
        if (copy_vec(u_i, 2, step + self->at_u, "u_i") < 0 || copy_vec(x_A, 3, step + self->at_A, "x_A") < 0 ||
            copy_rows(xdot_ref, k, 1, 3, step + self->at_xd, "xdot_ref") < 0) return NULL;
    }
    if (copy_rows(x_ref, k, N + 1, 3, ref, "x_ref") < 0 || copy_rows(u_ref, k, N, 2, ref + nX, "u_ref") < 0 ||
        copy_rows(X_plan, 0, N + 1, 3, w_prev, "X_plan") < 0 || copy_rows(U_plan, 0, N, 2, w_prev + nX, "U_plan") < 0)
        return NULL;
    /* mpc._turns: 2π·round((φ − heading)/2π), Python's round (half to even, an error on NaN or inf) */
    const double two_pi = 2.0 * 3.141592653589793;
    double d = (step[self->at_x + 2] - ref[2]) / two_pi;
    if (isnan(d)) { PyErr_SetString(PyExc_ValueError, "cannot convert float NaN to integer"); return NULL; }
    if (isinf(d)) { PyErr_SetString(PyExc_OverflowError, "cannot convert float infinity to integer"); return NULL; }
    step[self->at_t] = two_pi * (nearbyint(d) + 0.0);  /* + 0.0: round(-0.3) is the int 0, not -0.0 */

    double t0 = seconds();
    int failed = self->fn(self->arg, self->res, self->iw, self->w, self->mem);
    double solve_ms = 1e3 * (seconds() - t0);
    if (failed) { PyErr_SetString(PyExc_RuntimeError, "the compiled step failed"); return NULL; }

    Py_buffer wo;
    if (PyObject_GetBuffer(w_out, &wo, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (wo.len != (Py_ssize_t)(self->nw * sizeof(double))) {
        PyBuffer_Release(&wo);
        PyErr_Format(PyExc_ValueError, "w_out: %zd doubles expected", self->nw);
        return NULL;
    }
    const double* w = self->out[OUT_W];
    double sq = 0.0;
    for (Py_ssize_t i = 0; i < self->nw; ++i) sq += w[i] * w[i];
    memcpy(wo.buf, w, (size_t)wo.len);
    PyBuffer_Release(&wo);
    /* the law's state moves on whatever the solve gives (AdaptiveLaw.commit) */
    if (self->ns) memcpy(self->in[IN_S], self->out[OUT_SNEW], (size_t)self->ns * sizeof(double));
    return Py_BuildValue("(LLLdO)", self->status[0], self->status[1], self->status[2], solve_ms,
                         isfinite(sq) ? Py_True : Py_False);
}

/* the last call's shifted multipliers as the next solve's guess (FusedStep.adopt_multipliers) */
static PyObject* Warm_adopt(Warm* self, PyObject* unused) {
    memcpy(self->in[IN_LAMX0], self->out[OUT_LAMX], (size_t)self->nw * sizeof(double));
    if (self->ng) memcpy(self->in[IN_LAMG0], self->out[OUT_LAMG], (size_t)self->ng * sizeof(double));
    Py_RETURN_NONE;
}

static PyMethodDef Warm_methods[] = {
    {"adopt", (PyCFunction)Warm_adopt, METH_NOARGS, "the last call's multipliers as the next guess"},
    {NULL, NULL, 0, NULL},
};
"""

EXTENSION = None  # compiled.Extension, made on first use


def module():
    """The compiled extension (from the cache, or built per ``$SPHERE_TRACK_COMPILE``), or None
    (``compiled.Extension``: a miss is asked again by the next planner)."""
    global EXTENSION
    if EXTENSION is None:
        from sphere_track import compiled

        source = SOURCE + compiled.one_type_module(
            NAME, "Warm", "The compiled warm planner step, its inputs copied in and its state committed.", methods=True)
        EXTENSION = compiled.Extension(NAME, [__name__], lambda: source,
                                       "copying the planner's fused step in and out in Python instead "
                                       "(slower, same numbers)")
    return EXTENSION.module()


def warm_call(fn, library: Path, name: str, status_address: int, inputs: tuple, outputs: tuple,
              layout: tuple, step_at: tuple, owner: object):
    """The C call of the compiled function ``name`` (``fn``, its CasADi handle, for the sizes) of
    ``library`` on the arrays ``inputs``/``outputs`` (``horizon_step.IN``/``OUT``'s order;
    empty ones are not passed), reading the solver's three status cells at ``status_address``
    (``CompiledSqpStatus.address``: the ones its Python reader sees), or None when the extension or a memory slot of the library is not
    to be had. ``layout`` is (N, n_state, n_w, n_g), ``step_at`` the offsets of x_i, u_i, x_A,
    ẋ_ref and the turns in the step input. The call, the library and its work arrays live as long
    as ``owner`` (the fused step), and the memory slot goes back to the library then."""
    from sphere_track import compiled

    found = compiled.extension_entry(module(), library, name, owner)
    if found is None:
        return None
    mod, e = found
    sizes_in = tuple(int(fn.nnz_in(i)) for i in range(fn.n_in()))
    sizes_out = tuple(int(fn.nnz_out(i)) for i in range(fn.n_out()))
    # the library, the work arrays and the memory slot go with the owner (the fused step)
    return mod.Warm(e.address, e.mem, e.sz_arg, e.sz_res, e.iw, e.w, status_address, tuple(layout), tuple(step_at),
                    tuple(inputs), tuple(outputs), sizes_in, sizes_out)
