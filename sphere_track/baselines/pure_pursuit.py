"""Pure pursuit for the pendulum-driven sphere: steer onto a point of the reference ahead in time.

A baseline, not the paper's: how far does a classic geometric tracker get on the same 10 Hz
command and bottom controllers? With the robot at p, heading phi, and the reference's point
lookahead_s ahead at g, pure pursuit flies the arc through g: curvature k = 2 sin(a)/L, with a the
angle from the heading to g - p and L = |g - p|. The kinematics (eq. 2) turn that into a lean:
phi' = v tan(q_r)/R = v k, so q_rd = atan(R k). The speed is the reference's, plus a gain on the
lag along the heading, so the robot catches up with a time-parametrised reference.
"""

import numpy as np

from sphere_track.interfaces import PlannerOutput, SolverStats
from sphere_track.model.kinematics import f_hat

SOLVED = SolverStats(status="closed_form", success=True)  # no solver that could fail


class PurePursuit:
    def __init__(self, trajectory, robot, dt_s: float = 0.1, lookahead_s: float = 1.5,
                 speed_gain: float = 1.0, v_max: float = 1.0, q_max: float = 0.35, horizon: int = 15):
        self.trajectory, self.R, self.dt_s = trajectory, robot.R, dt_s
        self.lookahead_s, self.speed_gain = lookahead_s, speed_gain
        self.v_max, self.q_max, self.horizon = v_max, q_max, horizon

    def reset(self, obs):
        pass

    def step(self, obs, k):
        t = k * self.dt_s
        X, Y, phi = obs.x
        goal = self.trajectory.x_ref(t + self.lookahead_s)
        dx, dy = goal[0] - X, goal[1] - Y
        L = max(np.hypot(dx, dy), 1e-6)
        alpha = np.arctan2(dy, dx) - phi
        q_rd = np.arctan(self.R * 2.0 * np.sin(alpha) / L)
        ref = self.trajectory.x_ref(t)
        lag = np.cos(phi) * (ref[0] - X) + np.sin(phi) * (ref[1] - Y)
        v_d = self.trajectory.u_ref(t)[0] + self.speed_gain * lag
        command = np.array([np.clip(v_d, 0.0, self.v_max), np.clip(q_rd, -self.q_max, self.q_max)])
        return PlannerOutput(command=command, prediction=self.predict(obs.x, command), solver=SOLVED)

    def predict(self, x, u):
        """The poses the command would give over the horizon by eq. 2 (for the log's plot)."""
        out = [np.asarray(x, dtype=float)]
        for _ in range(self.horizon):
            out.append(out[-1] + self.dt_s * f_hat(out[-1], u, self.R))
        return np.array(out)
