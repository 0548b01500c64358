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

import casadi as ca
import numpy as np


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
        d = self.normal[0] * X + self.normal[1] * Y - self.offset  # normal is unit length
        return 0.5 * (1 + ca.tanh(d / width))


class RegionMap:
    def __init__(self, entries: Sequence[HalfPlane], blend_width_m: float, prefix: str = "terrain") -> None:
        if not entries:
            raise ValueError(f"{prefix}.regions must list at least one region")
        self.entries = tuple(entries)
        self.blend_width_m = float(blend_width_m)
        if not _covers_plane(self.entries):
            raise ValueError(f"{prefix}.regions do not cover the plane (add a last entry with only `surface:` for the rest)")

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
    def from_config(cls, entries: Sequence[Mapping], blend_width_m, known: Sequence[str], prefix: str) -> RegionMap:
        if isinstance(blend_width_m, bool) or not isinstance(blend_width_m, (int, float)) or not math.isfinite(blend_width_m) or blend_width_m <= 0:
            raise ValueError(f"{prefix}.blend_width_m must be > 0 (got {blend_width_m!r})")
        if not isinstance(entries, Sequence) or isinstance(entries, str):
            raise ValueError(f"{prefix}.regions must be a list of {{surface, normal, offset}} (got {entries!r})")
        out = []
        for i, e in enumerate(entries):
            where = f"{prefix}.regions[{i}]"
            if not isinstance(e, Mapping) or "surface" not in e:
                raise ValueError(f"{where} must be a mapping with a `surface` key (got {e!r})")
            extra = set(e) - {"surface", "normal", "offset"}
            if extra:
                raise ValueError(f"{where}.{sorted(extra)[0]} is not a region key (known: surface, normal, offset)")
            if e["surface"] not in known:
                raise ValueError(f"{where}.surface {e['surface']!r} is not a surface of this terrain (known: {', '.join(known)})")
            if "normal" not in e:
                if "offset" in e:
                    raise ValueError(f"{where}.offset needs a normal")
                out.append(HalfPlane(str(e["surface"])))
                continue
            n = e["normal"]
            if not isinstance(n, Sequence) or len(n) != 2 or not all(_finite(v) for v in n):
                raise ValueError(f"{where}.normal must be [n_X, n_Y] of 2 finite numbers (got {n!r})")
            norm = math.hypot(float(n[0]), float(n[1]))
            if norm == 0:
                raise ValueError(f"{where}.normal must be non-zero (got {list(n)!r})")
            c = e.get("offset", 0.0)
            if not _finite(c):
                raise ValueError(f"{where}.offset must be a finite number (got {c!r})")
            out.append(HalfPlane(str(e["surface"]), (float(n[0]) / norm, float(n[1]) / norm), float(c) / norm))
        return cls(out, float(blend_width_m), prefix)


def _finite(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def _covers_plane(entries: Sequence[HalfPlane]) -> bool:
    """The union of closed half-planes n_i·p ≥ c_i is the plane iff no point lies strictly
    outside all of them, i.e. the LP  max s  s.t.  n_i·p + s ≤ c_i,  s ≤ 1  has optimum s ≤ 0."""
    if any(e.normal is None for e in entries):
        return True
    from scipy.optimize import linprog

    A = np.array([[e.normal[0], e.normal[1], 1.0] for e in entries])
    b = np.array([e.offset for e in entries])
    res = linprog(c=[0.0, 0.0, -1.0], A_ub=A, b_ub=b, bounds=[(None, None), (None, None), (None, 1.0)], method="highs")
    return bool(res.status == 0 and -res.fun <= 1e-9)
