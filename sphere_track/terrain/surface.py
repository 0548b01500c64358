"""A floor material's coefficients: what one surface does to the rolling shell."""

from __future__ import annotations

import math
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

    # key -> rule: "nonneg" >= 0, "pos" > 0, "unit" in [0, 1)
    _RULES = {
        "rolling_coulomb": "nonneg",
        "rolling_viscous": "nonneg",
        "smoothing_speed_mps": "pos",
        "slip_base": "unit",
        "slip_per_traction": "nonneg",
        "slip_max": "unit",
        "lateral_creep": "nonneg",
        "disturbance_std_nm": "nonneg",
        "tile_size_m": "pos",
        "depression_depth_m": "nonneg",
        "edge_speed_loss": "unit",
        "edge_width_m": "pos",
    }
    _REQUIRED = (
        "rolling_coulomb", "rolling_viscous", "smoothing_speed_mps", "slip_base", "slip_per_traction",
        "slip_max", "lateral_creep", "disturbance_std_nm",
    )

    @property
    def tiled(self) -> bool:
        return self.tile_size_m is not None and (self.depression_depth_m > 0 or self.edge_speed_loss > 0)

    @classmethod
    def from_config(cls, name: str, d: Mapping, prefix: str) -> Surface:
        """Build from the mapping of one surface; a bad key or value is one ValueError naming
        ``<prefix>.<key>`` (e.g. ``terrain.tile_size_m must be > 0 (got 0.0)``)."""
        known = {f.name for f in fields(cls)} - {"name"}
        for key in d:
            if key not in known:
                raise ValueError(f"{prefix}.{key} is not a surface parameter (known: {', '.join(sorted(known))})")
        for key in cls._REQUIRED:
            if key not in d:
                raise ValueError(f"{prefix}.{key} is missing (every surface parameter must be given)")
        values: dict[str, float | None] = {}
        for key, value in d.items():
            if key == "tile_size_m" and value is None:
                values[key] = None
                continue
            values[key] = _checked(value, cls._RULES[key], f"{prefix}.{key}")
        s = cls(name=name, **values)
        if s.slip_base > s.slip_max:
            raise ValueError(f"{prefix}.slip_base must be <= slip_max = {s.slip_max} (got {s.slip_base})")
        if s.tile_size_m is not None and 2 * s.edge_width_m >= s.tile_size_m:
            raise ValueError(f"{prefix}.edge_width_m must be < tile_size_m / 2 = {s.tile_size_m / 2} (got {s.edge_width_m})")
        return s


def _checked(value, rule: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number (got {value!r})")
    value = float(value)
    if rule == "nonneg" and value < 0:
        raise ValueError(f"{where} must be >= 0 (got {value!r})")
    if rule == "pos" and value <= 0:
        raise ValueError(f"{where} must be > 0 (got {value!r})")
    if rule == "unit" and not 0 <= value < 1:
        raise ValueError(f"{where} must be in [0, 1) (got {value!r})")
    return value
