"""Which surface lies where: a region map over (X, Y) made of half-planes, first match wins.

The map is a config value (``regions`` of the terrain group): a list of entries
``{surface: <name>, normal: [n_X, n_Y], offset: c}`` meaning "n·(X, Y) ≥ c", or just
``{surface: <name>}`` for "everywhere else". The label a point gets (Observation.region) is
the first entry that contains it; the plant sees the same map blended smoothly over
``blend_width_m`` so the integrator never meets a discontinuity.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class HalfPlane:
    surface: str
    normal: tuple[float, float] | None = None  # None: the whole plane
    offset: float = 0.0

    def contains(self, x: float, y: float) -> bool:
        if self.normal is None:
            return True
        return self.normal[0] * x + self.normal[1] * y >= self.offset

    def membership(self, X, Y, width: float):
        """Smooth indicator in [0, 1]: ½(1 + tanh(signed distance / width))."""
        if self.normal is None:
            return 1.0
        import casadi as ca  # here, not at import: the config schema checks maps without CasADi

        d = self.normal[0] * X + self.normal[1] * Y - self.offset  # normal is unit length
        return 0.5 * (1 + ca.tanh(d / width))


def half_plane(surface: str, normal: Sequence[float] | None = None, offset: float | None = None) -> HalfPlane:
    """The entry "n·(X, Y) ≥ offset → surface" with n scaled to unit length (the smooth membership
    needs a true signed distance); no normal: everywhere."""
    if normal is None:
        return HalfPlane(str(surface))
    n = math.hypot(float(normal[0]), float(normal[1]))
    return HalfPlane(str(surface), (float(normal[0]) / n, float(normal[1]) / n), float(offset or 0.0) / n)


class RegionMap:
    """First match wins; the config schema (sphere_track.schema.terrain) checks that the entries
    name known surfaces and cover the plane (:func:`covers_plane`)."""

    def __init__(self, entries: Sequence[HalfPlane], blend_width_m: float) -> None:
        self.entries = tuple(entries)
        self.blend_width_m = float(blend_width_m)

    @property
    def surfaces(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(e.surface for e in self.entries))

    def region(self, x: float, y: float) -> str:
        for e in self.entries:
            if e.contains(x, y):
                return e.surface
        raise AssertionError("unreachable: the map was checked to cover the plane")

    def weights(self, X, Y) -> dict[str, object]:
        """Smooth weight of each surface at (X, Y), summing to 1 (first match wins, blended)."""
        remaining = 1.0
        out: dict[str, object] = {name: 0.0 for name in self.surfaces}
        for e in self.entries:
            m = e.membership(X, Y, self.blend_width_m)
            out[e.surface] = out[e.surface] + remaining * m
            remaining = remaining * (1 - m)
        total = sum(out.values())  # < 1 only where the half-planes' union is blended at its edge
        return {k: v / total for k, v in out.items()}

    @classmethod
    def from_config(cls, entries: Sequence[Mapping], blend_width_m: float) -> RegionMap:
        return cls([half_plane(e["surface"], e.get("normal"), e.get("offset")) for e in entries], blend_width_m)


def covers_plane(entries: Sequence[HalfPlane]) -> bool:
    """The union of closed half-planes n_i·p ≥ c_i is the plane iff no point lies strictly
    outside all of them, i.e. the LP  max s  s.t.  n_i·p + s ≤ c_i,  s ≤ 1  has optimum s ≤ 0."""
    if any(e.normal is None for e in entries):
        return True
    import numpy as np  # here: the schema checks a map with a catch-all entry without NumPy
    from scipy.optimize import linprog

    A = np.array([[e.normal[0], e.normal[1], 1.0] for e in entries])
    b = np.array([e.offset for e in entries])
    res = linprog(c=[0.0, 0.0, -1.0], A_ub=A, b_ub=b, bounds=[(None, None), (None, None), (None, 1.0)], method="highs")
    return bool(res.status == 0 and -res.fun <= 1e-9)
