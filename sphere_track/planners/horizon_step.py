"""One warm receding-horizon step as one compiled function: the adaptive law, the NLP's
parameters, bounds and shifted guess, and the SQP solve (issue #13: the step's median).

What a step computes in Python (``AdaptivePlanner.step`` → ``RecedingHorizon.plan`` →
``TrackingNLP.solve``), once the previous solve succeeded:

1. the reference window with its heading aligned to the robot's (``align_heading``);
2. for AN-MPC / VAN-MPC the law of Algorithms 1–2 (``adaptive_law.law_function``: eq. 18–30),
   giving Δû and the CLF's E_e, E_r, ẋ̂_[−1] (eq. 27);
3. the parameter vector of eq. 24, the input box 16d (shifted by Δû, within the physical limits
   when that robust option is on), and the guess: the last plan shifted one stage, translated to
   start at the measured pose, its inputs clipped into the box;
4. the SQP (sqpmethod + qrqp) from that guess and the shifted multipliers.

Here those are one CasADi MX function, generated as C with the solver inside it, into the same
library as the NLP's compiled solver (``TrackingNLP``: one compile gives both, their shared code
once), keyed by the NLP's, the law's and the bounds' constants. A step then copies five small
arrays in, makes one call and copies the state out, where the three-level path above took about
0.15 ms of Python; the copies themselves are done in C where our small extension builds
(``step_call.py``), otherwise in Python through CasADi's buffer. The arithmetic is the same, operation for operation (the same
sums, the same min/max, the heading's multiple of 2π computed by the caller as before), so the
iterates are the same bits as the Python path's (tests/test_horizon_step.py).

Only the warm step is fused. The first step (no plan yet), a step after a failed solve, and the
handling of a failure itself (IPOPT's re-solve, the fallback plan) stay in Python: when the fused
solve does not succeed, the caller runs the same step through the Python path, whose fast solver
then fails identically and hands the problem to IPOPT. ``planner.solver.compiled: false`` (or a
library not compiled yet) leaves every step to the Python path.

The Python path is kept as it was on purpose: it is the interpreted peer (``compiled: false``)
the fused path is checked against, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from sphere_track.planners.adaptive_law import slices
from sphere_track.planners.mpc import _turns, input_box

SOURCES = ("sphere_track.planners.horizon_step", "sphere_track.planners.mpc", "sphere_track.planners.solvers",
           "sphere_track.planners.adaptive", "sphere_track.planners.adaptive_law", "sphere_track.planners.rbfnn",
           "sphere_track.model.kinematics")

# the per-step scalars and small vectors, in the order of the "step" input
STEP_FIELDS = (("x_i", 3), ("u_i", 2), ("x_A", 3), ("xdot_ref", 3), ("turns", 1))
STEP = slices(STEP_FIELDS)
# the planner's numbers that are not code (set once per planner, the "par" input): 16d's bounds,
# the physical command box, Δû and ξ of a planner without a law, Δû's plausible set of the law
# (du_bounds), and whether 16g is on. As inputs they need no new library when a calibration or
# an ablation varies them.
PAR_FIELDS = (("u_min", 2), ("u_max", 2), ("box_lo", 2), ("box_hi", 2), ("du", 2), ("xi", 1), ("du_lo", 2),
              ("du_hi", 2), ("clf_on", 1))
PAR = slices(PAR_FIELDS)


@dataclass(frozen=True)
class StepLaw:
    """The adaptive part of a fused step: the law's SX function and its layout."""

    fn: ca.Function
    layout: object  # adaptive_law.LawLayout


def step_function(nlp, solver: ca.Function, law: StepLaw | None) -> ca.Function:
    """The MX function of one warm step around ``nlp`` (a ``TrackingNLP``) solved by ``solver``
    (its sqpmethod nlpsol, symbolic, so that it is generated into the same C file).

    Inputs: ``S`` the law's state (empty without a law), ``step`` (STEP_FIELDS), ``ref`` the raw
    reference window [x_ref (N+1)×3 row-major, u_ref N×2], ``w_prev`` the last plan (the NLP's
    decision vector), ``lam_x0``, ``lam_g0`` (already shifted), ``par`` (PAR_FIELDS), ``x_lo``,
    ``x_hi`` (16c's bounds on the poses, tiled). Outputs: ``w``, ``lam_x``, ``lam_g`` (shifted:
    the next solve's guess, as ``TrackingNLP._shift_multipliers`` shifts them), ``S_new``,
    ``clf`` (E_e, E_r, ẋ̂_[−1], ẋ_ref: the CLF's parameters, for a failed solve's re-run) and
    ``clipped`` (the law's clip events)."""
    N = nlp.horizon
    nX, nU = 3 * (N + 1), 2 * N
    nw, ng = nlp._w0.size, nlp._lbg.size
    ns = law.layout.n_state if law is not None else 0
    st = STEP
    S = ca.MX.sym("S", ns)
    step = ca.MX.sym("step", st["turns"].stop)
    ref = ca.MX.sym("ref", nX + nU)
    w_prev = ca.MX.sym("w_prev", nw)
    lam_x0, lam_g0 = ca.MX.sym("lam_x0", nw), ca.MX.sym("lam_g0", ng)
    par = ca.MX.sym("par", PAR["clf_on"].stop)
    x_lo, x_hi = ca.MX.sym("x_lo", nX), ca.MX.sym("x_hi", nX)
    x0, turns = step[st["x_i"]], step[st["turns"]]

    # 1. the heading aligned (align_heading: the heading column plus the caller's 2π·round(...))
    x_ref = ca.vertcat(*[ref[i] + turns if i % 3 == 2 else ref[i] for i in range(nX)])
    u_ref = ref[nX:]
    # the last plan shifted one stage, tails held (RecedingHorizon._shifted(1))
    X_prev, U_prev = w_prev[:nX], w_prev[nX : nX + nU]
    Xs = X_prev[[3 * min(i + 1, N) + c for i in range(N + 1) for c in range(3)]]
    Us = U_prev[[2 * min(i + 1, N - 1) + c for i in range(N) for c in range(2)]]

    # 2. the law (AdaptivePlanner.step): x(1|k−1), u(0|k−1), u(1|k−1) from the last plan
    if law is not None:
        z = ca.vertcat(S, step[st["x_A"]], x0, X_prev[3:6], step[st["u_i"]], U_prev[0:2],
                       U_prev[2:4] if N > 1 else U_prev[0:2], x_ref[0:3], step[st["xdot_ref"]],
                       par[PAR["du_lo"]], par[PAR["du_hi"]])
        y = law.fn(z)
        out = law.layout.outputs
        S_new, du_hat = y[:ns], y[law.layout.state["du"]]
        clf = ca.vertcat(y[out["E_e"]], y[out["E_r"]], y[out["xdot_prev"]], step[st["xdot_ref"]])
        clipped = y[out["clipped"]]
    else:
        S_new, du_hat = S, par[PAR["du"]]
        clf, clipped = ca.MX.zeros(12), ca.MX.zeros(1)
    xi = par[PAR["xi"]]

    # 3. eq. 24's parameters, the box 16d (TrackingNLP.input_box) and the guess (TrackingNLP.solve)
    p = ca.vertcat(x0, x_ref, u_ref, du_hat, xi, clf, par[PAR["clf_on"]])
    box = (par[PAR["box_lo"]], par[PAR["box_hi"]]) if nlp._command_box is not None else None
    lo, hi = input_box(par[PAR["u_min"]], par[PAR["u_max"]], du_hat, xi, box)
    Xg = Xs + ca.repmat(x0 - Xs[0:3], N + 1, 1)
    Ug = ca.fmin(ca.fmax(Us, ca.repmat(lo, N, 1)), ca.repmat(hi, N, 1))
    lbx = ca.vertcat(x_lo, ca.repmat(lo, N, 1), ca.DM(nlp._lbx[-1:]))
    ubx = ca.vertcat(x_hi, ca.repmat(hi, N, 1), ca.DM(nlp._ubx[-1:]))
    w0 = ca.vertcat(Xg, Ug, ca.MX.zeros(1))

    # 4. the solve, and its multipliers shifted one stage for the next (TrackingNLP._shift_multipliers)
    sol = solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=ca.DM(nlp._lbg), ubg=ca.DM(nlp._ubg),
                 lam_x0=lam_x0, lam_g0=lam_g0)
    ix, ig = nlp._dual_shift
    return ca.Function("horizon_step", [S, step, ref, w_prev, lam_x0, lam_g0, par, x_lo, x_hi],
                       [sol["x"], sol["lam_x"][ix.tolist()], sol["lam_g"][ig.tolist()], S_new, clf, clipped],
                       IN, OUT)


IN = ("S", "step", "ref", "w_prev", "lam_x0", "lam_g0", "par", "x_lo", "x_hi")
OUT = ("w", "lam_x", "lam_g", "S_new", "clf", "clipped")


def step_key(nlp, law_key: dict | None) -> dict:
    """Every constant a fused step holds besides its sources: the NLP's (``TrackingNLP.solver_key``),
    whether there is a command box, and the law's own key (the numbers are inputs: PAR_FIELDS)."""
    return {"nlp": nlp.solver_key(), "command_box": nlp._command_box is not None, "law": law_key}


def step_par(nlp, du, xi: float, law, clf_on: bool) -> np.ndarray:
    """The ``par`` input of a planner's fused step (PAR_FIELDS)."""
    s, box = nlp.s, nlp._command_box
    par = np.zeros(PAR["clf_on"].stop)
    par[PAR["u_min"]], par[PAR["u_max"]] = s.u_min, s.u_max
    if box is not None:
        par[PAR["box_lo"]], par[PAR["box_hi"]] = box
    par[PAR["du"]], par[PAR["xi"]] = du, xi
    if law is not None:
        par[PAR["du_lo"]], par[PAR["du_hi"]] = law.du_box
    par[PAR["clf_on"]] = 1.0 if clf_on else 0.0
    return par


class WarmStep(NamedTuple):
    """What a fused step gives back: the plan (fresh arrays), the solver's report and the law's
    clip events; ``clf`` holds the CLF's parameters (a view, valid until the next call)."""

    X: np.ndarray
    U: np.ndarray
    ok: bool
    iterations: int
    status: str
    solve_ms: float
    slack: float
    clipped: int
    clf: np.ndarray


class FusedStep:
    """A compiled ``step_function`` bound once to preallocated arrays: the law's state (read in
    place: ``S`` is bound to the law's own buffer), the NLP's shifted multipliers (its own
    arrays), and the step's inputs and outputs. A call is one C call (``step_call.py``: the copies
    in, the compiled function, the status, the law's state committed) where the extension can be
    built; otherwise the same copies in Python through CasADi's buffer, with (N+1, 3) and (N, 2)
    views of the blocks a step fills, so that each block is one copy."""

    def __init__(self, fn: ca.Function, library, nlp, spec: "StepSpec") -> None:
        import time

        from sphere_track.planners import step_call
        from sphere_track.planners.solvers import CompiledSqpStatus

        self._clock, self._turns = time.perf_counter, _turns
        law = spec.law
        self._fn, self._nlp, self._law = fn, nlp, law
        self._accepts = nlp.s.solver.accepts
        # one library, one exported status array: the NLP's reader when it has one of this library
        self._status = nlp._status if nlp._status is not None else CompiledSqpStatus(str(library))
        N = nlp.horizon
        nX, nU = 3 * (N + 1), 2 * N
        self._N, self._nX, self._nU, self._nw = N, nX, nU, nlp._w0.size
        st = STEP
        self._step = np.zeros(st["turns"].stop)
        self._ref = np.zeros(nX + nU)
        self._w_prev = np.zeros(nlp._w0.size)
        # the blocks a step writes, as views shaped like what is copied in
        self._x_i = self._step[st["x_i"]]
        self._t = st["turns"].start
        self._ref_X, self._ref_U = self._ref[:nX].reshape(N + 1, 3), self._ref[nX:].reshape(N, 2)
        self._prev_X, self._prev_U = self._w_prev[:nX].reshape(N + 1, 3), self._w_prev[nX : nX + nU].reshape(N, 2)
        ns = fn.size1_in(0)
        self._ns = ns
        self._out = {name: np.zeros(fn.size1_out(i)) for i, name in enumerate(OUT)}
        self._w, self._S_new, self._clf, self._clipped = (self._out[k] for k in ("w", "S_new", "clf", "clipped"))
        self._par = spec.par(nlp)
        bound = {"S": law.state_buffer() if ns else np.zeros(0), "step": self._step, "ref": self._ref,
                 "w_prev": self._w_prev, "lam_x0": nlp._lam_x0, "lam_g0": nlp._lam_g0, "par": self._par,
                 "x_lo": nlp._lbx[:nX], "x_hi": nlp._ubx[:nX]}  # 16c's bounds: the NLP's own arrays
        self._c = step_call.warm_call(
            fn, library, "horizon_step", self._status.address, tuple(bound[name] for name in IN),
            tuple(self._out[name] for name in OUT), (N, ns, nlp._w0.size, nlp._lbg.size),
            tuple(st[f].start for f in ("x_i", "u_i", "x_A", "xdot_ref", "turns")), self)
        self._decode = self._status.decode
        if self._c is not None:
            return
        self._buf, self._eval = fn.buffer()  # the buffer must outlive every call: an attribute
        for name, arr in bound.items():
            if arr.size:
                self._buf.set_arg(IN.index(name), memoryview(arr))
        for i, name in enumerate(OUT):
            if self._out[name].size:
                self._buf.set_res(i, memoryview(self._out[name]))

    def __call__(self, rh, k: int, x_i: np.ndarray, u_i: np.ndarray | None = None,
                 x_A: np.ndarray | None = None) -> WarmStep:
        """One warm step of ``rh`` (a RecedingHorizon whose last solve succeeded) at step ``k``
        from pose ``x_i``; for a planner with a law also u_i and x_A (the pose of the last step).
        The law's state moves on whatever the solve gives; the multipliers and the plan are the
        caller's to adopt (``RecedingHorizon.plan_fused``)."""
        table = rh.table
        table._ensure(k + self._N + 1)  # the window and ẋ_ref(k) are in the table
        if self._c is not None:
            w = np.empty(self._nw)
            code, iterations, qp_failures, solve_ms, finite = self._c(
                k, x_i, u_i, x_A, table.x_ref, table.u_ref, table.xdot_ref, rh.X_plan, rh.U_plan, w)
            converged, status = self._decode(code, qp_failures)
        else:
            x_ref, u_ref = table.window(k)
            turns = self._turns(float(x_i[2]), float(x_ref[0, 2]))
            if self._ns:  # the whole step input in one copy (STEP_FIELDS' order)
                self._step[:] = np.concatenate((x_i, u_i, x_A, table.xdot_ref[k], (turns,)))
            else:
                self._x_i[:] = x_i
                self._step[self._t] = turns
            self._ref_X[:] = x_ref
            self._ref_U[:] = u_ref
            self._prev_X[:] = rh.X_plan
            self._prev_U[:] = rh.U_plan
            t0 = self._clock()
            self._eval()
            solve_ms = 1e3 * (self._clock() - t0)
            converged, iterations, status = self._status()
            w = self._w.copy()
            finite = math.isfinite(w @ w)  # NaN/inf anywhere: non-finite
            if self._ns:
                self._law.commit(self._S_new)
        ok = finite and self._accepts(converged, status)
        nX = self._nX
        return WarmStep(w[:nX].reshape(self._N + 1, 3), w[nX : nX + self._nU].reshape(self._N, 2), ok, iterations,
                        status, solve_ms, float(w[-1]), int(self._clipped[0]) if self._ns else 0, self._clf)

    def adopt_multipliers(self) -> None:
        """The last call's multipliers, shifted, as the NLP's guess for its next solve."""
        if self._c is not None:
            self._c.adopt()
            return
        np.copyto(self._nlp._lam_x0, self._out["lam_x"])
        np.copyto(self._nlp._lam_g0, self._out["lam_g"])


@dataclass(frozen=True)
class StepSpec:
    """What a planner's fused step holds besides its NLP: Δû and ξ of a planner without a law
    (the oracle's true Δu; zeros for MPC), or its ``AdaptiveLaw`` and whether 16g is on."""

    du: np.ndarray
    xi: float = 0.0
    law: object = None  # adaptive_law.AdaptiveLaw
    clf_on: bool = False

    def key(self, nlp) -> dict:
        return step_key(nlp, None if self.law is None else self.law.key)

    def par(self, nlp) -> np.ndarray:
        return step_par(nlp, self.du, self.xi, self.law, self.clf_on)

    def function(self, nlp, solver: ca.Function) -> ca.Function:
        law = None if self.law is None else StepLaw(*self.law.sx_function())
        return step_function(nlp, solver, law)
