"""`Terrain`: the real floor's terms, composed for the plant (the real eq. 11 and eq. 14).

The plant asks the terrain once, symbolically, for

* Q_terrain(pose, q, q̇, τ, n): the generalised force the floor adds to E τ in eq. 11 —
  rolling resistance, slope of the height field, tile-edge loss, disturbance torque n(t)·σ;
* ẋ(pose, q, q̇, τ): the realised kinematics of eq. 14 — eq. 2 with the slip-reduced speed and a
  sideways creep (the Δδ of eq. 14);

and folds both into its one compiled right-hand side. At run time the only Python work per RHS
call is reading the time-indexed disturbance n(t). Each surface's terms are computed with its
own coefficients and blended by the region map's smooth weights; the label of the region the
robot is in is the hard first-match of the same map.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np

from sphere_track.model.params import RobotParams
from sphere_track.terrain import effects
from sphere_track.terrain.disturbance import OUDisturbance
from sphere_track.terrain.heightfield import HeightField
from sphere_track.terrain.regions import RegionMap
from sphere_track.terrain.surface import Surface

N_NOISE = 2  # disturbance channels: forward (on θ) and sideways (on q_r)


@dataclass(frozen=True)
class TerrainQuery:
    """The terrain's terms at one state (numeric; for tests and checks)."""

    force: np.ndarray  # (4,) generalised force on [θ, α, q_r, β]
    pose_dot: np.ndarray  # (3,) realised [Ẋ, Ẏ, φ̇]
    slip: float  # blended longitudinal slip ratio
    region: str


class Terrain:
    def __init__(
        self,
        name: str,
        surfaces: Mapping[str, Surface],
        regions: RegionMap,
        robot: RobotParams,
        grade: tuple[float, float] = (0.0, 0.0),
        disturbance: OUDisturbance | None = None,
    ) -> None:
        # every surface the region map names is one of ``surfaces``: sphere_track.schema.terrain
        # checks that of a config (MultiSurface._map)
        self.name = name
        self.surfaces = dict(surfaces)
        self.regions = regions
        self.robot = robot
        self.grade = (float(grade[0]), float(grade[1]))
        self.disturbance = disturbance
        p = robot
        self.mass_kg = p.shell_mass + p.frame_mass + p.pendulum_mass
        self.weight_n = self.mass_kg * p.gravity  # normal load on flat ground (slopes are shallow)
        # θ alone turns the shell and carries every body with the centre: M_θθ = I_s,axial + m R².
        self.M_thth = p.shell_inertia_axial + self.mass_kg * p.R**2
        self._query_fn: ca.Function | None = None
        # what symbolic() derives from, for the compiled plant's cache key (make_terrain sets it;
        # None: the plant keys a compiled RHS by its generated code instead)
        self.cache_key: dict | None = None

    # ---- what the plant folds into its RHS ------------------------------------------------
    def symbolic(self, pose, q, qdot, tau, noise) -> tuple[ca.SX, ca.SX, ca.SX]:
        """(Q (4,), ẋ (3,), slip) as SX of the plant's symbols; ``noise`` is n(t), shape (2,)."""
        R = self.robot.R
        X, Y, phi = pose[0], pose[1], pose[2]
        weights = self.regions.weights(X, Y)
        Q_theta, Q_qr, pose_dot, slip = 0, 0, ca.SX.zeros(3), 0
        for name, w in weights.items():
            s = self.surfaces[name]
            hf = HeightField(self.grade[0], self.grade[1], s.tile_size_m, s.depression_depth_m, s.edge_width_m)
            slip_s = effects.slip_ratio(tau[0], self.weight_n, R, s.slip_base, s.slip_per_traction, s.slip_max)
            qt = effects.rolling_resistance(R * qdot[0], self.weight_n, R, s.rolling_coulomb, s.rolling_viscous, s.smoothing_speed_mps)
            qr = effects.rolling_resistance(R * qdot[2], self.weight_n, R, s.rolling_coulomb, s.rolling_viscous, s.smoothing_speed_mps)
            slope_t, slope_r = effects.slope_force(hf.gradient(X, Y), phi, self.weight_n, R, 1 - slip_s)
            qt, qr = qt + slope_t, qr + slope_r
            if s.tile_size_m is not None and s.edge_speed_loss > 0:
                k_edge = hf.edge_gain(s.edge_speed_loss, R, self.M_thth)
                qt = qt + effects.edge_loss(qdot[0], hf.edge_window(X, Y, phi), k_edge)
            if s.disturbance_std_nm > 0:
                qt, qr = qt + s.disturbance_std_nm * noise[0], qr + s.disturbance_std_nm * noise[1]
            Q_theta, Q_qr = Q_theta + w * qt, Q_qr + w * qr
            pose_dot = pose_dot + w * effects.ground_velocity(R * qdot[0], phi, q[2], R, slip_s, s.lateral_creep)
            slip = slip + w * slip_s
        return ca.vertcat(Q_theta, 0, Q_qr, 0), pose_dot, slip

    def noise(self, t_s: float) -> tuple[float, ...]:
        """n(t): the unit disturbance the plant feeds into its RHS (zeros when there is none)."""
        if self.disturbance is None:
            return (0.0,) * N_NOISE
        return self.disturbance(t_s)

    def region(self, x: float, y: float) -> str:
        return self.regions.region(float(x), float(y))

    # ---- numeric front (tests, magnitude checks) ------------------------------------------
    def query(self, pose, q, qdot, tau, t_s: float = 0.0) -> TerrainQuery:
        if self._query_fn is None:
            sym = [ca.SX.sym(n, k) for n, k in (("pose", 3), ("q", 4), ("qdot", 4), ("tau", 2), ("noise", N_NOISE))]
            self._query_fn = ca.Function("terrain_query", sym, list(self.symbolic(*sym)))
        args = [np.asarray(a, float) for a in (pose, q, qdot, tau)] + [np.asarray(self.noise(t_s))]
        Q, xdot, slip = self._query_fn(*args)
        return TerrainQuery(np.asarray(Q).ravel(), np.asarray(xdot).ravel(), float(slip), self.region(pose[0], pose[1]))
