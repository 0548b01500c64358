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

from __future__ import annotations

import importlib

# The package's names, each imported from its module on first use (PEP 562): the config schema
# reads ``sphere_track.terrain.regions`` to check a terrain map, and importing the package must
# not import CasADi and NumPy for that (``base`` does; ~0.2 s of ``sphere-track config``).
_WHERE = {"Terrain": "base", "make_terrain": "config", "OUDisturbance": "disturbance",
          "HeightField": "heightfield", "HalfPlane": "regions", "RegionMap": "regions", "Surface": "surface"}
__all__ = list(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
