"""A floor material's coefficients: what one surface does to the rolling shell."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Surface:
    """Coefficients of one floor material (SI units; dimensionless unless stated).

    Rolling resistance (eq. 11 real vs. nominal dynamics): c_rr(v) = rolling_coulomb
    + rolling_viscous·|v|, smoothed in sign over ``smoothing_speed_mps``. Slip (eq. 14's Δδ):
    s = slip_base + slip_per_traction·F_x/N, saturating at slip_max. Tiles: a square grid of
    side ``tile_size_m`` (None = no tiling) with depressions ``depression_depth_m`` deep and a
    fractional speed loss ``edge_speed_loss`` per tile edge crossed over ``edge_width_m``.
    """

    name: str
    rolling_coulomb: float  # speed-independent rolling-resistance coefficient F/N
    rolling_viscous: float  # s/m: growth of the coefficient with speed
    smoothing_speed_mps: float  # m/s: width of the tanh that smooths sign(v)
    slip_base: float  # longitudinal slip at zero traction (sinkage creep)
    slip_per_traction: float  # d(slip)/d(F_x/N) at small traction
    slip_max: float  # saturation of the slip ratio
    lateral_creep: float  # sideways creep speed per unit v·tan(q_r)
    disturbance_std_nm: float  # N m: standard deviation of the disturbance torque
    tile_size_m: float | None = None  # side of a square tile; None = no tiling
    depression_depth_m: float = 0.0  # depth of each tile's depression
    edge_speed_loss: float = 0.0  # fraction of the rolling speed lost per edge crossed
    edge_width_m: float = 0.03  # width of the edge's loss window

    @property
    def tiled(self) -> bool:
        return self.tile_size_m is not None and (self.depression_depth_m > 0 or self.edge_speed_loss > 0)

    @classmethod
    def from_config(cls, name: str, d: Mapping) -> Surface:
        """From the mapping of one surface (checked by sphere_track.schema.terrain.Surface)."""
        known = {f.name for f in fields(cls)} - {"name"}
        return cls(name=name, **{k: (None if v is None else float(v)) for k, v in d.items() if k in known})
