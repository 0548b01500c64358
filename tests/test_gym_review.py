"""Review findings on SphereTrack-v0 (sphere_track.gym) and its example script: each test failed
on the code before its fix."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium
import pytest
import numpy as np
from conftest import ENV, REPO

import sphere_track.gym  # noqa: F401  (registers SphereTrack-v0)
from sphere_track.gym import PlannerPolicy


def rollout(env: gymnasium.Env, policy, seed: int | None) -> tuple[list, dict]:
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info)
    rewards = []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        rewards.append(reward)
        if terminated or truncated:
            return rewards, info


def test_a_target_planner_without_an_input_box_drives_the_environment(cli, tmp_path):
    """planner=pure_pursuit (the shipped `_target_` baseline, and the tutorial's planner) has no
    u_min/u_max: making the environment raised ConfigError, so a user's own planner could not be
    a policy of SphereTrack-v0 at all. The action box is then the paper's planners' input box,
    and the episode is the run's."""
    overrides = ["planner=pure_pursuit", "terrain=grass", "trajectory.t_end=2"]
    env = gymnasium.make("SphereTrack-v0", overrides=overrides)
    box = env.unwrapped.config["planner"]
    assert "u_min" not in box
    np.testing.assert_array_equal(env.action_space.low, [0.0, -0.35])
    np.testing.assert_array_equal(env.action_space.high, plain_mpc_box()[1])
    rewards, info = rollout(env, PlannerPolicy(env.unwrapped.planner), seed=1)
    env.close()
    code, _, err = cli("run", *overrides, "seed=1", "log_mcap=false", f"hydra.run.dir={tmp_path / 'run'}")
    assert code == 0, err
    run_metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert len(rewards) == 20
    assert abs(info["metrics"]["d_m"] - run_metrics["d_m"]) <= 1e-6


def plain_mpc_box() -> tuple[list, list]:
    from conftest import plain_config

    p = plain_config("planner=mpc")["planner"]
    return p["u_min"], p["u_max"]


def test_the_example_runs_the_seed_of_its_overrides(tmp_path):
    """`gym_example.py terrain=grass seed=3` (its docstring's example) ran seed 0: --seed's default
    overrode the config's seed at every reset, so its MPC episode was not the d_m of `sphere-track
    run planner=mpc terrain=grass seed=3`, as the docstring says it is."""
    script = REPO / "scripts" / "gym_example.py"
    res = subprocess.run([sys.executable, str(script), "terrain=grass", "seed=3", "trajectory.t_end=1",
                          "--log-dir", str(tmp_path)], capture_output=True, text=True, timeout=240, env=ENV)
    assert res.returncode == 0, res.stderr
    seeds = [json.loads((tmp_path / f"episode-000{i}" / "metrics.json").read_text())["seed"] for i in (0, 1)]
    assert seeds == [3, 3]
    res = subprocess.run([sys.executable, str(script), "terrain=grass", "seed=3", "trajectory.t_end=1",
                          "--seed", "4", "--log-dir", str(tmp_path / "s4")], capture_output=True, text=True,
                         timeout=240, env=ENV)
    assert res.returncode == 0, res.stderr
    seeds = [json.loads((tmp_path / "s4" / f"episode-000{i}" / "metrics.json").read_text())["seed"] for i in (0, 1)]
    assert seeds == [4, 4]  # --seed, when given, is the episodes' seed


def test_a_policy_cannot_be_logged_under_a_built_in_planners_name(tmp_path):
    """The docstring's promise, "report never passes a policy off as the config's planner", held
    only for the default label: policy_name="vanmpc" logged a policy's episodes as VAN-MPC runs."""
    import pytest

    from sphere_track.schema import ConfigError

    with pytest.raises(ConfigError, match="policy_name: 'vanmpc' is the name of the packaged planner"):
        gymnasium.make("SphereTrack-v0", overrides=["trajectory.t_end=1"], log_dir=tmp_path, policy_name="vanmpc")
    env = gymnasium.make("SphereTrack-v0", overrides=["trajectory.t_end=1"], log_dir=tmp_path)
    env.unwrapped.policy_name = "mpc"  # as gym_example.py relabels between episodes
    with pytest.raises(ConfigError, match="policy_name: 'mpc'"):
        env.reset(seed=0)
    env.close()


def test_environments_sharing_a_log_dir_keep_every_episode(tmp_path):
    """Every environment numbered its episodes from episode-0000: the two of a vector env (or a
    second script run into the same --log-dir) wrote into the same run dir, and all but the last
    episode's log and metrics were lost without a word."""
    envs = gymnasium.make_vec("SphereTrack-v0", num_envs=2, vectorization_mode="sync",
                              overrides=["planner=mpc", "trajectory.t_end=1", "terrain=grass"], log_dir=tmp_path)
    envs.reset(seed=[1, 2])
    for _ in range(10):
        *_, truncated, _ = envs.step(np.array([[0.5, 0.0], [0.2, 0.2]]))
    assert truncated.all()
    envs.close()
    later = gymnasium.make("SphereTrack-v0", overrides=["planner=mpc", "trajectory.t_end=1"], log_dir=tmp_path)
    later.reset(seed=3)
    for _ in range(10):
        later.step(np.array([0.5, 0.0]))
    later.close()
    seeds = sorted(json.loads((d / "metrics.json").read_text())["seed"] for d in tmp_path.iterdir())
    assert seeds == [1, 2, 3]


def test_a_sweep_experiment_is_its_run_or_refused_not_the_defaults():
    """The paper's experiments choose their terrain and planners in hydra.sweeper.params, which a
    compose does not apply: experiment=varied made an environment on *grass* (the default), with
    the varied experiment's trajectory, and experiment=table2 one of its twelve runs silently."""
    import pytest

    from sphere_track.schema import ConfigError

    env = gymnasium.make("SphereTrack-v0", overrides=["experiment=varied", "planner=mpc"])
    assert env.unwrapped.config["terrain"]["name"] == "varied"
    assert env.unwrapped.config["trajectory"]["name"] == "gerono"
    env.close()
    with pytest.raises(ConfigError) as exc:
        gymnasium.make("SphereTrack-v0", overrides=["experiment=table2"])
    assert str(exc.value) == ("experiment=table2 sweeps terrain (rubber,hollow_tiles,grass), planner "
                              "(mpc,anmpc_small,anmpc_large,vanmpc): an environment is one run of it, "
                              "so choose one of each, e.g. terrain=rubber planner=mpc")
    env = gymnasium.make("SphereTrack-v0", overrides=["experiment=table2", "terrain=rubber", "planner=mpc"])
    assert env.unwrapped.config["terrain"]["name"] == "rubber"
    env.close()


def test_reference_window_is_a_whole_number_of_poses():
    """reference_window=2.5 was cut to 2 without a word (int()), and 'x' was int()'s message."""
    import pytest

    for bad in (2.5, "x", True, 0):
        with pytest.raises(ValueError, match=r"^reference_window must be a whole number >= 1 \(got "):
            gymnasium.make("SphereTrack-v0", overrides=["trajectory.t_end=1"], reference_window=bad)
    env = gymnasium.make("SphereTrack-v0", overrides=["trajectory.t_end=1"], reference_window=np.int64(4))
    assert env.observation_space.shape == (13 + 5 * 4,)
    env.close()


def test_the_example_takes_a_planner_override(tmp_path):
    """`gym_example.py planner=vanmpc` drove the MPC: the script appended planner=mpc after the
    user's overrides, so "any `sphere-track run` override" silently lost that one."""
    script = REPO / "scripts" / "gym_example.py"
    res = subprocess.run([sys.executable, str(script), "planner=pure_pursuit", "trajectory.t_end=1",
                          "--log-dir", str(tmp_path)], capture_output=True, text=True, timeout=240, env=ENV)
    assert res.returncode == 0, res.stderr
    assert [ln.split(":")[0] for ln in res.stdout.splitlines()] == ["random policy", "pure_pursuit policy"]
    labels = [json.loads((tmp_path / f"episode-000{i}" / "metrics.json").read_text())["planner"] for i in (0, 1)]
    assert labels == ["random", "pure_pursuit-policy"]


def test_an_adaptive_planner_stepping_with_its_output_gives_every_indicator_of_the_run(cli, tmp_path):
    """A policy's command alone carries no Δû: VAN-MPC as a PlannerPolicy gave the run's d_m but
    e_rmsv, e_rmsq and e_rmser None where `sphere-track run` has numbers. Stepping with the
    planner's whole output (PlannerPolicy.output) records its Δû, Γ and solver stats as a run does."""
    overrides = ["planner=vanmpc", "trajectory.t_end=3", "terrain=flat", "uncertainty=dv02"]
    code, _, err = cli("run", *overrides, "seed=1", "log_mcap=false", f"hydra.run.dir={tmp_path / 'run'}")
    assert code == 0, err
    ran = json.loads((tmp_path / "run" / "metrics.json").read_text())
    env = gymnasium.make("SphereTrack-v0", overrides=overrides)
    policy = PlannerPolicy(env.unwrapped.planner)
    obs, info = env.reset(seed=1)
    policy.reset(obs, info)
    while True:
        out = policy.output(obs, info)
        obs, reward, terminated, truncated, info = env.step(out)
        if truncated:
            break
    env.close()
    got = info["metrics"]
    assert ran["e_rmsv"] is not None and ran["e_rmser"] is not None
    for key in ("t_r", "d_m", "d_mr", "d_fp", "e_rmsv", "e_rmsq", "t_re", "e_rmser", "solver_failures", "clip_events"):
        assert got[key] == pytest.approx(ran[key], abs=1e-6), key


def test_a_users_sweep_experiment_in_a_config_dir_is_its_run_or_refused(tmp_path):
    """Only the packaged experiments' sweeps were read: a user's experiment/two.yaml in a -cd dir,
    sweeping planner over mpc,vanmpc, gave an environment with the default planner, silently."""
    import pytest

    from sphere_track.schema import ConfigError

    (tmp_path / "experiment").mkdir()
    (tmp_path / "experiment" / "two.yaml").write_text(
        "# @package _global_\ntrajectory:\n  t_end: 0.5\n"
        "hydra:\n  sweeper:\n    params:\n      planner: mpc,vanmpc\n      terrain: flat\n")
    with pytest.raises(ConfigError) as exc:
        gymnasium.make("SphereTrack-v0", overrides=["experiment=two"], config_dirs=[tmp_path])
    assert str(exc.value).startswith("experiment=two sweeps planner (mpc,vanmpc)")
    env = gymnasium.make("SphereTrack-v0", overrides=["experiment=two", "planner=mpc"], config_dirs=[tmp_path])
    assert env.unwrapped.config["terrain"]["name"] == "flat"  # the sweep's one value, applied
    assert env.unwrapped.config["planner"]["name"] == "mpc"
    env.close()
