"""The typed config schema (sphere_track.schema) as a user meets it: bad input on the command line
exits 2 with one line naming the full key, before anything is built or written."""

from __future__ import annotations

import pytest

from sphere_track.schema import ConfigError, check

# (overrides, the text the one-line error must hold: the full key, or the unknown option)
BAD_INPUTS = [
    (["planner=foo"], "unknown planner 'foo'"),
    (["experiment=nope"], "unknown experiment 'nope'"),
    (["terrain=mud"], "unknown terrain 'mud'"),
    (["planner.no_such_key=1"], "planner.no_such_key"),
    (["trajectory.bogus=1"], "trajectory.bogus"),
    (["+trajectory.bogus=1"], "trajectory.bogus"),
    (["+uncertainty.bogus=1"], "uncertainty.bogus"),
    (["trajectory=gerono", "trajectory.scale=0"], "trajectory.scale"),
    (["trajectory.t_end=0"], "trajectory.t_end"),
    (["trajectory.t_end=-5"], "trajectory.t_end"),
    (["trajectory.speed=fast"], "trajectory.speed"),
    (["trajectory.omega=-1"], "trajectory.omega"),
    (["planner.horizon=0"], "planner.horizon"),
    (["planner.horizon=1.5"], "planner.horizon"),
    (["planner.horizon=abc"], "planner.horizon"),
    (["seed=abc"], "seed"),
    (["planner.dt_s=0.03"], "planner.dt_s"),
    (["planner.Q=[1,2]"], "planner.Q"),
    (["planner.R=[1,-1]"], "planner.R[1]"),
    (["planner.u_min=[2,0]"], "planner.u_min"),
    (["planner.x_min=[nan,0,0]"], "planner.x_min[0]"),
    (["planner.solver.name=cplex"], "planner.solver.name"),
    (["+planner.solver.bogus=1"], "planner.solver.bogus"),
    (["planner.adaptive.gamma=2"], "planner.adaptive.gamma"),
    (["planner.adaptive.clf=maybe"], "planner.adaptive.clf"),
    (["planner.step_size.a=[1]"], "planner.step_size.a"),
    (["planner.kind=foo"], "planner.kind"),
    (["planner=mpc", "+planner.adaptive.m=3"], "planner.adaptive"),
    (["uncertainty.xi_v=1.5"], "uncertainty.xi_v"),
    (["uncertainty.dq_r=nan"], "uncertainty.dq_r"),
    (["controller.hsmc.k=nan"], "controller.hsmc.k"),
    (["controller.htsmc.rho=1"], "controller.htsmc.rho"),
    (["controller.htsmc.c_beta=0.5"], "controller.htsmc.c_beta"),
    (["controller.htsmc.mu=9"], "controller.htsmc.mu"),
    (["controller.htsmc.beta_margin=0.6"], "controller.htsmc.beta_margin"),
    (["robot.R=-1"], "robot.R"),
    (["robot.tau_v_max=true"], "robot.tau_v_max"),
    (["terrain=grass", "terrain.slip_base=0.9"], "terrain.slip_base"),
    (["terrain=hollow_tiles", "terrain.tile_size_m=0"], "terrain.tile_size_m"),
    (["terrain=flat", "+terrain.grade_x=0.1"], "terrain.grade_x"),
    (["seed=-1"], "seed"),
    (["seed=true"], "seed"),
    (["initial_pose=[1,2]"], "initial_pose"),
    (["backend=robot", "backend.port=99999"], "backend.port"),
    (["backend.method=Euler"], "backend.method"),
    (["metrics.rise_threshold_m=0"], "metrics.rise_threshold_m"),
    # what the builders below the schema no longer check themselves (trajectories, planners.solvers,
    # terrain, backends, plant, planners.rbfnn): the schema's line is the only one
    (["trajectory.name=spiral"], "trajectory.name: 'spiral' is not one of sine, gerono"),
    (["planner.solver.qpsol=gurobi"], "planner.solver.qpsol"),
    (["terrain=grass", "terrain.disturbance_corr_time_s=0"], "terrain.disturbance_corr_time_s"),
    (["terrain=varied", "terrain.regions=[{surface:mud}]"], "terrain.regions[0].surface 'mud'"),
    (["backend.name=gazebo"], "backend.name: 'gazebo' is not one of sim, robot"),
    (["backend.rtol=0"], "backend.rtol"),
    (["backend.atol=-1e-8"], "backend.atol"),
    (["planner=vanmpc", "planner.adaptive.robust.normaliser_window_s=-1"], "planner.adaptive.robust.normaliser_window_s"),
    (["backend=robot", "backend.bridge_port=0"], "backend.bridge_port"),
    (["live_port=70000"], "live_port"),
    (["progress=maybe"], "progress"),
    (["--cfg", "nope"], "--cfg"),
    (["--no-such-flag"], "--no-such-flag"),
]


@pytest.mark.parametrize("overrides,key", BAD_INPUTS, ids=[" ".join(o) for o, _ in BAD_INPUTS])
def test_bad_input_exits_2_with_one_line_naming_the_key(cli, nothing_heavy, tmp_path, overrides, key):
    run_dir = tmp_path / "run"
    code, out, err = cli("run", *overrides, f"hydra.run.dir={run_dir}")
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert key in lines[0], lines[0]
    assert "Traceback" not in err and not run_dir.exists()


# robot-emulator: its options (sphere_track.schema.bridge) and the world it simulates (RunConfig)
BAD_EMULATOR_INPUTS = [
    (["--hold-ms", "0"], "--hold-ms: input should be greater than 0"),
    (["--port", "0"], "--port: input should be greater than or equal to 1"),
    (["--bridge-port", "70000"], "--bridge-port: input should be less than or equal to 65535"),
    (["--loss", "1"], "--loss: input should be less than 1"),
    (["--delay-ms", "-1"], "--delay-ms"),
    (["--jitter-ms", "-1"], "--jitter-ms"),
    (["--freeze-after", "-1"], "--freeze-after"),
    (["--crash-after", "-1"], "--crash-after"),
    (["--host", "10.0.0.1", "--bridge-host", "0.0.0.0"], "--host=10.0.0.1 and --bridge-host=0.0.0.0 leave loopback"),
    (["terrain=grass", "terrain.slip_max=3"], "terrain.slip_max"),
    (["backend.rtol=-1"], "backend.rtol"),
    (["backend.method=Euler"], "backend.method"),
    (["backend=robot"], "the emulator is played by the simulator"),
]


@pytest.mark.parametrize("args,message", BAD_EMULATOR_INPUTS, ids=[" ".join(a) for a, _ in BAD_EMULATOR_INPUTS])
def test_bad_emulator_input_exits_2_with_one_line(cli, nothing_heavy, args, message):
    code, out, err = cli("robot-emulator", "--duration", "1", *args)
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err


def test_config_command_checks_too(cli, nothing_heavy):
    code, _, err = cli("config", "trajectory=gerono", "trajectory.scale=0")
    assert code == 2 and "trajectory.scale" in err


def _plain(*overrides: str) -> dict:
    from sphere_track.compose import compose, to_plain

    return to_plain(compose(list(overrides)))


@pytest.mark.parametrize("planner", ["mpc", "mpc_oracle", "anmpc_small", "anmpc_large", "vanmpc"])
@pytest.mark.parametrize("terrain", ["flat", "rubber", "hollow_tiles", "grass", "varied"])
def test_every_shipped_config_validates(planner, terrain):
    rc = check(_plain(f"planner={planner}", f"terrain={terrain}"))
    assert rc.planner.name == planner and rc.terrain.name == terrain


def test_union_members_are_chosen_by_their_tag():
    from sphere_track.schema.planner import ANMPCPlanner, VANMPCPlanner
    from sphere_track.schema.terrain import MultiSurface, Nominal, OneSurface

    assert isinstance(check(_plain("planner=vanmpc")).planner, VANMPCPlanner)
    assert isinstance(check(_plain("planner=anmpc_small")).planner, ANMPCPlanner)
    assert isinstance(check(_plain("terrain=flat")).terrain, Nominal)
    assert isinstance(check(_plain("terrain=grass")).terrain, OneSurface)
    assert isinstance(check(_plain("terrain=varied")).terrain, MultiSurface)


def test_region_maps_must_cover_the_plane():
    plain = _plain("terrain=varied")
    plain["terrain"]["regions"] = [{"surface": "rubber", "normal": [1.0, 0.0], "offset": 0.0}]
    with pytest.raises(ConfigError, match="terrain.regions do not cover the plane"):
        check(plain)
    plain["terrain"]["regions"] = [{"surface": "mud"}]
    with pytest.raises(ConfigError, match=r"terrain.regions\[0\].surface 'mud'"):
        check(plain)


def test_a_fraction_and_an_open_unit_interval_are_different_rules():
    """slip ratios may be 0 (a Fraction, [0, 1)); the terminal exponent may not (OpenUnit, (0, 1))."""
    ok = _plain("terrain=grass", "terrain.slip_base=0.0")
    assert check(ok).terrain.slip_base == 0.0
    with pytest.raises(ConfigError, match="controller.htsmc.rho"):
        check(_plain("controller.htsmc.rho=0"))
