"""The plant's compiled right-hand side as a callable SciPy's DOPRI5 calls without a Python frame.

Why: DOPRI5 (``dopri5.py``) calls the right-hand side back about 14 times per 20 ms interval, and
each call of the Python method ``SpherePlant._derivative`` cost ~3.5 µs (a frame, a slice copy, a
call through CasADi's bindings) around ~0.3 µs of compiled arithmetic: half of the plant's time.
SciPy's extension calls any Python callable, so the callable here is a small C type (a Python
extension of our own, compiled once per Python ABI into the cache like the CasADi libraries,
``compiled.load_extension``): a call copies the state into the plant's input buffer, calls the
compiled CasADi function (``sphere_rhs``, by its address in the plant's library) on it and returns
the plant's output array, exactly what ``_derivative`` returns, so the integration is the same bit
for bit (tests/test_dopri5.py).

Only for what ``_derivative`` does without Python: a plant with no ``generalized_force`` hook, no
disturbance or the terrains' own (``terrain.disturbance.OUDisturbance``: its interpolation on its
grid is written out here in C, the same operations, and its grid grows through Python when a
run outlasts it), a compiled right-hand side, and the direct DOPRI5 runner. Anything else, or a machine without a compiler or Python's headers,
keeps ``_derivative`` (one warning says why when it cannot be built).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

NAME = "sphere_track_rhs_shim"

SOURCE = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

/* CasADi's generated functions: casadi_int is long long int unless the code says otherwise */
typedef long long int casadi_int;
typedef int (*casadi_fn)(const double** arg, double** res, casadi_int* iw, double* w, int mem);

typedef struct {
    PyObject_HEAD
    casadi_fn fn;
    double* z;            /* the plant's input buffer; the state is its first n doubles */
    Py_ssize_t n;
    PyObject* out;        /* the plant's output array, returned by every call */
    const double** arg;
    double** res;
    casadi_int* iw;
    double* w;
    int mem;
    Py_buffer views[4];   /* z, out, iw, w: held for the object's life */
    int n_views;
    PyObject* noise;      /* the disturbance (OUDisturbance: .table, .grow(), .dt_s) or NULL */
    Py_ssize_t noise_at;  /* where n(t) goes in z */
    double noise_dt;
    Py_buffer table;      /* the disturbance's grid, (rows, channels) */
    int has_table;
    Py_ssize_t rows, channels;
} Rhs;

static void let_table_go(Rhs* self) {
    if (self->has_table) { PyBuffer_Release(&self->table); self->has_table = 0; }
}

static int read_table(Rhs* self) {
    let_table_go(self);
    PyObject* t = PyObject_GetAttrString(self->noise, "table");
    if (t == NULL) return -1;
    int bad = PyObject_GetBuffer(t, &self->table, PyBUF_C_CONTIGUOUS | PyBUF_ND);
    Py_DECREF(t);
    if (bad < 0) return -1;
    self->has_table = 1;
    if (self->table.ndim != 2 || self->table.itemsize != sizeof(double) || self->table.shape[1] != self->channels) {
        PyErr_SetString(PyExc_ValueError, "the disturbance's table must be (rows, channels) doubles");
        return -1;
    }
    self->rows = self->table.shape[0];
    return 0;
}

/* n(t) into z, as OUDisturbance.__call__ computes it: x = max(t, 0)/dt, k = int(x), w = x - k,
   n = r0 + w (r1 - r0); the grid grown (in Python) when t is past its end */
static int write_noise(Rhs* self, double t) {
    double x = (0.0 > t ? 0.0 : t) / self->noise_dt;
    Py_ssize_t k = (Py_ssize_t)x;
    while (k + 1 >= self->rows) {
        PyObject* r = PyObject_CallMethod(self->noise, "grow", NULL);
        if (r == NULL) return -1;
        Py_DECREF(r);
        if (read_table(self) < 0) return -1;
    }
    double w = x - (double)k;
    const double* r0 = (const double*)self->table.buf + k * self->channels;
    const double* r1 = r0 + self->channels;
    for (Py_ssize_t i = 0; i < self->channels; ++i) self->z[self->noise_at + i] = r0[i] + w * (r1[i] - r0[i]);
    return 0;
}

static void Rhs_dealloc(Rhs* self) {
    for (int i = 0; i < self->n_views; ++i) PyBuffer_Release(&self->views[i]);
    let_table_go(self);
    Py_XDECREF(self->noise);
    PyMem_Free(self->arg);
    PyMem_Free(self->res);
    Py_XDECREF(self->out);
    Py_TYPE(self)->tp_free((PyObject*)self);
}

static int take(Rhs* self, PyObject* obj, Py_ssize_t itemsize, const char* what) {
    Py_buffer* v = &self->views[self->n_views];
    if (PyObject_GetBuffer(obj, v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0) return -1;
    self->n_views++;
    if (v->itemsize != itemsize) {
        PyErr_Format(PyExc_TypeError, "%s: items of %zd bytes expected", what, itemsize);
        return -1;
    }
    return 0;
}

/* Rhs(fn_address, z, n, out, iw, w, sz_arg, sz_res, mem[, noise, noise_at]) */
static int Rhs_init(Rhs* self, PyObject* args, PyObject* kwds) {
    unsigned long long address;
    PyObject *z, *out, *iw, *w, *noise = Py_None;
    Py_ssize_t n, sz_arg, sz_res, noise_at = 0;
    int mem;
    if (!PyArg_ParseTuple(args, "KOnOOOnni|On", &address, &z, &n, &out, &iw, &w, &sz_arg, &sz_res, &mem,
                          &noise, &noise_at)) return -1;
    if (self->n_views) { PyErr_SetString(PyExc_RuntimeError, "Rhs is initialised once"); return -1; }
    if (take(self, z, sizeof(double), "z") || take(self, out, sizeof(double), "out") ||
        take(self, iw, sizeof(casadi_int), "iw") || take(self, w, sizeof(double), "w")) return -1;
    if (n < 0 || (Py_ssize_t)(n * sizeof(double)) > self->views[0].len || sz_arg < 1 || sz_res < 1) {
        PyErr_SetString(PyExc_ValueError, "state longer than the input buffer, or no argument slots");
        return -1;
    }
    self->arg = PyMem_Calloc(sz_arg, sizeof(double*));
    self->res = PyMem_Calloc(sz_res, sizeof(double*));
    if (!self->arg || !self->res) { PyErr_NoMemory(); return -1; }
    self->fn = (casadi_fn)(uintptr_t)address;
    self->z = (double*)self->views[0].buf;
    self->n = n;
    self->arg[0] = self->z;
    self->res[0] = (double*)self->views[1].buf;
    self->iw = (casadi_int*)self->views[2].buf;
    self->w = (double*)self->views[3].buf;
    self->mem = mem;
    Py_INCREF(out);
    self->out = out;
    if (noise != Py_None) {
        PyObject* dt = PyObject_GetAttrString(noise, "dt_s");
        PyObject* ch = dt ? PyObject_GetAttrString(noise, "channels") : NULL;
        self->noise_dt = dt ? PyFloat_AsDouble(dt) : -1.0;
        self->channels = ch ? PyLong_AsSsize_t(ch) : -1;
        Py_XDECREF(dt);
        Py_XDECREF(ch);
        if (PyErr_Occurred()) return -1;
        if (!(self->noise_dt > 0) || self->channels < 1 ||
            (Py_ssize_t)((noise_at + self->channels) * sizeof(double)) > self->views[0].len) {
            PyErr_SetString(PyExc_ValueError, "the disturbance does not fit the input buffer");
            return -1;
        }
        Py_INCREF(noise);
        self->noise = noise;
        self->noise_at = noise_at;
        if (read_table(self) < 0) return -1;
    }
    return 0;
}

/* rhs(t, y, *extra) -> out: z[:n] = y (and n(t) into z); out = f(z) */
static PyObject* Rhs_call(Rhs* self, PyObject* args, PyObject* kwds) {
    if (PyTuple_GET_SIZE(args) < 2) { PyErr_SetString(PyExc_TypeError, "rhs(t, y)"); return NULL; }
    if (self->noise) {
        double t = PyFloat_AsDouble(PyTuple_GET_ITEM(args, 0));
        if (t == -1.0 && PyErr_Occurred()) return NULL;
        if (write_noise(self, t) < 0) return NULL;
    }
    Py_buffer y;
    if (PyObject_GetBuffer(PyTuple_GET_ITEM(args, 1), &y, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    if (y.len != (Py_ssize_t)(self->n * sizeof(double)) || y.itemsize != sizeof(double)) {
        PyBuffer_Release(&y);
        PyErr_Format(PyExc_ValueError, "y: %zd doubles expected", self->n);
        return NULL;
    }
    memcpy(self->z, y.buf, (size_t)y.len);
    PyBuffer_Release(&y);
    if (self->fn(self->arg, self->res, self->iw, self->w, self->mem)) {
        PyErr_SetString(PyExc_RuntimeError, "the compiled right-hand side failed");
        return NULL;
    }
    Py_INCREF(self->out);
    return self->out;
}
"""

EXTENSION = None  # compiled.Extension, made on first use (importing compiled costs nothing before)


def module():
    """The compiled extension (from the cache, or built per ``$SPHERE_TRACK_COMPILE``), or None
    (``compiled.Extension``: a miss is asked again by the next plant)."""
    global EXTENSION
    if EXTENSION is None:
        from sphere_track import compiled

        source = SOURCE + compiled.one_type_module(
            NAME, "Rhs", "A compiled CasADi function of one input buffer, called as rhs(t, y).")
        EXTENSION = compiled.Extension(NAME, [__name__], lambda: source,
                                       "calling the plant's right-hand side through Python instead (slower, same numbers)")
    return EXTENSION.module()


def callable_rhs(library: Path, name: str, z: np.ndarray, n_state: int, out: np.ndarray, owner: object,
                 noise=None, noise_at: int = 0):
    """``rhs(t, y) -> out`` evaluating the function ``name`` of the compiled ``library`` on
    ``z`` (its one input, whose first ``n_state`` entries the call sets to y) into ``out`` (its one
    output): what ``SpherePlant._derivative`` does, without Python. ``noise``: an
    ``OUDisturbance`` whose n(t) the call writes into ``z[noise_at:]`` first (read from its grid as
    the disturbance reads it). The callable, the library and its work arrays live as long as
    ``owner`` (the plant); None when the extension is not available."""
    from sphere_track import compiled

    found = compiled.extension_entry(module(), library, name, owner)
    if found is None:
        return None
    mod, e = found
    # the library, the work arrays and the memory slot go with the owner (the plant)
    return mod.Rhs(e.address, z, n_state, out, e.iw, e.w, e.sz_arg, e.sz_res, e.mem, noise, noise_at)
