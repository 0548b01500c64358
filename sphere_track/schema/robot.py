"""The robot group (conf/robot): the sphere's physical parameters (every field of RobotParams)."""

from __future__ import annotations

from sphere_track.schema.types import Name, NonNegative, Positive, Schema


class Robot(Schema):
    name: Name
    R: Positive
    shell_mass: Positive
    shell_inertia_axial: Positive
    shell_inertia_transverse: Positive
    frame_mass: Positive
    frame_com_offset: Positive
    frame_inertia_x: Positive
    frame_inertia_y: Positive
    frame_inertia_z: Positive
    pendulum_mass: Positive
    pendulum_com_offset: Positive
    pendulum_inertia_x: Positive
    pendulum_inertia_y: Positive
    pendulum_inertia_z: Positive
    gravity: Positive
    tau_v_max: Positive
    tau_r_max: Positive
    beta_max: Positive
    rolling_damping: NonNegative  # zero dampings give the conservative model (the energy test)
    drive_bearing_damping: NonNegative
    roll_bearing_damping: NonNegative
    lean_damping: NonNegative

    def params(self):
        from sphere_track.model.params import RobotParams

        return RobotParams.from_config(self.model_dump())
