"""The plain MPC problem of ``planners/mpc.py`` stated again in do-mpc, as a peer to time against.

Same problem, term by term:
  - model: eq. 2 as a do-mpc *discrete-time* model whose transition is our RK4 map (the same
    ``rk4_step`` with the same substeps), so do-mpc does not collocate: both NLPs are direct
    multiple shooting over the identical discretisation;
  - horizon N and dt_s, Q and R, state bounds 16c and input bounds 16d (Δû = 0) from the same
    MPCSettings; stage cost eᵀQe + e_uᵀRe_u for i < N and eᵀQe at i = N (do-mpc's lterm/mterm:
    the i = 0 state term is a constant in both);
  - the reference window x_ref(k..k+N) with the heading aligned to the robot's (align_heading),
    u_ref(k..k+N−1), passed as do-mpc time-varying parameters;
  - IPOPT with the same tolerance and iteration cap, nothing printed.
What differs, by design of do-mpc: its NLP is built on MX symbols without expansion (do-mpc's
default), its warm start is its previous solution unshifted (ours is shifted one stage), and
``make_step`` records its data object every call — all part of what a do-mpc user pays per step.
"""

from __future__ import annotations

import time
import warnings

import casadi as ca
import numpy as np

from sphere_track.interfaces import Observation, PlannerOutput, SolverStats
from sphere_track.model.kinematics import f_hat
from sphere_track.planners.mpc import MPCSettings, align_heading, rk4_step
from sphere_track.trajectories import Trajectory


def _import_do_mpc():
    with warnings.catch_warnings():  # its optional features (ONNX, OPC UA, torch) warn on import
        warnings.simplefilter("ignore")
        import do_mpc
    return do_mpc


def available() -> bool:
    """True when do-mpc is installed (the ``bench`` extra)."""
    try:
        _import_do_mpc()
    except ImportError:
        return False
    return True


class DoMPCPlanner:
    """Plain MPC through do-mpc behind our ``Planner`` interface (reset / step)."""

    def __init__(self, s: MPCSettings, trajectory: Trajectory, R: float) -> None:
        do_mpc = _import_do_mpc()
        self.dt_s = s.dt_s
        self.N = s.horizon
        self.trajectory = trajectory
        model = do_mpc.model.Model("discrete", "SX")
        x = model.set_variable("_x", "x", shape=(3, 1))
        u = model.set_variable("_u", "u", shape=(2, 1))
        x_ref = model.set_variable("_tvp", "x_ref", shape=(3, 1))
        u_ref = model.set_variable("_tvp", "u_ref", shape=(2, 1))
        model.set_rhs("x", rk4_step(lambda xx, uu: f_hat(xx, uu, R), x, u, s.dt_s / s.substeps, s.substeps))
        model.setup()

        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = s.horizon
        mpc.settings.t_step = s.dt_s
        mpc.settings.n_robust = 0
        mpc.settings.store_full_solution = True  # the prediction is part of a planner's output
        mpc.settings.nlpsol_opts = {
            "ipopt.max_iter": s.solver.max_iter,
            "ipopt.tol": s.solver.tol,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": False,
        }
        e, eu = x - x_ref, u - u_ref
        Qm, Rm = ca.diag(s.Q), ca.diag(s.R)
        mpc.set_objective(lterm=ca.mtimes([e.T, Qm, e]) + ca.mtimes([eu.T, Rm, eu]), mterm=ca.mtimes([e.T, Qm, e]))
        for bound, xb, ub in (("lower", s.x_min, s.u_min), ("upper", s.x_max, s.u_max)):
            mpc.bounds[bound, "_x", "x"] = xb
            mpc.bounds[bound, "_u", "u"] = ub
        self._tvp = mpc.get_tvp_template()
        self._phi = 0.0
        self._k = 0
        mpc.set_tvp_fun(self._tvp_fun)
        mpc.setup()
        self._mpc = mpc

    def _tvp_fun(self, t_now: float):
        """Reference window at step k (do-mpc passes its own clock; we index by the step)."""
        t = (self._k + np.arange(self.N + 1)) * self.dt_s
        xr = align_heading(self.trajectory.x_ref(t), self._phi)
        ur = self.trajectory.u_ref(t)
        for i in range(self.N + 1):
            self._tvp["_tvp", i, "x_ref"] = xr[i]
            self._tvp["_tvp", i, "u_ref"] = ur[i]
        return self._tvp

    def reset(self, obs: Observation) -> None:
        self._mpc.reset_history()
        self._mpc.x0 = np.asarray(obs.x, dtype=float)
        self._mpc.u0 = np.zeros(2)
        self._mpc.set_initial_guess()

    def step(self, obs: Observation, k: int) -> PlannerOutput:
        x = np.asarray(obs.x, dtype=float)
        self._k, self._phi = k, float(x[2])
        t0 = time.perf_counter()
        u0 = np.asarray(self._mpc.make_step(x.reshape(3, 1))).reshape(-1)
        solve_ms = 1e3 * (time.perf_counter() - t0)
        st = self._mpc.solver_stats
        X = np.asarray(ca.horzcat(*self._mpc.opt_x_num["_x", :, 0, -1])).T
        return PlannerOutput(
            command=u0,
            prediction=X,
            solver=SolverStats(
                status=str(st.get("return_status", "unknown")),
                success=bool(st.get("success", False)),
                iterations=int(st.get("iter_count", 0)),
                solve_ms=solve_ms,
            ),
        )
