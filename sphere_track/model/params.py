"""Physical parameters of the pendulum-driven sphere (the robot's group in ``conf/robot``).

Defaults are the Rotunbot RT-G values of ``reference/robot-platform.md`` (public URDF); every
shipped value is repeated, with its source, in ``conf/robot/rotunbot.yaml``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class RobotParams:
    """Masses (kg), lengths (m), inertias about each body's COM (kg m²), limits, dissipation.

    Body axes: x forward, y along the main axle (left), z up when the robot stands still.
    """

    R: float = 0.4  # shell radius
    shell_mass: float = 27.834
    shell_inertia_axial: float = 1.880  # about the axle (y); the shell is taken axisymmetric
    shell_inertia_transverse: float = 2.3605  # about x and z
    frame_mass: float = 30.225
    frame_com_offset: float = 0.002  # l_f: frame COM below the centre, along body -z
    frame_inertia_x: float = 1.139
    frame_inertia_y: float = 1.097
    frame_inertia_z: float = 1.599
    pendulum_mass: float = 82.8
    pendulum_com_offset: float = 0.270  # l_p: pendulum COM below the centre, along body -z
    pendulum_inertia_x: float = 0.774
    pendulum_inertia_y: float = 1.782
    pendulum_inertia_z: float = 1.491
    gravity: float = 9.81
    tau_v_max: float = 26.0  # main axle torque limit (N m)
    tau_r_max: float = 13.5  # steering (roll) axle torque limit (N m)
    beta_max: float = 0.5236  # roll-joint limit (rad)
    # Nominal dissipation (N m s/rad), as in conf/robot/rotunbot.yaml; all >= 0, zero gives the
    # conservative model (the energy test).
    rolling_damping: float = 2.0  # on the shell rolling angle theta (floor contact)
    drive_bearing_damping: float = 0.5  # on the shell-frame relative pitch theta - alpha
    roll_bearing_damping: float = 0.5  # on the frame-pendulum roll joint beta
    lean_damping: float = 1.0  # on the lean q_r (shell rolling sideways)

    # Keys the config may carry that are not physical parameters.
    _IGNORED = ("name", "_target_", "description")

    @property
    def radius(self) -> float:
        return self.R

    @classmethod
    def from_config(cls, d: Mapping) -> RobotParams:
        """From a robot-group mapping (checked by sphere_track.schema.robot); missing keys take
        the Rotunbot defaults."""
        return cls(**{k: float(v) for k, v in d.items() if k not in cls._IGNORED})
