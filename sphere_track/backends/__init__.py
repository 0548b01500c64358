"""Backends: where torques go and observations come from (the simulated sphere, or the robot)."""

from __future__ import annotations

from collections.abc import Mapping

from sphere_track.interfaces import Backend
from sphere_track.model.params import RobotParams


def make_backend(cfg: Mapping, robot: RobotParams, terrain: Mapping, seed: int) -> Backend:
    """Build the backend the (schema-checked) backend group names: a user's ``_target_``, the
    robot link, or the simulated sphere."""
    if "_target_" in cfg:  # the user's own backend (sphere_track.targets)
        from sphere_track.targets import instantiate

        return instantiate(cfg, "backend", robot=robot, terrain=terrain, seed=seed)
    if cfg["name"] == "robot":  # terrain and seed belong to the real world (or to the emulator's own config)
        from sphere_track.backends.robot import make_robot_backend

        return make_robot_backend(cfg, robot.R)
    from sphere_track.backends.sim import make_sim_backend  # the schema's only other built-in: sim

    return make_sim_backend(cfg, robot, terrain, seed)
