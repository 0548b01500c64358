"""The reference sampled once on the planner's own grid t_j = j·dt_s.

Every planner step needs x_ref, u_ref over its horizon and ẋ_ref now, always at multiples of
dt_s; interpolating the trajectory afresh each step cost as much as the solve itself. The table
holds exactly the values the interpolation gives (same times, same arithmetic), grows on demand,
and a window is a slice.
"""

from __future__ import annotations

import numpy as np

from sphere_track.trajectories import Trajectory


class ReferenceTable:
    def __init__(self, trajectory: Trajectory, dt_s: float, horizon: int) -> None:
        self.trajectory = trajectory
        self.dt_s = float(dt_s)
        self.N = int(horizon)
        self._n = 0
        self._fill(int(np.ceil(trajectory.t_end / self.dt_s)) + self.N + 2)

    def _fill(self, n: int) -> None:
        t = np.arange(n) * self.dt_s  # the same t_j the per-step (k + arange(N+1))·dt_s gives
        tr = self.trajectory
        self.x_ref, self.u_ref, self.xdot_ref = tr.x_ref(t), tr.u_ref(t), tr.xdot_ref(t)
        self._n = n

    def _ensure(self, j_end: int) -> None:
        if j_end > self._n:
            self._fill(max(j_end, 2 * self._n))

    def window(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """x_ref(k..k+N) (N+1, 3) and u_ref(k..k+N−1) (N, 2), as views (copy before editing)."""
        self._ensure(k + self.N + 1)
        return self.x_ref[k : k + self.N + 1], self.u_ref[k : k + self.N]

    def xdot_at(self, k: int) -> np.ndarray:
        """ẋ_ref(k·dt_s) (3,)."""
        self._ensure(k + 1)
        return self.xdot_ref[k]
