"""The instruction planner's NLP (paper eq. 24 with 16a–16g) and the plain MPC planner.

One direct-multiple-shooting NLP serves every planner: plain MPC (Δû = 0), AN-MPC / VAN-MPC
(Δû from the RBFNN, optional CLF constraint 16g) and the oracle (the true Δu of the artificial
module). It is built ONCE per planner with CasADi SX and solved every 0.1 s with new parameters
and a shifted primal-dual warm start, by the solver named in ``planner.solver`` (default
sqpmethod; IPOPT, the paper's, as its backup and as an option; see planners/solvers.py).

Model used in 16a (eq. 17 with an input-dependent compensation):
    ẋ = f̂(x, u) − f̂ᵤ′(x, u) Δu(u),   Δu(u) = Δû + [ξ·v, 0]
ξ = 0 for MPC / AN-MPC / VAN-MPC; the oracle sets ξ = xi_v and Δû = [0, dq_r], which is exactly
what the artificial module does to a command ([v_d − ξ v_d, q_rd − dq_r]).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable, Mapping

import casadi as ca
import numpy as np

from sphere_track.interfaces import Observation, PlannerOutput, SolverStats
from sphere_track.model.kinematics import f_adaptive
from sphere_track.planners.reference_table import ReferenceTable
from sphere_track.planners.solvers import SolverSettings, nlpsol_options
from sphere_track.trajectories import Trajectory

# H_clf builder: (f0, E_e, E_r, xdot_prev, xdot_ref) -> scalar CasADi expression (eq. 27).
ClfBuilder = Callable[[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX], ca.SX]


@dataclass(frozen=True)
class MPCSettings:
    """The settings every planner shares (conf/planner/shared/mpc.yaml)."""

    dt_s: float
    horizon: int
    Q: np.ndarray  # (3,) diagonal of Q
    R: np.ndarray  # (2,) diagonal of R
    x_min: np.ndarray  # (3,) state bounds 16c
    x_max: np.ndarray
    u_min: np.ndarray  # (2,) bounds 16d on the effective input u − Δu
    u_max: np.ndarray
    substeps: int  # RK4 steps per dt_s interval
    solver: SolverSettings  # which nlpsol plugin and its tolerances (planners/solvers.py)

    @staticmethod
    def from_cfg(cfg: Mapping) -> "MPCSettings":
        arr = lambda key: np.asarray(cfg[key], dtype=float)  # noqa: E731
        return MPCSettings(
            dt_s=float(cfg["dt_s"]),
            horizon=int(cfg["horizon"]),
            Q=arr("Q"),
            R=arr("R"),
            x_min=arr("x_min"),
            x_max=arr("x_max"),
            u_min=arr("u_min"),
            u_max=arr("u_max"),
            substeps=int(cfg["substeps"]),
            solver=SolverSettings.from_cfg(cfg["solver"]),
        )


@dataclass
class ClfTerms:
    """Numeric parameters of H_clf (eq. 27) for one solve."""

    E_e: np.ndarray  # (3,) x_i − x(1|k−1)
    E_r: np.ndarray  # (3,) x_i − x_ref(k)
    xdot_prev: np.ndarray  # (3,) ẋ̂_[−1] = ẋ(1|k−1)
    xdot_ref: np.ndarray  # (3,) ẋ_ref(k)
    enabled: bool = True


@dataclass
class NLPSolution:
    X: np.ndarray  # (N+1, 3)
    U: np.ndarray  # (N, 2)
    slack: float
    stats: SolverStats


def rk4_step(f: Callable, x, u, h: float, substeps: int):
    """Integrate ẋ = f(x, u) over substeps·h with classic RK4 (u held constant)."""
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + h / 2 * k1, u)
        k3 = f(x + h / 2 * k2, u)
        k4 = f(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


class TrackingNLP:
    """Eq. 24 s.t. 16a–16d (+16g when a CLF builder is given), direct multiple shooting.

    Decision variables w = [X(0..N), U(0..N−1), s]: s ≥ 0 is the CLF slack, penalised linearly
    (an exact penalty: s = 0 whenever the CLF can hold) with weight ``clf_slack_weight``.
    Parameters p = [x_k, x_ref window, u_ref window, Δû, ξ, E_e, E_r, ẋ̂_[−1], ẋ_ref, clf_on].

    A solve touches no CasADi symbol and converts nothing: the parameter vector, the bounds and
    the warm start are slices of preallocated arrays, filled in place, which the solver reads
    (and writes its result into) through a FunctionBuffer bound once at build time.
    The multipliers of the last solve, shifted one stage like the primal guess, warm-start the
    next (an SQP then starts next to the active set it ends on).
    """

    def __init__(
        self,
        s: MPCSettings,
        R_sphere: float,
        clf: ClfBuilder | None = None,
        clf_slack_weight: float = 0.0,
        command_box: tuple[np.ndarray, np.ndarray] | None = None,
        clf_key: object = None,
        step=None,
    ) -> None:
        """``clf_key`` describes what ``clf`` builds (its constants), for the compiled solver's cache
        key; a CLF without one is never compiled. ``step`` (a ``horizon_step.StepSpec``): the
        compiled library also holds the planner's fused warm step, then :attr:`fused`."""
        self.s = s
        self._R_sphere = float(R_sphere)
        self._clf = clf
        self._clf_slack_weight = float(clf_slack_weight)
        # the robot's physical limits on the command itself (robust option of the adaptive
        # planners): intersected with 16d's shifted box, None = 16d alone (the paper)
        self._command_box = None if command_box is None else tuple(np.asarray(b, dtype=float) for b in command_box)
        N = s.horizon
        self._N = N
        self._has_clf = clf is not None
        self.clf_key = clf_key
        self._graph: dict | None = None  # the symbolic NLP, built only when something needs it
        n_eq = 3 * (N + 1)
        n_g = n_eq + (1 if clf is not None else 0)
        self._nX = 3 * (N + 1)
        self._nU = 2 * N
        nw = self._nX + self._nU + 1
        # p's layout, as slices of one preallocated vector
        o = 0
        self._sl: dict[str, slice] = {}
        for name, n in (("x0", 3), ("x_ref", 3 * (N + 1)), ("u_ref", 2 * N), ("du", 2), ("xi", 1),
                        ("E_e", 3), ("E_r", 3), ("xdot_prev", 3), ("xdot_ref", 3), ("clf_on", 1)):
            self._sl[name] = slice(o, o + n)
            o += n
        self._p = np.zeros(o)
        self._lbg = np.zeros(n_g)
        self._ubg = np.zeros(n_g)
        if clf is not None:
            self._ubg[-1] = np.inf
        # state bounds never change; the input box moves with Δû, ξ (filled per solve)
        self._lbx = np.concatenate([np.tile(s.x_min, N + 1), np.zeros(self._nU), [0.0]])
        self._ubx = np.concatenate([np.tile(s.x_max, N + 1), np.zeros(self._nU), [np.inf]])
        self._w0 = np.zeros(nw)
        self._lam_x0 = np.zeros(nw)
        self._lam_g0 = np.zeros(n_g)
        # views of the input-box and input-guess blocks, written in place every solve
        iu = slice(self._nX, self._nX + self._nU)
        self._iu = iu
        self._lbx_U, self._ubx_U = self._lbx[iu].reshape(N, 2), self._ubx[iu].reshape(N, 2)
        self._w0_U = self._w0[iu].reshape(N, 2)
        # solver outputs land here (zero-copy path below)
        self._out = {"x": np.zeros(nw), "f": np.zeros(1), "g": np.zeros(n_g),
                     "lam_x": np.zeros(nw), "lam_g": np.zeros(n_g), "lam_p": np.zeros(o)}
        self._dual_shift = self._shift_maps()
        self._status = None  # the compiled solver's exit status reader (None: interpreted)
        self.fused = None  # the fused warm step (planners/horizon_step.py), when compiled with one
        self._solver = (self._compiled_solver(clf_key, step) if s.solver.compiled and s.solver.name == "sqpmethod"
                        else None)
        if self._solver is None:
            self._solver = ca.nlpsol("tracking_nlp", s.solver.name, self._nlp(), nlpsol_options(s.solver))
        # A fast solver that fails (an SQP far from its last active set: a robot far off the
        # path) hands the same problem to IPOPT before the receding horizon falls back to the
        # old plan; built on the first failure (~0.1 s), nothing while the fast one succeeds.
        self._backup = None
        self._bind_buffers()
        self._predict = None

    def _nlp(self) -> dict:
        """The symbolic NLP {x, p, f, g} of eq. 24 s.t. 16a–16d (+16g), and the one-interval
        integrator the fallbacks use; built once, on first use."""
        if self._graph is not None:
            return self._graph["nlp"]
        s, N, clf = self.s, self._N, self._clf
        X = ca.SX.sym("X", 3, N + 1)
        U = ca.SX.sym("U", 2, N)
        slack = ca.SX.sym("s")
        x0 = ca.SX.sym("x0", 3)
        x_ref = ca.SX.sym("x_ref", 3, N + 1)
        u_ref = ca.SX.sym("u_ref", 2, N)
        du = ca.SX.sym("du_hat", 2)
        xi = ca.SX.sym("xi")
        E_e, E_r = ca.SX.sym("E_e", 3), ca.SX.sym("E_r", 3)
        xdot_prev, xdot_ref = ca.SX.sym("xdot_prev", 3), ca.SX.sym("xdot_ref", 3)
        clf_on = ca.SX.sym("clf_on")
        R_sphere = self._R_sphere

        def du_of(u):  # Δu(u) = Δû + [ξ v, 0]
            return du + ca.vertcat(xi * u[0], 0)

        def f(x, u):  # 16a: the adaptive kinematics of eq. 17
            return f_adaptive(x, u, du_of(u), R_sphere)

        Qm, Rm = ca.diag(s.Q), ca.diag(s.R)
        J = 0
        g = [X[:, 0] - x0]  # 16b
        for i in range(N + 1):
            e = X[:, i] - x_ref[:, i]
            J += ca.mtimes([e.T, Qm, e])
        for i in range(N):
            eu = U[:, i] - du_of(U[:, i]) - u_ref[:, i]
            J += ca.mtimes([eu.T, Rm, eu])
            g.append(X[:, i + 1] - rk4_step(f, X[:, i], U[:, i], s.dt_s / s.substeps, s.substeps))
        if clf is not None:
            H = clf(f(X[:, 0], U[:, 0]), E_e, E_r, xdot_prev, xdot_ref)
            g.append(clf_on * H + slack)  # soft 16g: H_clf + s ≥ 0
            J += self._clf_slack_weight * slack
        else:
            J += slack  # keeps s pinned at its lower bound 0
        w = ca.vertcat(ca.vec(X), ca.vec(U), slack)
        p = ca.vertcat(
            x0, ca.vec(x_ref), ca.vec(u_ref), du, xi, E_e, E_r, xdot_prev, xdot_ref, clf_on
        )
        assert p.numel() == self._p.size, "parameter layout out of step with p"
        predict = ca.Function(
            "predict_one",
            [X[:, 0], U[:, 0], du, xi],
            [rk4_step(f, X[:, 0], U[:, 0], s.dt_s / s.substeps, s.substeps)],
        )
        self._graph = {"nlp": {"x": w, "p": p, "f": J, "g": ca.vertcat(*g)}, "predict": predict}
        return self._graph["nlp"]

    def _compiled_solver(self, clf_key: object, step=None):
        """sqpmethod + qrqp generated as one C function, compiled once per NLP (cache key: every
        setting and constant the NLP's expressions hold, and this module's source), or None.
        With ``step`` the library also holds the fused warm step (one compile for both), loaded
        into :attr:`fused`."""
        from sphere_track import compiled
        from sphere_track.planners import horizon_step
        from sphere_track.planners.solvers import CompiledSqpStatus, sqp_status_patch

        if self._has_clf and clf_key is None:
            return None
        s = self.s
        plain = dataclasses.replace(s.solver, jit=False)

        def generate():
            solver = ca.nlpsol("tracking_nlp", "sqpmethod", self._nlp(), nlpsol_options(plain))
            return solver if step is None else [solver, step.function(self, solver)]

        if step is None:
            key, sources = self.solver_key(), ("sphere_track.planners.mpc", "sphere_track.planners.solvers",
                                               "sphere_track.planners.adaptive", "sphere_track.model.kinematics")
        else:
            key, sources = {"fused": step.key(self)}, horizon_step.SOURCES
        got = compiled.load("tracking_nlp", key, sources, generate, patch=sqp_status_patch)
        if got is None:
            return None
        fn, library = got
        self._status = CompiledSqpStatus(str(library))
        if step is not None:
            fused = compiled.sibling("horizon_step", library)
            self.fused = None if fused is None else horizon_step.FusedStep(fused, library, self, step)
        return fn

    def solver_key(self) -> dict:
        """Every setting and constant the NLP's expressions hold: the compiled solver's cache key
        (and part of the fused step's, planners/horizon_step.py)."""
        s = self.s
        return {"N": s.horizon, "dt_s": s.dt_s, "substeps": s.substeps, "Q": list(map(float, s.Q)),
                "R": list(map(float, s.R)), "R_sphere": self._R_sphere, "clf": self.clf_key,
                "clf_slack_weight": self._clf_slack_weight if self._has_clf else None,
                "solver": {"max_iter": s.solver.sqp_iterations, "tol": s.solver.tol, "qpsol": s.solver.qpsol}}

    def _backup_solver(self):
        if self._backup is None:
            backup = dataclasses.replace(self.s.solver, name="ipopt", jit=False)
            self._backup = ca.nlpsol("tracking_nlp_backup", "ipopt", self._nlp(), nlpsol_options(backup))
        return self._backup

    @property
    def horizon(self) -> int:
        return self._N

    def reset(self) -> None:
        """Forget the multipliers of the last solve (a new run starts cold)."""
        self._lam_x0[:] = 0.0
        self._lam_g0[:] = 0.0

    def input_box(self, du_hat: np.ndarray, xi: float) -> tuple[np.ndarray, np.ndarray]:
        """16d's box on u for this Δû and ξ (:func:`input_box`)."""
        return input_box(self.s.u_min, self.s.u_max, du_hat, xi, self._command_box)

    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        u_ref: np.ndarray,
        du_hat: np.ndarray,
        xi: float,
        clf_terms: ClfTerms | None,
        X_guess: np.ndarray,
        U_guess: np.ndarray,
    ) -> NLPSolution:
        N, sl, p = self._N, self._sl, self._p
        p[sl["x0"]] = x0
        p[sl["x_ref"]] = x_ref.reshape(-1)  # row-major (N+1,3) == column-major (3,N+1)
        p[sl["u_ref"]] = u_ref.reshape(-1)
        p[sl["du"]] = du_hat
        p[sl["xi"]] = xi
        if clf_terms is not None:
            p[sl["E_e"]], p[sl["E_r"]] = clf_terms.E_e, clf_terms.E_r
            p[sl["xdot_prev"]], p[sl["xdot_ref"]] = clf_terms.xdot_prev, clf_terms.xdot_ref
        else:
            p[sl["E_e"].start : sl["xdot_ref"].stop] = 0.0
        p[sl["clf_on"]] = 1.0 if (clf_terms is not None and clf_terms.enabled and self._has_clf) else 0.0
        u_lo, u_hi = self.input_box(du_hat, xi)
        lbx, ubx, w0 = self._lbx, self._ubx, self._w0
        self._lbx_U[:] = u_lo
        self._ubx_U[:] = u_hi
        w0[: self._nX] = X_guess.reshape(-1)
        np.minimum(np.maximum(U_guess, u_lo), u_hi, out=self._w0_U)  # np.clip's result (u_lo <= u_hi), without its wrapper
        w0[-1] = 0.0
        t0 = time.perf_counter()
        self._eval()  # reads the arrays above, writes self._out: no conversion, no dict
        if self._status is not None:
            converged, iterations, status = self._status()
        else:
            st = self._buf.stats()
            converged, iterations = bool(st.get("success", False)), int(st.get("iter_count", 0))
            status = str(st.get("return_status", "unknown"))
        success = self.s.solver.accepts(converged, status)
        sol = self._out
        w = sol["x"].copy()
        ok = success and math.isfinite(w.sum())  # one reduction: a NaN or inf anywhere makes the sum non-finite (|w| ≪ 1e300)
        if not ok and self.s.solver.name != "ipopt":
            backup = self._backup_solver()
            sol = backup(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
            st = backup.stats()
            w = _flat(sol["x"]).copy()
            ok = bool(st.get("success", False)) and bool(np.isfinite(w).all())
            iterations = int(st.get("iter_count", 0))
            status = f"ipopt after {self.s.solver.name} {status}: {st.get('return_status', 'unknown')}"
        solve_ms = 1e3 * (time.perf_counter() - t0)
        X = w[: self._nX].reshape(N + 1, 3)
        U = w[self._iu].reshape(N, 2)
        slack = float(w[-1])
        if ok and "lam_g" in sol:
            self._shift_multipliers(_flat(sol["lam_x"]), _flat(sol["lam_g"]))
        stats = SolverStats(
            status=status,
            success=ok,
            iterations=iterations,
            solve_ms=solve_ms,
            clf_slack=slack if self._has_clf else 0.0,
        )
        return NLPSolution(X=X, U=U, slack=slack, stats=stats)

    def _bind_buffers(self) -> None:
        """Point the solver's inputs and outputs at our arrays once (CasADi's FunctionBuffer):
        a solve then converts nothing between numpy and DM."""
        S = self._solver
        self._buf, self._eval = S.buffer()
        for name, arr in (("x0", self._w0), ("p", self._p), ("lbx", self._lbx), ("ubx", self._ubx),
                          ("lbg", self._lbg), ("ubg", self._ubg), ("lam_x0", self._lam_x0),
                          ("lam_g0", self._lam_g0)):
            self._buf.set_arg(S.index_in(name), memoryview(arr))
        for name, arr in self._out.items():
            self._buf.set_res(S.index_out(name), memoryview(arr))

    def _shift_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray) -> None:
        """Next solve's dual guess: stage i takes stage i+1's multipliers, the last stage keeps
        its own (the same shift the primal guess gets); one gather per vector through the index
        maps of ``_shift_maps``."""
        ix, ig = self._dual_shift
        np.take(lam_x, ix, out=self._lam_x0)
        np.take(lam_g, ig, out=self._lam_g0)

    def _shift_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Index maps of the dual shift: X stages and the dynamics' rows move up one stage (the
        last keeps its own), U stages likewise, the slack's and the CLF's entries stay."""
        nX, nU = self._nX, self._nU
        ix = np.arange(self._lam_x0.size)
        ix[0 : nX - 3] = np.arange(3, nX)
        ix[nX : nX + nU - 2] = np.arange(nX + 2, nX + nU)
        ig = np.arange(self._lam_g0.size)
        ig[0 : nX - 3] = np.arange(3, nX)
        return ix, ig

    def predict_one(self, x: np.ndarray, u: np.ndarray, du_hat: np.ndarray, xi: float) -> np.ndarray:
        """x(1|k) from x, u over one interval with the NLP's own integrator (used by fallbacks)."""
        if self._predict is None:
            self._nlp()
            self._predict = self._graph["predict"]
        return np.asarray(self._predict(x, u, du_hat, xi)).reshape(-1)


def input_box(u_min, u_max, du_hat, xi, command_box=None):
    """16d: the effective input u − Δu(u) stays in [u_min, u_max].

    With Δu(u) = Δû + [ξ v, 0] that is a box on u: v ∈ [(v_min + Δv̂), (v_max + Δv̂)]/(1 − ξ),
    q_r ∈ [q_min + Δq̂_r, q_max + Δq̂_r] (ξ = 0 gives the paper's 16d); with ``command_box``
    (lo, hi) within the physical limits too, never an empty box. Numbers or CasADi symbols (the
    fused step, planners/horizon_step.py: there ξ is an input, so the scale is always applied; a
    scale of exactly 1.0 changes no bit)."""
    symbolic = any(isinstance(v, (ca.SX, ca.MX)) for v in (u_min, du_hat, xi))
    lo, hi = u_min + du_hat, u_max + du_hat
    if symbolic or xi:  # (numbers: skipped for the planners without ξ)
        scale = ca.vertcat(1.0 / (1.0 - xi), 1.0) if symbolic else np.array([1.0 / (1.0 - xi), 1.0])
        lo, hi = lo * scale, hi * scale
    if command_box is not None:
        fmin, fmax = (ca.fmin, ca.fmax) if symbolic else (np.minimum, np.maximum)
        lo = fmin(fmax(lo, command_box[0]), command_box[1])
        hi = fmax(fmin(hi, command_box[1]), lo)
    return lo, hi


def _flat(v) -> np.ndarray:
    """A solver output as a flat float array (DM from CasADi, numpy from our bound buffers)."""
    return v.full().ravel() if isinstance(v, ca.DM) else np.asarray(v, dtype=float).reshape(-1)


def align_heading(x_ref: np.ndarray, phi: float) -> np.ndarray:
    """Shift the reference heading by a multiple of 2π so it starts within π of the robot's
    continuous heading: the cost then never asks the robot to unwind a full turn."""
    out = np.array(x_ref, dtype=float, copy=True)
    out[:, 2] += _turns(phi, float(out[0, 2]))
    return out


def _turns(phi: float, heading: float) -> float:
    """2π·round((φ − heading)/2π): the multiple of 2π that brings ``heading`` within π of φ
    (Python's round is numpy's, half to even; on floats it skips numpy's per-call cost)."""
    return 2.0 * math.pi * round((phi - heading) / (2.0 * math.pi))


class RecedingHorizon:
    """Reference windows, shifted warm start and the fallback policy around a TrackingNLP.

    A failed solve never sends NaN: the command comes from the previous successful plan shifted
    by the number of steps since it was made (holding its last input once exhausted), or a stop
    [0, 0] when there is no plan yet.
    """

    def __init__(self, nlp: TrackingNLP, trajectory: Trajectory) -> None:
        self.nlp = nlp
        self.trajectory = trajectory
        self.dt_s = nlp.s.dt_s
        self.N = nlp.horizon
        self.table = ReferenceTable(trajectory, self.dt_s, self.N)
        self._shift_index: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        self.nlp.reset()
        self.X_plan: np.ndarray | None = None  # last successful plan
        self.U_plan: np.ndarray | None = None
        self.age = 0  # steps since that plan was made
        self.failures = 0

    def reference_at(self, k: int, phi: float) -> np.ndarray:
        """x_ref(k) with the heading aligned to φ as in :meth:`references` (its first row)."""
        x = self.table.window(k)[0][0].copy()
        x[2] += _turns(phi, float(x[2]))
        return x

    def references(self, k: int, phi: float) -> tuple[np.ndarray, np.ndarray]:
        """x_ref (N+1, 3) with the heading aligned to φ (a fresh array), u_ref (N, 2) (a view)."""
        x_ref, u_ref = self.table.window(k)
        return align_heading(x_ref, phi), u_ref

    def _shifted(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Previous plan advanced by n steps, tails held at their last value."""
        idx = self._shift_index.get(n)
        if idx is None:  # n is 1 on every step a solve succeeds: the index arrays are made once
            idx = (np.minimum(np.arange(self.N + 1) + n, self.N), np.minimum(np.arange(self.N) + n, self.N - 1))
            self._shift_index[n] = idx
        return self.X_plan[idx[0]], self.U_plan[idx[1]]

    @property
    def warm(self) -> bool:
        """The last solve succeeded: the next step can be the fused one (planners/horizon_step.py)."""
        return self.X_plan is not None and self.age == 0

    def plan_fused(self, fused, k: int, x0: np.ndarray, du_hat: np.ndarray, xi: float,
                   clf_enabled: bool | None = None, **law_inputs) -> tuple[np.ndarray, np.ndarray, SolverStats, bool, int]:
        """:meth:`plan` of a warm step through ``fused`` (a ``horizon_step.FusedStep``; with a law,
        ``law_inputs`` are its u_i and x_A, and ``du_hat`` is the law's estimate, a view
        that the step updates). A solve that does not succeed is run again by :meth:`plan` with the
        CLF terms the fused law computed: the same fast solve fails the same way, then IPOPT and
        the fallback policy as always. Returns plan's tuple and the law's clip events."""
        r = fused(self, k, x0, **law_inputs)
        if r.ok:
            fused.adopt_multipliers()
            self.X_plan, self.U_plan, self.age = r.X, r.U, 0
            stats = SolverStats(r.status, True, r.iterations, r.solve_ms, r.slack if self.nlp._has_clf else 0.0)
            return r.X, r.U, stats, False, r.clipped
        c = r.clf
        clf_terms = None if clf_enabled is None else ClfTerms(c[0:3].copy(), c[3:6].copy(), c[6:9].copy(),
                                                               c[9:12].copy(), enabled=clf_enabled)
        return (*self.plan(x0, k, du_hat, xi, clf_terms), r.clipped)

    def plan(
        self, x0: np.ndarray, k: int, du_hat: np.ndarray, xi: float, clf_terms: ClfTerms | None
    ) -> tuple[np.ndarray, np.ndarray, SolverStats, bool]:
        """Solve at step k; returns (X (N+1,3), U (N,2), stats, fallback)."""
        x_ref, u_ref = self.references(k, float(x0[2]))
        if self.X_plan is not None:
            Xg, Ug = self._shifted(self.age + 1)
            Xg = Xg + (x0 - Xg[0])  # translate the guess so it starts at the measured pose
        else:
            Xg, Ug = x_ref.copy(), u_ref.copy()
            Xg[0] = x0
        sol = self.nlp.solve(x0, x_ref, u_ref, du_hat, xi, clf_terms, Xg, Ug)
        if sol.stats.success:
            self.X_plan, self.U_plan, self.age = sol.X, sol.U, 0
            return sol.X, sol.U, sol.stats, False
        self.failures += 1
        if self.X_plan is None:
            U = np.zeros((self.N, 2))
            X = np.repeat(np.asarray(x0, dtype=float)[None, :], self.N + 1, axis=0)
            return X, U, sol.stats, True
        self.age += 1
        X, U = self._shifted(self.age)
        return X, U, sol.stats, True


class MPCPlanner:
    """Plain MPC (eq. 24 with Δû = 0) and, with ``true_du``, the oracle MPC.

    The oracle is not in the paper: its model gets the artificial module's true Δu =
    [xi_v·v, dq_r] (v the decision variable), a lower bound for what adaptation can reach.
    """

    def __init__(
        self,
        settings: MPCSettings,
        trajectory: Trajectory,
        R: float,
        true_du: tuple[float, float] | None = None,
    ) -> None:
        from sphere_track.planners.horizon_step import StepSpec

        self.dt_s = settings.dt_s
        xi_v, dq_r = true_du if true_du is not None else (0.0, 0.0)
        self._xi = float(xi_v)
        self._du = np.array([0.0, float(dq_r)])
        nlp = TrackingNLP(settings, R, step=StepSpec(self._du, self._xi))
        self._rh = RecedingHorizon(nlp, trajectory)
        self._fused = nlp.fused  # None: every step in Python

    def reset(self, obs: Observation) -> None:
        self._rh.reset()

    def step(self, obs: Observation, k: int) -> PlannerOutput:
        x0 = np.asarray(obs.x, dtype=float)
        if self._fused is not None and self._rh.warm:
            X, U, stats, fallback, _ = self._rh.plan_fused(self._fused, k, x0, self._du, self._xi)
        else:
            X, U, stats, fallback = self._rh.plan(x0, k, self._du, self._xi, None)
        return PlannerOutput(
            command=U[0].copy(),
            prediction=X.copy(),
            # the oracle knows Δu; report it where the adaptive planners report their estimate
            du_hat=self._du + np.array([self._xi * U[0, 0], 0.0]),
            solver=stats,
            fallback=fallback,
        )
