"""SciPy's DOPRI5 (Hairer and Wanner's Fortran code that ``scipy.integrate.ode("dopri5")`` runs)
without importing ``scipy.integrate``.

Why: importing ``scipy.integrate`` takes about 0.7 s (its package init pulls in scipy.special,
scipy.optimize and scipy.sparse.linalg for the quadrature and boundary-value solvers), a third
of a whole 37.7 s run from the command line, and the plant needs none of it: only the one
extension module ``scipy.integrate._dop``. :func:`load` loads that module from SciPy's own
install by path (its package init never runs) and :class:`Dopri5` drives it with the settings
``ode("dopri5", rtol=…, atol=…, nsteps=…)`` uses, so it is the same integration, step for step
(tests/test_dopri5.py holds the two bit for bit). The call signature of the extension is a
SciPy internal: a SciPy whose ``_dop.dopri5`` reads differently gets ``scipy.integrate.ode``
instead (:func:`load` returns None), and so does ``SPHERE_TRACK_DOPRI5=ode``.
"""

from __future__ import annotations

import os
import sys
from typing import Callable

import numpy as np

# The f2py signature this module drives (SciPy >= 1.15): the work arrays are updated in place,
# the call returns (t, y, idid).
SIGNATURE = "x,y,iwork,idid = dopri5(fcn,x,y,xend,rtol,atol,solout,iout,work,iwork,nsteps,verbosity,[fcn_extra_args])"
# SciPy's defaults for the options we never set: safety factor, step-size decrease and increase
# limits, stabilisation β, maximum and first step (0: the code chooses).
SAFETY, DFACTOR, IFACTOR, BETA, MAX_STEP, FIRST_STEP = 0.9, 0.2, 10.0, 0.0, 0.0, 0.0
_runner: Callable | None = None
_tried = False


def _no_output(*_args) -> None:  # iout = 0: the code never calls it
    return None


def load() -> Callable | None:
    """``scipy.integrate._dop.dopri5`` (loaded by path on first use), or None when it is not
    there, reads differently from :data:`SIGNATURE`, or ``SPHERE_TRACK_DOPRI5=ode`` asks for
    SciPy's own wrapper."""
    global _runner, _tried
    if _tried:
        return _runner
    _tried = True
    if os.environ.get("SPHERE_TRACK_DOPRI5", "direct") == "ode":
        return None
    try:
        module = sys.modules.get("scipy.integrate._dop")
        if module is None:
            module = _load_by_path()
        runner = getattr(module, "dopri5", None)
        if runner is None or (runner.__doc__ or "").strip().splitlines()[0].strip() != SIGNATURE:
            return None
        _runner = runner
    except Exception:  # noqa: BLE001 — any surprise: SciPy's own wrapper, which is always right
        _runner = None
    return _runner


def _load_by_path():
    import importlib.machinery
    import importlib.util

    spec = importlib.util.find_spec("scipy")  # finds the package without importing it
    if spec is None or spec.origin is None:
        return None
    folder = os.path.join(os.path.dirname(spec.origin), "integrate")
    name = "scipy.integrate._dop"
    for entry in sorted(os.listdir(folder)):
        if entry.startswith("_dop.") and entry.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)):
            path = os.path.join(folder, entry)
            loader = importlib.machinery.ExtensionFileLoader(name, path)
            module = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, path, loader=loader))
            loader.exec_module(module)
            # A later `import scipy.integrate` finds this module instead of initialising the
            # extension a second time.
            sys.modules[name] = module
            return module
    return None


class Dopri5:
    """The subset of ``scipy.integrate.ode`` the plant uses, over SciPy's DOPRI5 code:
    ``set_initial_value``, ``set_f_params``, ``integrate``, ``successful``, ``get_return_code``.
    Like ``ode``, the work arrays persist between calls (the next interval starts with the last
    accepted step size) and ``set_initial_value`` sets them up afresh."""

    def __init__(self, runner: Callable, f: Callable, rtol: float, atol: float, nsteps: int) -> None:
        self._run, self._f = runner, f
        self._rtol, self._atol, self._nsteps = float(rtol), float(atol), int(nsteps)
        self._params: tuple = ()
        self._t, self._y = 0.0, np.zeros(0)
        self._idid = 1

    def set_initial_value(self, y, t: float) -> "Dopri5":
        self._y = np.array(y, dtype=float)
        self._t = float(t)
        n = self._y.size
        self._work = np.zeros(8 * n + 21)
        self._work[1:7] = SAFETY, DFACTOR, IFACTOR, BETA, MAX_STEP, FIRST_STEP
        self._iwork = np.zeros(21, dtype=np.int32)
        self._idid = 1
        return self

    def set_f_params(self, *args) -> "Dopri5":
        self._params = args
        return self

    def integrate(self, t1: float) -> np.ndarray:
        t, y, idid = self._run(self._f, self._t, self._y, t1, self._rtol, self._atol, _no_output, 0,
                               self._work, self._iwork, self._nsteps, -1, self._params)
        self._t, self._y, self._idid = t, y, idid
        return y

    def successful(self) -> bool:
        return self._idid > 0

    def get_return_code(self) -> int:
        return int(self._idid)
