"""The fused warm step (planners/horizon_step.py) computes what the Python path computes, bit for
bit: evaluated here through CasADi's interpreter (no compiler; the compiled library is checked in
test_compiled.py), beside a run of the Python path, at every warm step of the run.

At each step whose previous solve succeeded, the fused function gets what the planner had before
its step (the law's state, the last plan, the shifted multipliers, the pose and the reference
window); its solution, its multipliers and the law's new state must equal, to the last bit, what
the Python path then produced. The planners cover every branch the function has: a law or none,
AN-MPC's constant Γ and VAN-MPC's variable one, the robust options (the physical command box, Δû's
projection) on and off, the windowed normaliser, and the oracle (Δu ≠ 0 and ξ ≠ 0: the input box
scaled), and a robot whose heading is a whole turn off the reference's (the alignment by 2π).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from sphere_track.compose import compose, to_plain
from sphere_track.experiment import build, run
from sphere_track.planners.horizon_step import STEP, StepSpec
from sphere_track.planners.mpc import _turns
from sphere_track.planners.solvers import nlpsol_options

CASES = {
    "vanmpc-windowed": ["planner=vanmpc", "planner.adaptive.robust.normaliser_window_s=1.0"],
    "anmpc_small_paper": ["planner=anmpc_small_paper"],
    "anmpc_large-grass": ["planner=anmpc_large", "terrain=grass", "seed=1"],
    "mpc": ["planner=mpc"],
    "mpc_oracle": ["planner=mpc_oracle"],
    # the shipped VAN-MPC with a heading one turn up: the reference's heading is aligned by 2π
    # every step (the turns input)
    "vanmpc-turned": ["planner=vanmpc", "initial_pose=[0.0,0.0,6.4]"],
}


def spec_of(planner) -> StepSpec:
    law = getattr(planner, "_law", None)
    return StepSpec(planner._du, planner._xi) if law is None else StepSpec(np.zeros(2), 0.0, law, planner.a.clf)


def interpreted_step(planner) -> ca.Function:
    """The planner's fused step with its solver symbolic, evaluated by CasADi's interpreter."""
    nlp = planner._rh.nlp
    solver = ca.nlpsol("tracking_nlp", "sqpmethod", nlp._nlp(),
                       nlpsol_options(dataclasses.replace(nlp.s.solver, jit=False)))
    return spec_of(planner).function(nlp, solver)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("case", CASES)
def test_the_fused_step_is_the_python_step_bit_for_bit(case):
    cfg = to_plain(compose(["progress=false", "log_mcap=false", "trajectory=sine", "uncertainty=dv02",
                            "trajectory.t_end=2.5", "planner.solver.compiled=false", *CASES[case]]))
    c = build(cfg)
    planner, rh = c.planner, c.planner._rh
    nlp, law = rh.nlp, getattr(c.planner, "_law", None)
    assert getattr(planner, "_fused", None) is None  # interpreted: every step takes the Python path
    F, spec = interpreted_step(planner), spec_of(planner)
    st = STEP
    python_step = planner.step
    compared, turns = [], []

    def step(obs, k):
        warm = rh.warm and (law is None or planner._prev is not None)
        if warm:
            x_i, u_i = np.asarray(obs.x, dtype=float), np.asarray(obs.u, dtype=float)
            x_ref, u_ref = rh.table.window(k)
            z = np.zeros(st["turns"].stop)
            z[st["x_i"]] = x_i
            z[st["turns"]] = _turns(float(x_i[2]), float(x_ref[0, 2]))
            if law is not None:
                z[st["u_i"]], z[st["x_A"]], z[st["xdot_ref"]] = u_i, planner._prev[0], rh.table.xdot_at(k)
            S = law.state_buffer().copy() if law is not None else np.zeros(0)
            w_prev = np.concatenate([rh.X_plan.ravel(), rh.U_plan.ravel(), [0.0]])
            got = F(S, z, np.concatenate([x_ref.ravel(), u_ref.ravel()]), w_prev,
                    nlp._lam_x0.copy(), nlp._lam_g0.copy(), spec.par(nlp), nlp._lbx[: nlp._nX], nlp._ubx[: nlp._nX])
        out = python_step(obs, k)
        if warm and out.solver.success and not out.fallback:
            turns.append(z[st["turns"]])
            w, lam_x, lam_g, S_new = (np.asarray(got[i]).ravel() for i in range(4))
            np.testing.assert_array_equal(w[: nlp._nX], out.prediction.ravel())
            np.testing.assert_array_equal(w[nlp._iu], rh.U_plan.ravel())
            # the multipliers the fused step returns are shifted as the NLP shifts them: the next guess
            np.testing.assert_array_equal(lam_x, nlp._lam_x0)
            np.testing.assert_array_equal(lam_g, nlp._lam_g0)
            if law is not None:
                np.testing.assert_array_equal(S_new, law.state_buffer())
            compared.append(k)
        return out

    planner.step = step
    result = run(c)
    assert result.metrics["complete"] and result.metrics["solver_failures"] == 0
    assert len(compared) >= 22, compared  # every step but the first (and the law's first) of 25
    assert (max(turns) > 6.0) == case.endswith("turned")
