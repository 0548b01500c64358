"""Terrains as physics (issue 4): each effect's sign, seeding, magnitude order, regions, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from sphere_track.backends.sim import make_sim_backend
from sphere_track.control import make_bottom_controllers
from sphere_track.model.params import RobotParams
from sphere_track.plant.plant import SpherePlant
from sphere_track.terrain import OUDisturbance, make_terrain

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
ROBOT = RobotParams.from_config(yaml.safe_load((CONF / "robot" / "rotunbot.yaml").read_text()))
BACKEND = yaml.safe_load((CONF / "backend" / "sim.yaml").read_text())
R = ROBOT.R


def terrain_cfg(name: str) -> dict:
    return yaml.safe_load((CONF / "terrain" / f"{name}.yaml").read_text())


# One effect at a time: a surface with every effect off, then one switched on.
QUIET = {
    "name": "test", "grade_x": 0.0, "grade_y": 0.0, "disturbance_corr_time_s": 0.5,
    "rolling_coulomb": 0.0, "rolling_viscous": 0.0, "smoothing_speed_mps": 0.02, "slip_base": 0.0,
    "slip_per_traction": 0.0, "slip_max": 0.0, "lateral_creep": 0.0, "disturbance_std_nm": 0.0,
    "tile_size_m": None, "depression_depth_m": 0.0, "edge_speed_loss": 0.0, "edge_width_m": 0.03,
}


def plant_with(seed: int = 0, **overrides) -> SpherePlant:
    return SpherePlant(ROBOT, terrain=make_terrain({**QUIET, **overrides}, ROBOT, seed))


def coast(plant: SpherePlant, qdot0, seconds: float, pose=(0.0, 0.0, 0.0), tau=(0.0, 0.0)):
    s = plant.reset(np.array(pose), qdot0=np.array(qdot0, float))
    for _ in range(int(round(seconds / 0.02))):
        s = plant.step(np.array(tau, float), 0.02)
    return s


# ---- each effect alone changes the plant as its sign says --------------------------------
def test_quiet_terrain_is_the_nominal_plant():
    a = coast(SpherePlant(ROBOT), [1.25, 0, 0, 0], 1.0)
    b = coast(plant_with(), [1.25, 0, 0, 0], 1.0)
    np.testing.assert_allclose(b.qdot, a.qdot, atol=1e-6)
    np.testing.assert_allclose(b.pose, a.pose, atol=1e-6)


def test_rolling_resistance_slows_a_coasting_sphere():
    free = coast(SpherePlant(ROBOT), [1.25, 0, 0, 0], 1.0)
    coulomb = coast(plant_with(rolling_coulomb=0.02), [1.25, 0, 0, 0], 1.0)
    viscous = coast(plant_with(rolling_viscous=0.05), [1.25, 0, 0, 0], 1.0)
    assert coulomb.qdot[0] < free.qdot[0] - 0.05
    assert viscous.qdot[0] < free.qdot[0] - 0.05
    # Backwards too: resistance opposes the motion, whatever its sign.
    back = coast(plant_with(rolling_coulomb=0.02), [-1.25, 0, 0, 0], 1.0)
    assert back.qdot[0] > -free.qdot[0] + 0.05


@pytest.mark.parametrize("grade,sign", [(-0.02, +1), (0.02, -1)])
def test_slope_accelerates_the_sphere_downhill(grade, sign):
    s = coast(plant_with(grade_x=grade), [0, 0, 0, 0], 1.0)
    assert sign * s.qdot[0] > 0.05  # rolls towards lower ground
    assert sign * s.pose[0] > 0.01
    level = coast(plant_with(), [0, 0, 0, 0], 1.0)
    assert abs(level.qdot[0]) < 1e-6


def test_cross_slope_leans_the_sphere_towards_lower_ground():
    # Heading +X, ground falling to the left (+Y down): the centre rolls left, i.e. q_r < 0.
    s = coast(plant_with(grade_y=-0.03), [0, 0, 0, 0], 0.5)
    assert s.q[2] < -1e-3


def test_slip_lowers_x_progress_per_shell_turn():
    for plant, ratio in ((SpherePlant(ROBOT), 1.0), (plant_with(slip_base=0.1, slip_max=0.5), None)):
        s = coast(plant, [1.25, 0, 0, 0], 1.0)
        progress = s.pose[0] / (R * s.q[0])
        if ratio is not None:
            assert progress == pytest.approx(1.0, abs=1e-6)
        else:
            assert progress == pytest.approx(1 - 0.5 * np.tanh(0.1 / 0.5), abs=2e-3)
    # Slip grows with drive torque.
    t = make_terrain({**QUIET, "slip_base": 0.05, "slip_per_traction": 0.25, "slip_max": 0.5}, ROBOT, 0)
    lo = t.query([0, 0, 0], np.zeros(4), [1.25, 0, 0, 0], [2.0, 0]).slip
    hi = t.query([0, 0, 0], np.zeros(4), [1.25, 0, 0, 0], [20.0, 0]).slip
    assert 0.05 < lo < hi < 0.5


def test_lateral_creep_drifts_outward_of_the_turn():
    t = make_terrain({**QUIET, "lateral_creep": 0.3}, ROBOT, 0)
    q = np.array([0, 0, 0.2, 0])  # leaning into a left turn (eq. 2: positive q_r turns left)
    xdot = t.query([0, 0, 0], q, [1.25, 0, 0, 0], [0, 0]).pose_dot
    assert xdot[1] < 0  # heading +X, it creeps to the right (−Y)
    assert xdot[2] == pytest.approx(0.5 * np.tan(0.2) / R)


def test_tile_edge_loses_the_configured_fraction_of_speed():
    # Depressions off, edge loss on: start mid-tile, roll across exactly one joint (X = 0.5 m).
    f = 0.05
    lossy = plant_with(tile_size_m=0.5, edge_speed_loss=f, edge_width_m=0.03)
    plain = plant_with()
    a = coast(lossy, [1.25, 0, 0, 0], 0.8, pose=(0.25, 0.0, 0.0))
    b = coast(plain, [1.25, 0, 0, 0], 0.8, pose=(0.25, 0.0, 0.0))
    assert a.pose[0] > 0.6 and b.pose[0] < 0.75  # one joint crossed, the next not reached
    loss = 1 - a.qdot[0] / b.qdot[0]
    assert loss == pytest.approx(f, rel=0.35)  # the pendulum takes part of the jolt back


def test_tile_depressions_are_shallow_pits_on_level_joints():
    t = make_terrain(terrain_cfg("hollow_tiles"), ROBOT, 0)
    s = t.surfaces["hollow_tiles"]
    from sphere_track.terrain import HeightField

    hf = HeightField(0, 0, s.tile_size_m, s.depression_depth_m, s.edge_width_m)
    L = s.tile_size_m
    assert float(hf.height(L / 2, L / 2)) == pytest.approx(-s.depression_depth_m)
    assert float(hf.height(L, 0.3)) == pytest.approx(0.0)
    # Entering a pit (downhill ahead) pushes forward; leaving it holds back.
    fwd = t.query([0.1, L / 2, 0], np.zeros(4), [1e-9, 0, 0, 0], [0, 0]).force[0]
    back = t.query([0.4, L / 2, 0], np.zeros(4), [1e-9, 0, 0, 0], [0, 0]).force[0]
    assert fwd > 1.0 and back < -1.0


# ---- seeded disturbance -----------------------------------------------------------------
def test_same_seed_same_trajectory_different_seed_different_disturbance():
    runs = [coast(plant_with(seed=s, disturbance_std_nm=3.0), [1.25, 0, 0, 0], 1.0) for s in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].pose, runs[1].pose)
    np.testing.assert_array_equal(runs[0].qdot, runs[1].qdot)
    assert not np.allclose(runs[0].qdot, runs[2].qdot)
    t = np.linspace(0, 20, 401)
    a, b = OUDisturbance(7, 0.5).samples(t), OUDisturbance(8, 0.5).samples(t)
    assert np.corrcoef(a[:, 0], b[:, 0])[0, 1] < 0.5


def test_disturbance_is_a_function_of_time_not_of_call_order():
    d1, d2 = OUDisturbance(3, 0.5), OUDisturbance(3, 0.5)
    t = np.linspace(0, 60, 997)
    forward = d1.samples(t)
    backward = d2.samples(t[::-1])[::-1]  # asked late first: the grid grows the same way
    np.testing.assert_array_equal(forward, backward)


def test_disturbance_is_band_limited_unit_variance():
    d = OUDisturbance(0, 0.5)
    n = d.samples(np.arange(0, 2000, 0.1))[:, 0]
    assert np.var(n) == pytest.approx(1.0, rel=0.2)
    lag = int(0.5 / 0.1)  # one correlation time: exp(−1)
    assert np.corrcoef(n[:-lag], n[lag:])[0, 1] == pytest.approx(np.exp(-1), abs=0.1)


# ---- magnitude: HSMC at a commanded 0.5 m/s ---------------------------------------------
def hsmc_ground_speed(name: str, seconds: float = 12.0, window: float = 5.0) -> float:
    ctl = make_bottom_controllers(ROBOT, yaml.safe_load((CONF / "controller" / "smc.yaml").read_text()))
    plant = SpherePlant(ROBOT, terrain=make_terrain(terrain_cfg(name), ROBOT, 0))
    s = plant.reset(np.zeros(3))
    n, start = int(round(seconds / 0.02)), int(round((seconds - window) / 0.02))
    for k in range(n):
        if k == start:
            p0 = s.pose.copy()
        s = plant.step(ctl.torque(s.q, s.qdot, np.array([0.5, 0.0])), 0.02)
    return float(np.hypot(*(s.pose[:2] - p0[:2])) / window)


def test_hsmc_speed_deficit_orders_the_terrains():
    deficit = {n: 0.5 - hsmc_ground_speed(n) for n in ("flat", "rubber", "hollow_tiles", "grass")}
    assert abs(deficit["flat"]) < 0.005
    assert deficit["flat"] < deficit["rubber"] < deficit["hollow_tiles"]
    assert deficit["rubber"] < deficit["grass"]
    assert deficit["rubber"] < 0.1 * 0.5  # small: plain MPC copes
    for rough in ("hollow_tiles", "grass"):  # of the order of the paper's artificial 0.2v-0.4v
        assert 0.15 * 0.5 < deficit[rough] < 0.45 * 0.5, deficit


# ---- regions --------------------------------------------------------------------------------
def test_varied_map_puts_rubber_right_and_grass_left():
    t = make_terrain(terrain_cfg("varied"), ROBOT, 0)
    assert t.region(1.0, 0.0) == "rubber" and t.region(0.0, 3.0) == "rubber"
    assert t.region(-0.01, 0.0) == "grass" and t.region(-8.0, -2.0) == "grass"
    # Gerono (eq. 36) starts at the boundary heading +X: its first lobe is on rubber, its second on grass.
    tt = np.linspace(0.1, 32 * np.pi - 0.1, 400)
    labels = [t.region(8 * np.sin(s / 16), 8 * np.sin(s / 16) * np.cos(s / 16)) for s in tt]
    assert labels[0] == "rubber" and labels[-1] == "grass"
    assert sum(a != b for a, b in zip(labels, labels[1:])) == 1


def test_varied_surfaces_repeat_rubber_and_grass():
    varied = terrain_cfg("varied")
    for name in ("rubber", "grass"):
        single = {k: v for k, v in terrain_cfg(name).items() if k not in ("name", "grade_x", "grade_y", "disturbance_corr_time_s")}
        assert varied["surfaces"][name] == single


def test_backend_records_the_region_at_each_step_on_a_straight_path():
    backend = make_sim_backend(BACKEND, ROBOT, terrain_cfg("varied"), seed=0)
    ctl = make_bottom_controllers(ROBOT, yaml.safe_load((CONF / "controller" / "smc.yaml").read_text()))
    obs = backend.reset(np.array([0.6, 0.0, np.pi]))  # on rubber, heading −X towards the grass
    seen = [(obs.x[0], obs.region)]
    for _ in range(200):
        obs = backend.apply(ctl.torque(obs.q, obs.qdot, np.array([0.5, 0.0])), 0.02)
        seen.append((obs.x[0], obs.region))
    assert seen[0][1] == "rubber" and seen[-1][1] == "grass"
    for x, region in seen:
        assert region == ("rubber" if x >= 0 else "grass")
    flat = make_sim_backend(BACKEND, ROBOT, terrain_cfg("flat"), seed=0)
    assert flat.reset(np.zeros(3)).region == "flat"


def test_flat_adds_nothing():
    assert make_terrain(terrain_cfg("flat"), ROBOT, 0) is None
    backend = make_sim_backend(BACKEND, ROBOT, terrain_cfg("flat"), seed=0)
    assert backend._plant.terrain is None


# ---- bad input (the terrain schema, sphere_track.schema.terrain) ----------------------------
BAD = [
    ({"rolling_coulomb": -0.01}, "terrain.rolling_coulomb: input should be greater than or equal to 0 (got -0.01)"),
    ({"tile_size_m": 0.0}, "terrain.tile_size_m: input should be greater than 0 (got 0.0)"),
    ({"slip_max": 1.5}, "terrain.slip_max: input should be less than 1"),
    ({"bogus": 1.0}, "unknown key 'terrain.bogus'"),
]


@pytest.mark.parametrize("override,message", BAD, ids=[m.split(" ")[0].strip(":") for _, m in BAD])
def test_bad_surface_values_are_one_line_errors(override, message):
    from conftest import plain_config, schema_error

    plain = plain_config("terrain=hollow_tiles")
    plain["terrain"].update(override)
    assert message in schema_error(plain)


def test_region_map_must_cover_the_plane():
    from conftest import plain_config, schema_error

    from sphere_track.schema import check

    plain = plain_config("terrain=varied")
    plain["terrain"]["regions"] = [{"surface": "rubber", "normal": [1.0, 0.0], "offset": 0.0},
                                   {"surface": "grass", "normal": [-1.0, 0.0], "offset": 1.0}]  # gap −1 < X < 0
    assert schema_error(plain).startswith("terrain.regions do not cover the plane")
    plain["terrain"]["regions"][1]["offset"] = 0.0  # X ≥ 0 or X ≤ 0: covers
    cfg = check(plain).model_dump()["terrain"]
    assert make_terrain(cfg, ROBOT, 0).region(-0.5, 0) == "grass"


CLI_BAD = [
    (["terrain=rubber", "terrain.rolling_coulomb=-0.1"], "terrain.rolling_coulomb"),
    (["terrain=hollow_tiles", "terrain.tile_size_m=0"], "terrain.tile_size_m"),
    (["terrain=varied", "terrain.regions=[{surface:rubber,normal:[1,0],offset:0}]"], "terrain.regions do not cover the plane"),
]


@pytest.mark.parametrize("args,needle", CLI_BAD, ids=["negative", "zero_tile", "uncovered"])
def test_cli_rejects_bad_terrain_with_exit_2(cli, tmp_path, args, needle):
    run_dir = tmp_path / "bad"
    code, out, err = cli("run", *args, f"hydra.run.dir={run_dir}")
    assert code == 2, (out, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], err
    assert not run_dir.exists()


def test_the_disturbance_grid_is_the_ou_recurrence_bit_for_bit():
    """The grid (two blocks, three channels) is n_{k+1} = a n_k + √(1 − a²) ξ_k computed as a
    vector recurrence on the same seeded stream: equal to the last bit."""
    import math

    from sphere_track.terrain.disturbance import _BLOCK, _STREAM, OUDisturbance

    d = OUDisturbance(seed=7, corr_time_s=0.3, channels=3)
    d.grow()
    rng = np.random.default_rng([7, _STREAM])
    a = math.exp(-0.02 / 0.3)
    b = math.sqrt(1.0 - a * a)
    n = rng.standard_normal(3)
    rows = [n]
    for _ in range(2):
        xi = rng.standard_normal((_BLOCK, 3))
        for k in range(_BLOCK):
            n = a * n + b * xi[k]
            rows.append(n)
    assert d.table.shape == (2 * _BLOCK + 1, 3) and np.array_equal(d.table, np.array(rows))
