"""A sphere_track planner as a policy of ``SphereTrack-v0``: the config's MPC (or AN-MPC, VAN-MPC)
choosing the action from the observation, as it does inside ``sphere-track run``."""

from __future__ import annotations

import numpy as np

from sphere_track.gym.env import observation_of
from sphere_track.interfaces import Planner, PlannerOutput


class PlannerPolicy:
    """``policy(obs, info) -> action``: the planner's command for the observation. Call
    :meth:`reset` with each episode's first observation (it clears the planner's warm start and,
    for the adaptive planners, the learned Δû), as the run loop does."""

    def __init__(self, planner: Planner) -> None:
        self.planner = planner

    def reset(self, obs: np.ndarray, info: dict) -> None:
        self.planner.reset(observation_of(obs, info))

    def output(self, obs: np.ndarray, info: dict) -> PlannerOutput:
        """The planner's whole step for the observation. Step the environment with it
        (``env.step(policy.output(obs, info))``) to have its Δû, Γ, prediction and solver stats
        recorded as a run records them: then every indicator of ``info["metrics"]`` is the run's,
        the estimate's four included (with the command alone they are None)."""
        return self.planner.step(observation_of(obs, info), int(info["k"]))

    def __call__(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.array(self.output(obs, info).command, dtype=np.float64)
