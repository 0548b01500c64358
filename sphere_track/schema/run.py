"""The whole composed config of one run (conf/config.yaml and its groups), and the physics
cross-checks that span groups — the only checks no field type can express."""

from __future__ import annotations

from typing import Optional

from pydantic import model_validator

from sphere_track.schema.backend import Backend
from sphere_track.schema.controller import Controller
from sphere_track.schema.metrics import Metrics
from sphere_track.schema.planner import Planner
from sphere_track.schema.robot import Robot
from sphere_track.schema.terrain import Terrain
from sphere_track.schema.trajectory import Trajectory
from sphere_track.schema.types import Finite, NonNegativeInt, PortOrAny, Schema, vec
from sphere_track.rates import planner_period_error
from sphere_track.schema.uncertainty import Uncertainty


class RunConfig(Schema):
    planner: Planner
    terrain: Terrain
    trajectory: Trajectory
    uncertainty: Uncertainty
    robot: Robot
    controller: Controller
    backend: Backend
    metrics: Metrics
    seed: NonNegativeInt = 0
    initial_pose: Optional[vec(Finite, 3)] = None  # [X, Y, phi]; None: the reference's start, heading 0
    progress: bool = True
    log_mcap: bool = True
    live: bool = False  # serve the run to Foxglove over WebSocket on loopback
    live_port: PortOrAny = 8765
    realtime: bool = False  # pace a simulation to the wall clock

    @model_validator(mode="after")
    def _planner_rate_is_a_multiple_of_the_control_rate(self):
        if not hasattr(self.planner, "dt_s"):
            return self  # a user's planner: its dt_s is known once it is built (experiment.build checks it)
        error = planner_period_error(self.planner.dt_s, self.controller.dt_s)
        if error:
            raise ValueError(error)
        return self

    @model_validator(mode="after")
    def _beta_margin_inside_the_roll_joint(self):
        if self.controller.htsmc.beta_margin >= self.robot.beta_max:
            raise ValueError(f"controller.htsmc.beta_margin must be < robot.beta_max = {self.robot.beta_max} "
                             f"(got {self.controller.htsmc.beta_margin})")
        return self

    @model_validator(mode="after")
    def _roll_gain_cannot_vanish(self):
        from sphere_track.model.rest import roll_gain_ratio

        mu_max = roll_gain_ratio(self.robot.params())
        if self.controller.htsmc.mu >= mu_max:
            raise ValueError(f"controller.htsmc.mu must be < b_beta/b_r = {mu_max:.3g} so the roll gain "
                             f"cannot vanish (got {self.controller.htsmc.mu})")
        return self

    @model_validator(mode="after")
    def _live_port_free(self):
        """A taken live port is the user's to fix: say so before the run, in one line."""
        if self.live and self.live_port:
            from sphere_track.log.live import port_taken

            why = port_taken(self.live_port)
            if why:
                raise ValueError(f"live_port={self.live_port}: {why}; choose another port, or live_port=0 for any free one")
        return self
