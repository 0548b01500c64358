"""JSON schemas for the run log.

Foxglove recognises its built-in message types by *schema name* only, so the three
geometry schemas below carry Foxglove's names verbatim (``foxglove.PoseInFrame``,
``foxglove.PosesInFrame``, ``foxglove.FrameTransform``).  The JSON Schema bodies are
written here from Foxglove's published field definitions (timestamp {sec, nsec},
frame_id, pose {position {x,y,z}, orientation {x,y,z,w}}, ...); they are documentation
for readers of the file, Foxglove itself does not validate against them.

Scalar series use our own ``sphere_track.*`` names: Foxglove's Plot panel plots any
numeric field of any JSON message, so a flat object of numbers is all that is needed.
Numeric fields are typed ``["number", "null"]`` because non-finite floats are written as
JSON ``null`` (JSON has no NaN/Infinity literals).
"""

from __future__ import annotations

import json
from typing import Any

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

POSE_IN_FRAME = "foxglove.PoseInFrame"
POSES_IN_FRAME = "foxglove.PosesInFrame"
FRAME_TRANSFORM = "foxglove.FrameTransform"
FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"

FOXGLOVE_SCHEMA_NAMES = (POSE_IN_FRAME, POSES_IN_FRAME, FRAME_TRANSFORM, FRAME_TRANSFORMS, SCENE_UPDATE)

# Custom schema names for the scalar topics the toolkit writes.  Unlisted topics get a
# name derived from the topic (see ``scalar_schema_name``).
SCALAR_SCHEMA_NAMES: dict[str, str] = {
    "/tracking/distance": "sphere_track.Distance",
    "/planner/command": "sphere_track.Command",
    "/planner/uncertainty": "sphere_track.Uncertainty",
    "/planner/solver": "sphere_track.SolverStats",
    "/plant/state": "sphere_track.PlantState",
    "/terrain/region": "sphere_track.TerrainRegion",
}

# Nullable number: the writer maps NaN/inf to null.
_NUMBER: dict[str, Any] = {"type": ["number", "null"]}


def _time() -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "description": "Time of the sample: the run's wall-clock start (Unix epoch) plus its "
        "simulated time (seconds and nanoseconds)",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }


def _vector3(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "foxglove.Vector3",
        "description": description,
        "properties": {k: dict(_NUMBER) for k in ("x", "y", "z")},
    }


def _quaternion(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "foxglove.Quaternion",
        "description": description,
        "properties": {k: dict(_NUMBER) for k in ("x", "y", "z", "w")},
    }


def _pose(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "foxglove.Pose",
        "description": description,
        "properties": {
            "position": _vector3("Position in the frame (m)"),
            "orientation": _quaternion("Orientation in the frame"),
        },
    }


def pose_in_frame_schema() -> dict[str, Any]:
    return {
        "title": POSE_IN_FRAME,
        "description": "One timestamped pose in a named frame",
        "type": "object",
        "properties": {
            "timestamp": _time(),
            "frame_id": {"type": "string", "description": "Frame the pose is expressed in"},
            "pose": _pose("Pose of the object"),
        },
    }


def poses_in_frame_schema() -> dict[str, Any]:
    return {
        "title": POSES_IN_FRAME,
        "description": "A timestamped list of poses in a named frame",
        "type": "object",
        "properties": {
            "timestamp": _time(),
            "frame_id": {"type": "string", "description": "Frame the poses are expressed in"},
            "poses": {
                "type": "array",
                "description": "Poses, in order",
                "items": _pose("One pose of the list"),
            },
        },
    }


def frame_transform_schema() -> dict[str, Any]:
    return {
        "title": FRAME_TRANSFORM,
        "description": "Transform from a parent frame to a child frame at one time",
        "type": "object",
        "properties": {
            "timestamp": _time(),
            "parent_frame_id": {"type": "string", "description": "Parent frame name"},
            "child_frame_id": {"type": "string", "description": "Child frame name"},
            "translation": _vector3("Child origin expressed in the parent frame (m)"),
            "rotation": _quaternion("Rotation from parent to child"),
        },
    }


def frame_transforms_schema() -> dict[str, Any]:
    one = frame_transform_schema()
    one.pop("title")
    return {
        "title": FRAME_TRANSFORMS,
        "description": "Several transforms between frames at one time",
        "type": "object",
        "properties": {"transforms": {"type": "array", "items": one}},
    }


def scene_update_schema() -> dict[str, Any]:
    """Top level of Foxglove's SceneUpdate; the primitives inside the entities (spheres,
    cylinders, lines, triangles, texts) follow Foxglove's field names (sphere_track.log.scene)."""
    entity = {
        "type": "object",
        "title": "foxglove.SceneEntity",
        "properties": {
            "timestamp": _time(),
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                          "nsec": {"type": "integer"}}},
            "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array", "items": {"type": "object"}},
            **{k: {"type": "array", "items": {"type": "object"}}
               for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models")},
        },
    }
    return {
        "title": SCENE_UPDATE,
        "description": "Entities to add or replace in the 3D scene, and deletions",
        "type": "object",
        "properties": {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": entity},
        },
    }


def scalar_schema_name(topic: str) -> str:
    """Schema name for a scalar topic: the table above, else CamelCase of the topic path.

    ``/foo/bar_baz`` -> ``sphere_track.FooBarBaz``.
    """
    if topic in SCALAR_SCHEMA_NAMES:
        return SCALAR_SCHEMA_NAMES[topic]
    parts = [p for p in topic.replace("-", "_").split("/") if p]
    camel = "".join(w[:1].upper() + w[1:] for p in parts for w in p.split("_") if w)
    return f"sphere_track.{camel or 'Scalars'}"


def scalar_schema(name: str, fields: dict[str, Any]) -> dict[str, Any]:
    """A flat object schema built from the first message's fields.

    Later messages may add fields; JSON Schema allows extra properties by default, so
    the schema stays valid without being re-registered.
    """
    props: dict[str, Any] = {"timestamp": _time()}
    for key, value in fields.items():
        if isinstance(value, str):
            props[key] = {"type": ["string", "null"]}
        elif isinstance(value, (bool, int)) and not isinstance(value, float):
            props[key] = {"type": ["integer", "null"]}
        else:
            props[key] = dict(_NUMBER)
    return {"title": name, "type": "object", "properties": props}


def encode_schema(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":"), sort_keys=True).encode("utf-8")
