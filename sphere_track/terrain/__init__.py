"""Terrains as physics (issue 4): what the real floor adds to the nominal flat-floor plant.

One concept per module:

* ``surface``     — a floor material's coefficients (`Surface`; a config's are checked by the schema);
* ``effects``     — the pure math of each effect (rolling resistance, slope, tile-edge loss, slip);
* ``heightfield`` — the ground's height h(X, Y): a planar grade plus tiled depressions;
* ``regions``     — which surface lies where (`RegionMap`), hard for labels, smooth for the plant;
* ``disturbance`` — seeded band-limited (Ornstein–Uhlenbeck) disturbance, a function of time;
* ``base``        — `Terrain`: composes the above into the terms the plant folds into its RHS;
* ``config``      — `make_terrain`: the terrain group of ``conf/terrain`` → `Terrain` (or None for flat).

Terrain enters the plant only; planners and bottom controllers keep the nominal model, so the
difference is the uncertainty Δu = Δu_D + Δu_K of the paper's eq. 13–17.
"""

from sphere_track.terrain.base import Terrain
from sphere_track.terrain.config import make_terrain
from sphere_track.terrain.disturbance import OUDisturbance
from sphere_track.terrain.heightfield import HeightField
from sphere_track.terrain.regions import HalfPlane, RegionMap
from sphere_track.terrain.surface import Surface

__all__ = ["Terrain", "make_terrain", "OUDisturbance", "HeightField", "HalfPlane", "RegionMap", "Surface"]
