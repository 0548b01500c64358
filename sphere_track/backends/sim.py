"""The simulated backend: the Euler–Lagrange sphere of ``sphere_track.plant`` behind the
``Backend`` interface, so the experiment loop cannot tell it from the robot."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from sphere_track.interfaces import Observation
from sphere_track.model.params import RobotParams
from sphere_track.plant.plant import PlantState, SpherePlant
from sphere_track.terrain import make_terrain

if TYPE_CHECKING:  # a name in annotations only: the nominal floor needs no Terrain class
    from sphere_track.terrain import Terrain


class SimBackend:
    """Integrates the plant over each control interval with the torque held (zero-order hold)."""

    def __init__(self, plant: SpherePlant, R: float, terrain: Terrain | None = None, floor: str = "flat") -> None:
        self._plant = plant
        self._R = R
        self._terrain = terrain
        self._floor = floor  # the region label when there is no terrain model (the nominal floor)

    def _observe(self, s: PlantState) -> Observation:
        return Observation(  # PlantState's arrays are already this observation's own copies
            t_s=s.t_s,
            x=s.pose,
            q=s.q,
            qdot=s.qdot,
            u=np.array([self._R * s.qdot[0], s.q[2]]),
            region=self._floor if self._terrain is None else self._terrain.region(s.pose[0], s.pose[1]),
        )

    def reset(self, pose: np.ndarray) -> Observation:
        return self._observe(self._plant.reset(np.asarray(pose, dtype=float)))

    def apply(self, tau: np.ndarray, dt_s: float) -> Observation:
        return self._observe(self._plant.step(np.asarray(tau, dtype=float), dt_s))

    def close(self) -> None:
        pass

    def stats(self) -> dict[str, float]:
        return {}


def make_sim_backend(cfg: Mapping, robot: RobotParams, terrain: Mapping, seed: int) -> SimBackend:
    """The simulated backend for the ``sim`` backend group (terrain and seed reach the plant only)."""
    method = cfg["method"]  # checked by sphere_track.schema.backend
    model_terrain = make_terrain(terrain, robot, seed)  # None: the nominal flat floor, nothing added
    plant = SpherePlant(robot, rtol=float(cfg["rtol"]), atol=float(cfg["atol"]), method=method, terrain=model_terrain,
                        compiled=bool(cfg.get("compiled", True)))
    return SimBackend(plant, robot.R, model_terrain, floor=str(terrain["name"]))
