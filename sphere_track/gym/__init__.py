"""``SphereTrack-v0``: the closed loop of Fig. 6 as a Gymnasium environment.

The agent is the instruction planner: every 0.1 s it sends [v_d, q_rd]; the Δu module, the
bottom controllers (HSMC, HTSMC at 50 Hz) and the plant run inside the environment, on the same
Hydra configs as ``sphere-track run``::

    import gymnasium
    import sphere_track.gym  # registers SphereTrack-v0

    env = gymnasium.make("SphereTrack-v0", overrides=["terrain=grass", "trajectory=gerono"])

(``gymnasium.make("sphere_track.gym:SphereTrack-v0", ...)`` imports this module itself.)
Observation layout, reward and seeding: :mod:`sphere_track.gym.env`.
"""

from __future__ import annotations

import gymnasium

from sphere_track.gym.env import ENV_ID, SphereTrackEnv, ObsLayout, observation_of
from sphere_track.gym.policy import PlannerPolicy

__all__ = ["ENV_ID", "SphereTrackEnv", "ObsLayout", "PlannerPolicy", "observation_of"]

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="sphere_track.gym.env:SphereTrackEnv")
