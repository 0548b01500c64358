"""The 3D view's shapes (sphere_track.log.scene): pure geometry, checked by numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sphere_track.log import scene

STAMP = {"sec": 1, "nsec": 0}


def _rotate(q, v):
    """v rotated by the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    qv = np.array([x, y, z])
    v = np.asarray(v, float)
    return v + 2 * np.cross(qv, np.cross(qv, v) + w * v)


def _area(poly):
    xs, ys = np.array(poly).T
    return 0.5 * abs(np.dot(xs, np.roll(ys, -1)) - np.dot(ys, np.roll(xs, -1)))


def test_varied_map_splits_the_ground_at_x_zero_first_match_wins():
    regions = [{"surface": "rubber", "normal": [1.0, 0.0], "offset": 0.0}, {"surface": "grass"}]
    parts = scene.region_polygons(regions, (-10.0, -4.0, 8.0, 4.0))
    assert [s for s, _ in parts] == ["rubber", "grass"]
    (_, rubber), (_, grass) = parts
    assert min(x for x, _ in rubber) == pytest.approx(0.0) and _area(rubber) == pytest.approx(8 * 8)
    assert max(x for x, _ in grass) == pytest.approx(0.0) and _area(grass) == pytest.approx(10 * 8)


def test_an_unnormalised_normal_cuts_at_the_same_line():
    parts = scene.region_polygons([{"surface": "a", "normal": [0.0, 2.0], "offset": 2.0}, {"surface": "b"}],
                                  (0.0, 0.0, 4.0, 4.0))
    assert _area(parts[0][1]) == pytest.approx(4 * 3)  # 2y >= 2  <=>  y >= 1


def test_hollow_tiles_draw_joints_and_one_hollow_per_tile():
    cfg = {"name": "hollow_tiles", "tile_size_m": 0.5}
    upd = scene.terrain_entities(STAMP, cfg, (0.0, 0.0, 2.0, 1.0))
    (e,) = upd["entities"]
    assert e["frame_id"] == "world" and e["metadata"] == [{"key": "surface", "value": "hollow_tiles"}]
    assert len(e["cylinders"]) == 4 * 2
    joints = e["lines"][0]["points"]
    assert len(joints) == 2 * (5 + 3)  # x = 0, 0.5, ..., 2 and y = 0, 0.5, 1, two ends each
    assert len(e["triangles"][0]["points"]) == 6  # the rectangle as two triangles


def test_untiled_ground_has_no_joints():
    (e,) = scene.terrain_entities(STAMP, {"name": "grass", "tile_size_m": None}, (0, 0, 5, 5))["entities"]
    assert e["lines"] == [] and e["cylinders"] == []


def test_joint_frames_roll_the_shell_and_swing_the_pendulum():
    R = 0.4
    body, shell, pend = scene.joint_transforms(STAMP, R, theta=math.pi / 2, alpha=0.3, q_r=0.1, beta=0.0)
    assert (body["parent_frame_id"], body["child_frame_id"]) == ("robot", "body")
    assert body["translation"] == {"x": 0.0, "y": 0.0, "z": R}
    q = [shell["rotation"][k] for k in "xyzw"]
    # a quarter turn of rolling forward takes the shell's top point to the front (+x)
    assert np.allclose(_rotate(q, [0, 0, R]), [R, 0, 0], atol=1e-12)
    qp = [pend["rotation"][k] for k in "xyzw"]
    tip = _rotate(qp, [0, 0, -1.0])
    assert np.allclose(tip, [-math.sin(0.3), 0, -math.cos(0.3)], atol=1e-12)
    lean = [body["rotation"][k] for k in "xyzw"]
    assert np.allclose(_rotate(lean, [0, 0, 1.0]), [0, -math.sin(0.1), math.cos(0.1)], atol=1e-12)


def test_robot_shapes_are_frame_locked_to_their_frames():
    upd = scene.robot_entities(STAMP, 0.4, 0.27)
    by_id = {e["id"]: e for e in upd["entities"]}
    assert {k: e["frame_id"] for k, e in by_id.items()} == {"shell": "shell", "axle": "body", "pendulum": "pendulum"}
    assert all(e["frame_locked"] for e in by_id.values())
    assert by_id["shell"]["spheres"][0]["size"] == {"x": 0.8, "y": 0.8, "z": 0.8}
    ring = by_id["shell"]["lines"][0]["points"]
    assert max(math.hypot(p["x"], p["z"]) for p in ring) == pytest.approx(0.4)
    assert by_id["pendulum"]["spheres"][0]["pose"]["position"]["z"] == pytest.approx(-0.27)


# Foxglove's own typed messages (foxglove-sdk) as the referee of our JSON field names: each dict is
# rebuilt as the SDK's message class, whose constructor rejects any field Foxglove does not have.
def _sdk_classes():
    import foxglove.messages as fm

    return fm, {
        "pose": fm.Pose, "position": fm.Vector3, "orientation": fm.Quaternion, "size": fm.Vector3,
        "color": fm.Color, "colors": fm.Color, "points": fm.Point3, "timestamp": fm.Timestamp,
        "lifetime": fm.Duration, "metadata": fm.KeyValuePair, "spheres": fm.SpherePrimitive,
        "cylinders": fm.CylinderPrimitive, "lines": fm.LinePrimitive, "triangles": fm.TriangleListPrimitive,
        "texts": fm.TextPrimitive, "entities": fm.SceneEntity, "transforms": fm.FrameTransform,
        "translation": fm.Vector3, "rotation": fm.Quaternion, "arrows": fm.ArrowPrimitive, "cubes": fm.CubePrimitive,
        "models": fm.ModelPrimitive, "deletions": fm.SceneEntityDeletion,
    }


def _as_sdk(key, value, fm, classes):
    if isinstance(value, list):
        return [_as_sdk(key, v, fm, classes) for v in value]
    if isinstance(value, dict):
        kw = {k: _as_sdk(k, v, fm, classes) for k, v in value.items()}
        if key == "lines":
            t = fm.LinePrimitiveLineType
            kw["type"] = (t.LineStrip, t.LineLoop, t.LineList)[kw["type"]]
        return classes[key](**kw)
    return value


@pytest.mark.parametrize("which", ["robot", "hollow_tiles", "varied"])
def test_scene_updates_have_foxglove_field_names(which):
    fm, classes = _sdk_classes()
    if which == "robot":
        upd = scene.robot_entities(STAMP, 0.4, 0.27)
    else:
        cfg = ({"name": "hollow_tiles", "tile_size_m": 0.5} if which == "hollow_tiles" else
               {"name": "varied", "regions": [{"surface": "rubber", "normal": [1.0, 0.0], "offset": 0.0},
                                              {"surface": "grass"}],
                "surfaces": {"rubber": {"tile_size_m": None}, "grass": {"tile_size_m": None}}})
        upd = scene.terrain_entities(STAMP, cfg, (-3.0, -2.0, 3.0, 2.0))
    msg = fm.SceneUpdate(**{k: _as_sdk(k, v, fm, classes) for k, v in upd.items()})
    assert len(msg.encode()) > 100


def test_joint_transforms_have_foxglove_field_names():
    fm, classes = _sdk_classes()
    tf = {"transforms": scene.joint_transforms(STAMP, 0.4, 0.1, 0.2, 0.3, 0.4)}
    assert len(fm.FrameTransforms(**{k: _as_sdk(k, v, fm, classes) for k, v in tf.items()}).encode()) > 50
