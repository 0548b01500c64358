"""What Foxglove's 3D panel draws: the robot's frames and shapes, and the ground's regions and tiles.

Pure functions from plain numbers to Foxglove message dicts (``foxglove.FrameTransform``,
``foxglove.SceneUpdate``); the writer encodes them. Nothing here knows a planner or a terrain
object: the ground is described by the terrain group's plain config values.

Frames (a tree Foxglove resolves from /tf and /robot/joints):

* ``world`` → ``robot``: ground contact point (X, Y, 0) and heading φ (eq. 2's pose);
* ``robot`` → ``body``: the shell centre, R above the contact point, leaning by q_r about the
  heading (+x of ``robot``);
* ``body`` → ``shell``: the shell turned by its rolling angle θ about the main axle (+y of
  ``body``), so the painted great circles roll with v = Rθ̇;
* ``body`` → ``pendulum``: pendulum pitch α about the axle, then its roll β about the heading.

The robot's shapes are attached to those frames (``frame_locked``), so they move with each
transform and need sending only now and then (a live viewer that joins late must get them too).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from sphere_track.numbers import is_number

# Colours as Foxglove wants them: r, g, b, a in [0, 1].
SHELL_RGBA = (0.55, 0.75, 0.95, 0.25)
SHELL_LINE_RGBA = (0.10, 0.30, 0.60, 1.0)
PENDULUM_RGBA = (0.85, 0.35, 0.10, 1.0)
AXLE_RGBA = (0.25, 0.25, 0.25, 1.0)
JOINT_RGBA = (0.15, 0.15, 0.15, 0.9)
HOLLOW_RGBA = (0.20, 0.20, 0.20, 0.35)
# One colour per surface name the conf/terrain group uses; others get a neutral grey.
SURFACE_RGBA = {
    "flat": (0.85, 0.80, 0.70, 0.6),
    "rubber": (0.45, 0.25, 0.25, 0.6),
    "grass": (0.30, 0.65, 0.25, 0.6),
    "hollow_tiles": (0.70, 0.70, 0.68, 0.6),
}
DEFAULT_SURFACE_RGBA = (0.6, 0.6, 0.6, 0.5)

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN = {"x": 0.0, "y": 0.0, "z": 0.0}


def color(rgba: Sequence[float]) -> dict[str, float]:
    r, g, b, a = rgba
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a·b of (x, y, z, w) quaternions: rotate by b, then by a."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def axis_quat_parts(axis: str, s: Any, c: Any) -> tuple[Any, Any, Any, Any]:
    """(x, y, z, w) of a rotation about the unit axis "x", "y" or "z" given s = sin(angle/2) and
    c = cos(angle/2) (numbers, or numpy arrays of them: the run log encodes joints in batches)."""
    return {"x": (s, 0.0, 0.0, c), "y": (0.0, s, 0.0, c), "z": (0.0, 0.0, s, c)}[axis]


def axis_quat(axis: str, angle: float) -> tuple[float, float, float, float]:
    """Rotation by ``angle`` (rad) about the unit axis "x", "y" or "z", as (x, y, z, w)."""
    return axis_quat_parts(axis, math.sin(0.5 * angle), math.cos(0.5 * angle))


def _q(q: Sequence[float]) -> dict[str, float]:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def transform(stamp: dict[str, int], parent: str, child: str, xyz: Sequence[float],
              q: Sequence[float]) -> dict[str, Any]:
    """One ``foxglove.FrameTransform`` message."""
    return {"timestamp": stamp, "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2])},
            "rotation": _q(q)}


def joint_transforms(stamp: dict[str, int], R: float, theta: float, alpha: float, q_r: float,
                     beta: float) -> list[dict[str, Any]]:
    """robot → body → shell / pendulum for one sample of the joints q = [θ, α, q_r, β] (eq. 3)."""
    return joint_transforms_q(stamp, R, axis_quat("x", q_r), axis_quat("y", theta),
                              quat_mul(axis_quat("y", alpha), axis_quat("x", beta)))


def joint_transforms_q(stamp: dict[str, int], R: float, body: Sequence, shell: Sequence,
                       pendulum: Sequence) -> list[dict[str, Any]]:
    """The three joint transforms from their rotations: the body's lean (about x), the shell's
    rolling (about y) and the pendulum's pitch-then-roll, each (x, y, z, w)."""
    return [
        transform(stamp, "robot", "body", (0.0, 0.0, R), body),
        transform(stamp, "body", "shell", (0.0, 0.0, 0.0), shell),
        transform(stamp, "body", "pendulum", (0.0, 0.0, 0.0), pendulum),
    ]


def _pose(xyz: Sequence[float] = (0.0, 0.0, 0.0), q: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> dict[str, Any]:
    return {"position": {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2])}, "orientation": _q(q)}


def _circle(radius: float, plane: str, n: int = 48) -> list[dict[str, float]]:
    """A closed great circle of the shell: "xz" (rolls visibly), "xy" (equator), "yz"."""
    pts = []
    for i in range(n + 1):
        a = 2 * math.pi * i / n
        u, v = radius * math.cos(a), radius * math.sin(a)
        pts.append({"xz": {"x": u, "y": 0.0, "z": v}, "xy": {"x": u, "y": v, "z": 0.0},
                    "yz": {"x": 0.0, "y": u, "z": v}}[plane])
    return pts


def _entity(stamp: dict[str, int], frame: str, eid: str, **shapes: Any) -> dict[str, Any]:
    out = {"timestamp": stamp, "frame_id": frame, "id": eid, "lifetime": {"sec": 0, "nsec": 0},
           "frame_locked": True, "metadata": []}
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        out[kind] = shapes.get(kind, [])
    return out


def robot_entities(stamp: dict[str, int], R: float, pendulum_length_m: float) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` of the robot: a see-through shell of radius R with three painted
    great circles (the one across the axle shows the rolling), the main axle, and the pendulum
    (rod and bob at its centre of mass)."""
    d = 2.0 * R
    shell = _entity(
        stamp, "shell", "shell",
        spheres=[{"pose": _pose(), "size": {"x": d, "y": d, "z": d}, "color": color(SHELL_RGBA)}],
        lines=[{"type": 0, "pose": _pose(), "thickness": 0.02 if plane == "xz" else 0.01,
                "scale_invariant": False, "points": _circle(R, plane), "color": color(SHELL_LINE_RGBA),
                "colors": [], "indices": []} for plane in ("xz", "xy", "yz")],
    )
    axle = _entity(stamp, "body", "axle", cylinders=[{
        "pose": _pose(q=axis_quat("x", math.pi / 2)), "size": {"x": 0.04, "y": 0.04, "z": d},
        "bottom_scale": 1.0, "top_scale": 1.0, "color": color(AXLE_RGBA)}])
    L = float(pendulum_length_m)
    pendulum = _entity(
        stamp, "pendulum", "pendulum",
        cylinders=[{"pose": _pose((0.0, 0.0, -0.5 * L)), "size": {"x": 0.03, "y": 0.03, "z": L},
                    "bottom_scale": 1.0, "top_scale": 1.0, "color": color(PENDULUM_RGBA)}],
        spheres=[{"pose": _pose((0.0, 0.0, -L)), "size": {"x": 0.12, "y": 0.12, "z": 0.12},
                  "color": color(PENDULUM_RGBA)}],
    )
    return {"deletions": [], "entities": [shell, axle, pendulum]}


# --- the ground -------------------------------------------------------------------------------------

Polygon = list[tuple[float, float]]
HalfPlaneSpec = tuple[tuple[float, float], float]  # (normal, offset): normal·p ≥ offset


def clip(poly: Polygon, normal: Sequence[float], offset: float) -> Polygon:
    """Sutherland–Hodgman: the part of a convex polygon where normal·p ≥ offset."""
    out: Polygon = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        dp = normal[0] * p[0] + normal[1] * p[1] - offset
        dq = normal[0] * q[0] + normal[1] * q[1] - offset
        if dp >= 0:
            out.append(p)
        if (dp >= 0) != (dq >= 0):
            s = dp / (dp - dq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def region_polygons(regions: Sequence[Mapping], extent: tuple[float, float, float, float]) -> list[tuple[str, Polygon]]:
    """The ground rectangle ``(x0, y0, x1, y1)`` cut into the regions of a first-match-wins map of
    half-planes (terrain group's ``regions``): region i is where entry i holds and no earlier one
    does. Each piece is an intersection of half-planes, hence convex."""
    x0, y0, x1, y1 = extent
    rect: Polygon = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    earlier: list[HalfPlaneSpec] = []
    out = []
    for entry in regions:
        poly = list(rect)
        for nrm, off in earlier:  # not in an earlier region: −n·p > −c
            poly = clip(poly, (-nrm[0], -nrm[1]), -off)
        normal = entry.get("normal")
        if normal is not None:
            norm = math.hypot(*normal) or 1.0
            nrm = (normal[0] / norm, normal[1] / norm)
            off = float(entry.get("offset", 0.0)) / norm
            poly = clip(poly, nrm, off)
            earlier.append((nrm, off))
        if len(poly) >= 3:
            out.append((str(entry["surface"]), poly))
        if normal is None:
            break  # "everywhere else": nothing after it can match
    return out


def _triangles(poly: Polygon, z: float) -> list[dict[str, float]]:
    pts = []
    for i in range(1, len(poly) - 1):  # a fan: the pieces are convex
        for x, y in (poly[0], poly[i], poly[i + 1]):
            pts.append({"x": x, "y": y, "z": z})
    return pts


def _tile_lines(extent: tuple[float, float, float, float], L: float, z: float) -> list[dict[str, float]]:
    x0, y0, x1, y1 = extent
    pts = []
    i = math.ceil(x0 / L)
    while i * L <= x1:
        pts += [{"x": i * L, "y": y0, "z": z}, {"x": i * L, "y": y1, "z": z}]
        i += 1
    j = math.ceil(y0 / L)
    while j * L <= y1:
        pts += [{"x": x0, "y": j * L, "z": z}, {"x": x1, "y": j * L, "z": z}]
        j += 1
    return pts


def _hollows(extent: tuple[float, float, float, float], L: float, z: float) -> list[dict[str, Any]]:
    """One disc per tile at its centre, where the height field's depression is deepest."""
    x0, y0, x1, y1 = extent
    out = []
    i0, i1 = math.floor(x0 / L), math.ceil(x1 / L)
    j0, j1 = math.floor(y0 / L), math.ceil(y1 / L)
    for i in range(i0, i1):
        for j in range(j0, j1):
            cx, cy = (i + 0.5) * L, (j + 0.5) * L
            if x0 <= cx <= x1 and y0 <= cy <= y1:
                out.append({"pose": _pose((cx, cy, z)), "size": {"x": 0.4 * L, "y": 0.4 * L, "z": 0.002},
                            "bottom_scale": 1.0, "top_scale": 1.0, "color": color(HOLLOW_RGBA)})
    return out


def ground_extent(xs: Sequence[float], ys: Sequence[float], margin_m: float = 2.0) -> tuple[float, float, float, float]:
    """A rectangle around the reference path with a margin, so the robot never leaves the drawn ground."""
    return (min(xs) - margin_m, min(ys) - margin_m, max(xs) + margin_m, max(ys) + margin_m)


def _surfaces(terrain: Mapping) -> tuple[list[Mapping], dict[str, Mapping]]:
    """The region list and per-surface values of a terrain config, both shapes (one surface, many)."""
    name = str(terrain.get("name", "ground"))
    if "surfaces" in terrain:
        return list(terrain.get("regions") or [{"surface": name}]), dict(terrain["surfaces"])
    return [{"surface": name}], {name: terrain}


def terrain_entities(stamp: dict[str, int], terrain: Mapping,
                     extent: tuple[float, float, float, float], max_hollows: int = 4000) -> dict[str, Any]:
    """``foxglove.SceneUpdate`` of the ground in ``world``: each region of the terrain map as a
    coloured patch, and on tiled surfaces the joints (lines) and the hollows (discs, while there
    are at most ``max_hollows`` of them) clipped to that region's patch bounding box."""
    regions, surfaces = _surfaces(terrain)
    entities = []
    for k, (surface, poly) in enumerate(region_polygons(regions, extent)):
        rgba = SURFACE_RGBA.get(surface, DEFAULT_SURFACE_RGBA)
        shapes: dict[str, Any] = {"triangles": [{"pose": _pose(), "points": _triangles(poly, -0.002),
                                                 "color": color(rgba), "colors": [], "indices": []}],
                                  "texts": [{"pose": _pose((poly[0][0] + 0.3, poly[0][1] + 0.3, 0.01)),
                                             "billboard": True, "font_size": 14.0, "scale_invariant": True,
                                             "color": color((0, 0, 0, 1)), "text": surface.replace("_", " ")}]}
        tile = (surfaces.get(surface) or {}).get("tile_size_m")
        if is_number(tile) and tile > 0:
            xs, ys = [p[0] for p in poly], [p[1] for p in poly]
            box = (min(xs), min(ys), max(xs), max(ys))
            shapes["lines"] = [{"type": 2, "pose": _pose(), "thickness": 0.01, "scale_invariant": False,
                                "points": _tile_lines(box, float(tile), 0.0), "color": color(JOINT_RGBA),
                                "colors": [], "indices": []}]
            n = ((box[2] - box[0]) / tile) * ((box[3] - box[1]) / tile)
            if n <= max_hollows:
                shapes["cylinders"] = _hollows(box, float(tile), 0.0)
        e = _entity(stamp, "world", f"region_{k}_{surface}", **shapes)
        e["frame_locked"] = False
        e["metadata"] = [{"key": "surface", "value": surface}]
        entities.append(e)
    return {"deletions": [], "entities": entities}
