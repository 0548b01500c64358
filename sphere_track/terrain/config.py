"""The terrain group of ``conf/terrain`` → `Terrain` (None for the nominal flat floor).

Three shapes, checked by :mod:`sphere_track.schema.terrain`:

* ``nominal: true`` (flat): the plant is the nominal model;
* one surface everywhere (rubber, hollow_tiles, grass): the surface keys at the top level;
* several surfaces (varied): ``surfaces: {<name>: {surface keys}}`` plus the region map
  ``regions`` and ``blend_width_m``.

Both non-nominal shapes carry the ground-wide keys ``grade_x``, ``grade_y`` (planar slope) and
``disturbance_corr_time_s``.
"""

from __future__ import annotations

from collections.abc import Mapping

from sphere_track.model.params import RobotParams
from sphere_track.terrain.base import N_NOISE, Terrain
from sphere_track.terrain.disturbance import OUDisturbance
from sphere_track.terrain.regions import HalfPlane, RegionMap
from sphere_track.terrain.surface import Surface

_NOT_SURFACE = ("name", "description", "_target_", "nominal", "grade_x", "grade_y", "disturbance_corr_time_s")


def make_terrain(cfg: Mapping, robot: RobotParams, seed: int) -> Terrain | None:
    name = str(cfg["name"])
    if "_target_" in cfg:  # the user's own terrain (sphere_track.targets)
        from sphere_track.targets import instantiate

        return instantiate(cfg, "terrain", robot=robot, seed=seed)
    if cfg.get("nominal", False):
        return None
    grade = (float(cfg["grade_x"]), float(cfg["grade_y"]))
    if "surfaces" in cfg:
        surfaces = {str(s): Surface.from_config(str(s), sd) for s, sd in cfg["surfaces"].items()}
        regions = RegionMap.from_config(cfg["regions"], cfg["blend_width_m"])
    else:
        surface_cfg = {k: v for k, v in cfg.items() if k not in _NOT_SURFACE}
        surfaces = {name: Surface.from_config(name, surface_cfg)}
        regions = RegionMap([HalfPlane(name)], blend_width_m=1.0)
    noisy = any(s.disturbance_std_nm > 0 for s in surfaces.values())
    disturbance = OUDisturbance(seed, float(cfg["disturbance_corr_time_s"]), channels=N_NOISE) if noisy else None
    terrain = Terrain(name, surfaces, regions, robot, grade=grade, disturbance=disturbance)
    # everything Terrain.symbolic derives from (not the seed: the disturbance is an input n(t)),
    # so a compiled plant RHS is found again by it (sphere_track.compiled)
    terrain.cache_key = {k: v for k, v in cfg.items() if k not in ("description",)}
    return terrain
