"""The terrain group (conf/terrain), in its three shapes:

* ``nominal: true`` (flat): the plant is the nominal model, nothing may be added;
* one surface everywhere (rubber, hollow_tiles, grass): the surface keys at the top level;
* several surfaces (varied): ``surfaces: {name: {surface keys}}``, a region map ``regions`` and
  ``blend_width_m``.

The ground-wide keys (grade, disturbance correlation time) belong to both non-nominal shapes.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Optional, Union

from pydantic import Discriminator, Field, Tag, model_validator

from sphere_track.schema.component import UserTerrain
from sphere_track.schema.types import Finite, Fraction, Name, NonNegative, Positive, Schema, vec


class Surface(Schema):
    """One floor material (sphere_track.terrain.surface.Surface documents each coefficient)."""

    rolling_coulomb: NonNegative
    rolling_viscous: NonNegative
    smoothing_speed_mps: Positive
    slip_base: Fraction
    slip_per_traction: NonNegative
    slip_max: Fraction
    lateral_creep: NonNegative
    disturbance_std_nm: NonNegative
    tile_size_m: Optional[Positive] = None
    depression_depth_m: NonNegative = 0.0
    edge_speed_loss: Fraction = 0.0
    edge_width_m: Positive = 0.03

    @model_validator(mode="after")
    def _consistent(self):
        if self.slip_base > self.slip_max:
            raise ValueError(f"slip_base must be <= slip_max = {self.slip_max} (got {self.slip_base})")
        if self.tile_size_m is not None and 2 * self.edge_width_m >= self.tile_size_m:
            raise ValueError(f"edge_width_m must be < tile_size_m / 2 = {self.tile_size_m / 2} (got {self.edge_width_m})")
        return self

    def surface_keys(self) -> dict:
        return {k: getattr(self, k) for k in Surface.model_fields}


class Nominal(Schema):
    name: Name
    nominal: Literal[True]
    description: str = ""


class _Ground(Schema):
    name: Name
    nominal: Literal[False] = False
    description: str = ""
    grade_x: Finite
    grade_y: Finite
    disturbance_corr_time_s: Positive


class OneSurface(_Ground, Surface):
    """A single surface everywhere."""


class Region(Schema):
    """``n·(X, Y) ≥ offset`` → ``surface``; no normal: everywhere else."""

    surface: Name
    normal: Optional[vec(Finite, 2)] = None
    offset: Optional[Finite] = None

    @model_validator(mode="after")
    def _half_plane(self):
        if self.normal is None and self.offset is not None:
            raise ValueError("offset needs a normal")
        if self.normal is not None and math.hypot(*self.normal) == 0:
            raise ValueError(f"normal must be non-zero (got {self.normal})")
        return self


class MultiSurface(_Ground):
    surfaces: Annotated[dict[str, Surface], Field(min_length=1)]
    regions: Annotated[list[Region], Field(min_length=1)]
    blend_width_m: Positive

    @model_validator(mode="after")
    def _map(self):
        from sphere_track.terrain.regions import covers_plane, half_plane

        for i, r in enumerate(self.regions):
            if r.surface not in self.surfaces:
                raise ValueError(f"regions[{i}].surface {r.surface!r} is not a surface of this terrain "
                                 f"(known: {', '.join(self.surfaces)})")
        if not covers_plane([half_plane(r.surface, r.normal, r.offset) for r in self.regions]):
            raise ValueError("regions do not cover the plane (add a last entry with only `surface:` for the rest)")
        return self


def _shape(v) -> str:
    if isinstance(v, dict):
        if "_target_" in v:
            return "user"
        if v.get("nominal") is True:
            return "nominal"
        return "surfaces" if "surfaces" in v else "surface"
    if isinstance(v, UserTerrain):
        return "user"
    return "nominal" if isinstance(v, Nominal) else ("surfaces" if isinstance(v, MultiSurface) else "surface")


Terrain = Annotated[
    Union[Annotated[Nominal, Tag("nominal")], Annotated[OneSurface, Tag("surface")],
          Annotated[MultiSurface, Tag("surfaces")], Annotated[UserTerrain, Tag("user")]],
    Discriminator(_shape),
]
