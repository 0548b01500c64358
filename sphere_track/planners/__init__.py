"""Instruction planners (10 Hz): MPC, AN-MPC, VAN-MPC and the oracle MPC.

``make_planner(cfg, trajectory, R, uncertainty)`` builds the planner of a planner-group config that
:mod:`sphere_track.schema.planner` has checked (its NLP is built here, once).

Equation numbers in this package (and in ``model/``, ``control/``, ``metrics.py``) are the paper
source's label names, eq2 … eq36, not the numbers the typeset paper prints: labels 2–4 print
as (1)–(3), 11–21 as (4)–(14), 23–36 as (15)–(28). So "eq. 17" here (the kinematics with Δu) is
the paper's (10), "eq. 25–26" (the adaptive law) its (17)–(18), "eq. 30" (Γ) its (22); the tags
16a–16g of eq. 24, its (16), are printed as they are, and Algorithms 1–2 cite printed numbers.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from sphere_track.interfaces import Planner
from sphere_track.planners.mpc import MPCPlanner, MPCSettings
from sphere_track.trajectories import Trajectory

__all__ = ["make_planner", "MPCPlanner", "AdaptivePlanner"]


def __getattr__(name: str):
    """``AdaptivePlanner`` on first use (PEP 562): an MPC or oracle run never imports the adaptive
    planner, its RBF network and adaptive law (~6 ms of a run's start)."""
    if name == "AdaptivePlanner":
        from sphere_track.planners.adaptive import AdaptivePlanner

        return AdaptivePlanner
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_planner(
    cfg: Mapping, trajectory: Trajectory, R: float, uncertainty: Mapping | None = None
) -> Planner:
    """Build the planner named by ``cfg['kind']``; ``uncertainty`` = {xi_v, dq_r} feeds the oracle only."""
    kind = cfg["kind"]
    settings = MPCSettings.from_cfg(cfg)
    if kind == "mpc":
        return MPCPlanner(settings, trajectory, R)
    if kind == "oracle":
        if uncertainty is None:
            raise TypeError("the oracle planner needs the run's uncertainty {xi_v, dq_r}")
        return MPCPlanner(settings, trajectory, R, true_du=(float(uncertainty["xi_v"]), float(uncertainty["dq_r"])))
    from sphere_track.planners.adaptive import AdaptivePlanner, AdaptiveSettings, ConstantStepSize, VariableStepSize

    ss = cfg["step_size"]
    step = (ConstantStepSize(np.asarray(ss["Gamma"], dtype=float)) if kind == "anmpc"
            else VariableStepSize(*(np.asarray(ss[k], dtype=float) for k in ("a", "b", "c"))))
    return AdaptivePlanner(settings, AdaptiveSettings.from_cfg(cfg["adaptive"]), step, trajectory, R)
