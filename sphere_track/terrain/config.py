"""The terrain group of ``conf/terrain`` → `Terrain` (None for the nominal flat floor).

Two shapes, both plain mappings:

* one surface everywhere (rubber, hollow_tiles, grass): the surface keys at the top level,
  e.g. ``terrain.rolling_coulomb``;
* several surfaces (varied): ``surfaces: {<name>: {surface keys}}`` plus the region map
  ``regions`` and ``blend_width_m``.

Both carry the ground-wide keys ``grade_x``, ``grade_y`` (planar slope) and
``disturbance_corr_time_s``. ``nominal: true`` (flat) means the plant is the nominal model.
Every bad value is one ValueError naming the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from sphere_track.model.params import RobotParams
from sphere_track.terrain.base import N_NOISE, Terrain
from sphere_track.terrain.disturbance import OUDisturbance
from sphere_track.terrain.regions import HalfPlane, RegionMap
from sphere_track.terrain.surface import Surface

_GROUND_KEYS = ("grade_x", "grade_y", "disturbance_corr_time_s")
_META_KEYS = ("name", "description", "_target_")


def make_terrain(cfg: Mapping, robot: RobotParams, seed: int, prefix: str = "terrain") -> Terrain | None:
    name = cfg.get("name")
    if not isinstance(name, str) or not name:
        raise ValueError(f"{prefix}.name must be a non-empty string (got {name!r})")
    if cfg.get("nominal", False) is True:
        extra = [k for k in cfg if k not in (*_META_KEYS, "nominal")]
        if extra:
            raise ValueError(f"{prefix}.{extra[0]} cannot be set on a nominal terrain (nominal: true adds nothing)")
        return None
    if "nominal" in cfg and cfg["nominal"] is not False:
        raise ValueError(f"{prefix}.nominal must be true or false (got {cfg['nominal']!r})")

    for key in _GROUND_KEYS:
        if key not in cfg:
            raise ValueError(f"{prefix}.{key} is missing")
    grade = tuple(_finite(cfg[k], f"{prefix}.{k}") for k in ("grade_x", "grade_y"))
    corr = _finite(cfg["disturbance_corr_time_s"], f"{prefix}.disturbance_corr_time_s")
    if corr <= 0:
        raise ValueError(f"{prefix}.disturbance_corr_time_s must be > 0 (got {corr!r})")

    if "surfaces" in cfg:
        allowed = {*_META_KEYS, "nominal", *_GROUND_KEYS, "surfaces", "regions", "blend_width_m"}
        for key in cfg:
            if key not in allowed:
                raise ValueError(f"{prefix}.{key} is not a key of a multi-surface terrain (known: {', '.join(sorted(allowed))})")
        raw = cfg["surfaces"]
        if not isinstance(raw, Mapping) or not raw:
            raise ValueError(f"{prefix}.surfaces must be a non-empty mapping of surface name -> parameters")
        surfaces = {}
        for sname, sd in raw.items():
            if not isinstance(sd, Mapping):
                raise ValueError(f"{prefix}.surfaces.{sname} must be a mapping of surface parameters (got {sd!r})")
            surfaces[str(sname)] = Surface.from_config(str(sname), sd, f"{prefix}.surfaces.{sname}")
        if "regions" not in cfg:
            raise ValueError(f"{prefix}.regions is missing (a multi-surface terrain needs a region map)")
        if "blend_width_m" not in cfg:
            raise ValueError(f"{prefix}.blend_width_m is missing")
        regions = RegionMap.from_config(cfg["regions"], cfg["blend_width_m"], tuple(surfaces), prefix)
    else:
        surface_cfg = {k: v for k, v in cfg.items() if k not in (*_META_KEYS, "nominal", *_GROUND_KEYS)}
        surfaces = {name: Surface.from_config(name, surface_cfg, prefix)}
        regions = RegionMap([HalfPlane(name)], blend_width_m=1.0, prefix=prefix)

    noisy = any(s.disturbance_std_nm > 0 for s in surfaces.values())
    disturbance = OUDisturbance(seed, corr, channels=N_NOISE) if noisy else None
    return Terrain(name, surfaces, regions, robot, grade=grade, disturbance=disturbance)


def _finite(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number (got {value!r})")
    return float(value)
