"""The fused step called from C (sphere_track/planners/step_call.py): what it copies in and out,
the heading's 2π multiple it computes, and a planner's run through it against the Python glue.

The C call is checked first on a toy function of the fused step's signature (9 inputs, 6 outputs)
whose outputs show its inputs: ``clf`` is the step input (so the pose, the law's inputs and the
turns the call wrote), ``lam_g`` the reference window, ``w`` the last plan, ``S_new`` and
``lam_x`` the state and multipliers plus one, ``clipped`` the sum of the pose bounds. It is
compiled with the real compiler into the real cache (a second or two), with the status array the
SQP patch exports.
"""

from __future__ import annotations

import ctypes
import math

import casadi as ca
import numpy as np
import pytest

from sphere_track import compiled
from sphere_track.planners import step_call
from sphere_track.planners.horizon_step import IN, OUT, PAR, STEP
from sphere_track.planners.mpc import _turns
from sphere_track.planners.solvers import STATUS_SYMBOL

N = 2
NX, NU = 3 * (N + 1), 2 * N
NW, NG = NX + NU + 1, NX + NU


def toy(ns: int) -> ca.Function:
    sym = ca.MX.sym
    S, step, ref, w_prev = sym("S", ns), sym("step", STEP["turns"].stop), sym("ref", NX + NU), sym("w_prev", NW)
    lam_x0, lam_g0, par = sym("lam_x0", NW), sym("lam_g0", NG), sym("par", PAR["clf_on"].stop)
    x_lo, x_hi = sym("x_lo", NX), sym("x_hi", NX)
    return ca.Function("toy_step", [S, step, ref, w_prev, lam_x0, lam_g0, par, x_lo, x_hi],
                       [w_prev, lam_x0 + 1, ref + 0 * lam_g0, S + 1, step, ca.sum1(x_lo) + 0 * (ca.sum1(x_hi) + ca.sum1(par))],
                       IN, OUT)


def with_status(source: str) -> str:
    return source + f"\nCASADI_SYMBOL_EXPORT casadi_int {STATUS_SYMBOL}[3] = {{1, 2, 0}};\n"


class Bound:
    """A toy step bound to its arrays through ``step_call.warm_call``, as ``FusedStep`` binds them."""

    def __init__(self, ns: int) -> None:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv(compiled.POLICY_ENV, "wait")
            fn, so = compiled.load("toy_step", {"ns": ns, "test": "test_step_call"}, [step_call.__name__],
                                   lambda: toy(ns), with_status)
            assert step_call.module() is not None, "the extension must build where the suite runs"
        self.fn, self.so = fn, so
        self.S = np.arange(ns, dtype=float)
        self.step = np.zeros(STEP["turns"].stop)
        self.ref, self.w_prev = np.zeros(NX + NU), np.zeros(NW)
        self.lam_x0, self.lam_g0, self.par = np.arange(NW, dtype=float), np.zeros(NG), np.zeros(PAR["clf_on"].stop)
        self.x_lo, self.x_hi = np.linspace(-1, 1, NX) + 0.25, np.ones(NX)
        self.out = {name: np.zeros(fn.nnz_out(i)) for i, name in enumerate(OUT)}
        ins = (self.S, self.step, self.ref, self.w_prev, self.lam_x0, self.lam_g0, self.par, self.x_lo, self.x_hi)
        self.cells = (ctypes.c_longlong * 3).in_dll(ctypes.CDLL(str(so)), STATUS_SYMBOL)
        self.call = step_call.warm_call(fn, so, "toy_step", ctypes.addressof(self.cells), ins,
                                        tuple(self.out[n] for n in OUT),
                                        (N, ns, NW, NG), tuple(STEP[f].start for f in ("x_i", "u_i", "x_A",
                                                                                      "xdot_ref", "turns")), self)
        assert self.call is not None


@pytest.fixture(scope="module", params=[3, 0], ids=["law", "no law"])
def bound(request):
    return Bound(request.param)


def tables(rows: int = 9, seed: int = 0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(rows, 3)), rng.normal(size=(rows, 2)), rng.normal(size=(rows, 3))


@pytest.mark.timeout(120)
def test_the_call_copies_every_input_and_commits_the_state(bound):
    x_ref, u_ref, xdot_ref = tables()
    X_plan, U_plan = np.arange(NX, dtype=float).reshape(N + 1, 3), -np.arange(NU, dtype=float).reshape(N, 2)
    x_i, u_i, x_A = np.array([0.1, 0.2, 0.3]), np.array([0.4, 0.5]), np.array([0.6, 0.7, 0.8])
    S0, lam0 = bound.S.copy(), bound.lam_x0.copy()
    k = 4
    w = np.full(NW, np.nan)
    code, iterations, qp_failures, solve_ms, finite = bound.call(k, x_i, u_i, x_A, x_ref, u_ref, xdot_ref,
                                                                 X_plan, U_plan, w)
    assert (code, iterations, qp_failures) == (1, 2, 0) and finite and solve_ms >= 0.0
    np.testing.assert_array_equal(w, np.concatenate([X_plan.ravel(), U_plan.ravel(), [0.0]]))
    step = bound.out["clf"]
    want = np.zeros(STEP["turns"].stop)
    want[STEP["x_i"]] = x_i
    if bound.S.size:  # the law's inputs go in only for a planner with a law
        want[STEP["u_i"]], want[STEP["x_A"]], want[STEP["xdot_ref"]] = u_i, x_A, xdot_ref[k]
    want[STEP["turns"]] = _turns(x_i[2], x_ref[k, 2])
    np.testing.assert_array_equal(step, want)
    np.testing.assert_array_equal(bound.out["lam_g"], np.concatenate([x_ref[k : k + N + 1].ravel(),
                                                                      u_ref[k : k + N].ravel()]))
    np.testing.assert_array_equal(bound.S, S0 + 1)  # committed: the state moved on
    assert bound.out["clipped"][0] == bound.x_lo.sum()  # the bounds are read in place
    np.testing.assert_array_equal(bound.lam_x0, lam0)  # the multipliers wait for adopt()
    bound.call.adopt()
    np.testing.assert_array_equal(bound.lam_x0, lam0 + 1)
    np.testing.assert_array_equal(bound.lam_g0, bound.out["lam_g"])


@pytest.mark.timeout(120)
def test_strided_views_are_read_as_their_values_and_the_status_is_read_each_call(bound):
    x_ref, u_ref, xdot_ref = tables(12, seed=1)
    X_plan = np.asfortranarray(np.random.default_rng(2).normal(size=(N + 1, 3)))  # not C-contiguous
    U_plan = np.random.default_rng(3).normal(size=(N, 4))[:, ::2]  # strided columns
    w = np.empty(NW)
    bound.cells[0], bound.cells[1], bound.cells[2] = 2, 7, 1
    try:
        r = bound.call(6, x_ref[6], np.zeros(2), np.zeros(3), np.asfortranarray(x_ref), u_ref, xdot_ref,
                       X_plan, U_plan, w)
    finally:
        bound.cells[0], bound.cells[1], bound.cells[2] = 1, 2, 0
    assert r[:3] == (2, 7, 1)
    np.testing.assert_array_equal(w[:NX], X_plan.ravel())
    np.testing.assert_array_equal(w[NX : NX + NU], U_plan.ravel())


@pytest.mark.timeout(120)
@pytest.mark.parametrize("phi, heading", [
    (math.pi, 0.0),  # (φ − ψ)/2π exactly 0.5: a tie, rounded to the even 0
    (-math.pi, 0.0),  # −0.5: rounds to 0, and the turns are +0.0 as Python's int 0 gives, not −0.0
    (3 * math.pi, 0.0), (-3 * math.pi, 0.0), (5 * math.pi, 0.0),
    (6.4, 0.1), (-12.9, 0.3), (0.0, -0.0), (1e6, -2.0), (-0.3, 0.0),
])
def test_the_turns_are_pythons_bit_for_bit(bound, phi, heading):
    x_ref, u_ref, xdot_ref = tables()
    x_ref[0, 2] = heading
    bound.call(0, np.array([0.0, 0.0, phi]), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref,
               np.zeros((N + 1, 3)), np.zeros((N, 2)), np.empty(NW))
    got = bound.out["clf"][STEP["turns"]]
    assert got.tobytes() == np.array([_turns(phi, heading)]).tobytes()


@pytest.mark.timeout(120)
def test_what_python_refuses_the_call_refuses(bound):
    x_ref, u_ref, xdot_ref = tables()
    plan = (np.zeros((N + 1, 3)), np.zeros((N, 2)))
    for bad in (math.nan, math.inf):
        with pytest.raises(Exception) as python:
            _turns(bad, 0.0)
        with pytest.raises(python.type):
            bound.call(0, np.array([0.0, 0.0, bad]), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref, *plan,
                       np.empty(NW))
    with pytest.raises(ValueError, match="x_ref: rows 8..11"):  # past the table's end
        bound.call(8, np.zeros(3), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref, *plan, np.empty(NW))
    with pytest.raises(ValueError, match="x_i"):
        bound.call(0, np.zeros(2), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref, *plan, np.empty(NW))
    with pytest.raises(ValueError, match="w_out"):
        bound.call(0, np.zeros(3), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref, *plan, np.empty(NW - 1))
    with pytest.raises(ValueError, match="X_plan"):
        bound.call(0, np.zeros(3), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref, np.zeros((N + 1, 3), np.float32),
                   plan[1], np.empty(NW))


@pytest.mark.timeout(120)
def test_a_non_finite_plan_is_reported_not_finite(bound):
    x_ref, u_ref, xdot_ref = tables()
    X_plan = np.zeros((N + 1, 3))
    for bad in (math.nan, math.inf, 1e300):  # 1e300² overflows, as w @ w does
        X_plan[1, 1] = bad
        r = bound.call(0, np.zeros(3), np.zeros(2), np.zeros(3), x_ref, u_ref, xdot_ref, X_plan, np.zeros((N, 2)),
                       np.empty(NW))
        assert r[4] is False and not math.isfinite(X_plan.ravel() @ X_plan.ravel())
