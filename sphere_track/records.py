"""A run's time series, kept in memory for the indicators and streamed to the MCAP log.

Two rates: ``sample`` at the bottom-controller rate (50 Hz), ``plan`` at the planner rate (10 Hz).
The estimate fields (Δû, Γ, ζ̄) are held between planner steps, as the bottom controllers see them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sphere_track.interfaces import Observation, PlannerOutput


@dataclass
class Records:
    t: list = field(default_factory=list)
    pose: list = field(default_factory=list)
    ref: list = field(default_factory=list)
    q: list = field(default_factory=list)
    qdot: list = field(default_factory=list)
    tau: list = field(default_factory=list)
    command: list = field(default_factory=list)
    du_hat: list = field(default_factory=list)
    du_true: list = field(default_factory=list)
    Gamma: list = field(default_factory=list)
    zeta_bar: list = field(default_factory=list)
    region: list = field(default_factory=list)
    plan_t: list = field(default_factory=list)
    step_ms: list = field(default_factory=list)
    solver_failures: int = 0
    clip_events: int = 0

    def sample(self, obs: Observation, ref: np.ndarray, tau: np.ndarray, out: PlannerOutput,
               du_true: np.ndarray) -> None:
        self.t.append(obs.t_s)
        self.pose.append(obs.x)
        self.ref.append(ref)
        self.q.append(obs.q)
        self.qdot.append(obs.qdot)
        self.tau.append(tau)
        self.command.append(out.command)
        self.du_hat.append(out.du_hat)
        self.du_true.append(du_true)
        self.Gamma.append(out.Gamma)
        self.zeta_bar.append(out.zeta_bar)
        self.region.append(obs.region)

    def plan(self, t_s: float, out: PlannerOutput, step_ms: float) -> None:
        self.plan_t.append(t_s)
        self.step_ms.append(step_ms)
        self.solver_failures += int(not out.solver.success)
        self.clip_events += int(out.clipped)

    def array(self, name: str) -> np.ndarray:
        values = getattr(self, name)
        return np.asarray(values, dtype=float) if values else np.zeros((0,))
