"""Backends: where torques go and observations come from (the simulated sphere, or the robot)."""

from __future__ import annotations

from collections.abc import Mapping

from sphere_track.interfaces import Backend
from sphere_track.model.params import RobotParams

BACKENDS = ("sim", "robot")


def make_backend(cfg: Mapping, robot: RobotParams, terrain: Mapping, seed: int) -> Backend:
    """Build the backend named by ``cfg['name']``."""
    name = cfg["name"]
    if name == "sim":
        from sphere_track.backends.sim import make_sim_backend

        return make_sim_backend(cfg, robot, terrain, seed)
    if name == "robot":  # terrain and seed belong to the real world (or to the emulator's own config)
        from sphere_track.backends.robot import make_robot_backend

        return make_robot_backend(cfg, robot.R)
    raise ValueError(f"unknown backend {name!r} (choose: {', '.join(BACKENDS)})")
