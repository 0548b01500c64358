"""SphereTrack-v0 (sphere_track.gym): Gymnasium's own checker, seeded episodes, the MPC planner as
a policy reproducing `sphere-track run`, one-line config errors, and MCAP logs a report reads."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from conftest import ENV, REPO
from gymnasium.utils.env_checker import check_env

import sphere_track.gym  # noqa: F401  (registers SphereTrack-v0)
from sphere_track.gym import ObsLayout, PlannerPolicy
from sphere_track.log import read_run
from sphere_track.schema import ConfigError

SHORT = ["planner=mpc", "trajectory.t_end=1"]


def make(*overrides: str, **kwargs) -> gymnasium.Env:
    return gymnasium.make("SphereTrack-v0", overrides=list(overrides), **kwargs)


def rollout(env: gymnasium.Env, policy, seed: int | None) -> tuple[list, list, dict]:
    """Observations, rewards and the last info of one whole episode."""
    obs, info = env.reset(seed=seed)
    if hasattr(policy, "reset"):
        policy.reset(obs, info)
    observations, rewards = [obs], []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        observations.append(obs)
        rewards.append(reward)
        assert not terminated
        if truncated:
            return observations, rewards, info


def random_policy(env: gymnasium.Env, seed: int):
    space = env.action_space
    space.seed(seed)
    return lambda obs, info: space.sample()


def test_check_env_passes_and_spaces_are_as_documented():
    env = make(*SHORT)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # θ and φ are unbounded, honestly
        check_env(env.unwrapped)
    layout = ObsLayout(16)
    assert env.observation_space.shape == (13 + 5 * 16,) == (layout.size,)
    assert env.observation_space.dtype == np.float64
    box = env.unwrapped.config["planner"]                               # conf/planner/shared/mpc.yaml
    np.testing.assert_array_equal(env.action_space.low, box["u_min"])
    np.testing.assert_array_equal(env.action_space.high, box["u_max"])
    assert box["u_min"] == [0.0, -0.35] and box["u_max"][1] == 0.35
    obs, info = env.reset(seed=0)
    traj = env.unwrapped.components.trajectory
    np.testing.assert_allclose(obs[layout.pose], env.unwrapped.components.initial_pose)
    np.testing.assert_allclose(obs[layout.ref_poses].reshape(16, 3), traj.x_ref(0.1 * np.arange(16)))
    np.testing.assert_allclose(obs[layout.ref_inputs].reshape(16, 2), traj.u_ref(0.1 * np.arange(16)))
    assert info["k"] == 0 and info["t_s"] == 0.0
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    env.close()


def test_a_seeded_reset_reproduces_the_episode_and_the_seed_is_the_terrains():
    env = make("planner=mpc", "trajectory.t_end=1.5", "terrain=grass", "seed=5")
    first_obs, first_info = env.reset()
    assert first_info["seed"] == 5  # an unseeded first reset is the config's run
    obs_a, rew_a, info_a = rollout(env, random_policy(env, 1), seed=7)
    obs_b, rew_b, info_b = rollout(env, random_policy(env, 1), seed=8)
    obs_c, rew_c, info_c = rollout(env, random_policy(env, 1), seed=7)
    assert len(rew_a) == 15 and info_a["seed"] == info_c["seed"] == 7 and info_b["seed"] == 8
    np.testing.assert_array_equal(np.array(obs_a), np.array(obs_c))
    assert rew_a == rew_c
    # another seed is another disturbance on grass: same actions, another path
    assert not np.allclose(np.array(obs_a)[-1][:3], np.array(obs_b)[-1][:3], atol=1e-6)
    # after a seeded reset, unseeded resets draw reproducible seeds
    env.reset(seed=3)
    drawn = [env.reset()[1]["seed"] for _ in range(2)]
    env.reset(seed=3)
    assert [env.reset()[1]["seed"] for _ in range(2)] == drawn
    env.close()


@pytest.mark.parametrize("planner, terrain, uncertainty", [
    ("mpc", "grass", "none"),      # the check
    ("vanmpc", "flat", "dv02"),    # learns from the measured inputs; commands leave the box by Δû
])
def test_the_mpc_planner_as_policy_gives_the_d_m_of_sphere_track_run(cli, tmp_path, planner, terrain, uncertainty):
    overrides = [f"planner={planner}", "trajectory.t_end=3", f"terrain={terrain}", f"uncertainty={uncertainty}"]
    code, _, err = cli("run", *overrides, "seed=1", "log_mcap=false", f"hydra.run.dir={tmp_path / 'run'}")
    assert code == 0, err
    run_metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    env = make(*overrides)  # the config's seed is 0: the seed reaches the terrain through reset
    _, rewards, info = rollout(env, PlannerPolicy(env.unwrapped.planner), seed=1)
    env.close()
    assert len(rewards) == 30 and info["metrics"]["complete"]
    assert abs(info["metrics"]["d_m"] - run_metrics["d_m"]) <= 1e-6
    assert abs(-sum(rewards) / len(rewards) - run_metrics["d_m"]) <= 1e-6  # the documented reward
    for key in ("t_r", "d_mr", "d_fp"):
        assert info["metrics"][key] == pytest.approx(run_metrics[key], abs=1e-6), key


@pytest.mark.parametrize("override, message", [
    ("terrain=nope", "unknown terrain 'nope' (choose from: flat, grass"),
    ("planner.horizon=0", "planner.horizon"),
    ("planner.nonsense=1", "unknown key 'planner.nonsense'"),
])
def test_a_bad_override_is_one_line_before_anything_is_built(override, message, nothing_heavy):
    with pytest.raises(ConfigError) as exc:
        make(override)
    assert isinstance(exc.value, ValueError)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_a_users_config_dir_joins_the_packaged_groups(tmp_path):
    (tmp_path / "planner").mkdir()
    (tmp_path / "planner" / "mympc.yaml").write_text(
        "defaults:\n  - shared/mpc@_here_\n  - _self_\nname: mympc\nkind: mpc\nhorizon: 12\n")
    env = make("planner=mympc", "trajectory.t_end=1", config_dirs=tmp_path)
    assert env.unwrapped.config["planner"]["horizon"] == 12
    assert env.unwrapped.planner._rh.N == 12
    env.close()
    with pytest.raises(ConfigError, match="no such directory"):
        make(config_dirs=[tmp_path / "missing"])


def test_a_users_backend_is_rebuilt_for_a_new_seed(tmp_path, monkeypatch):
    """A `_target_` backend is the user's at every seed: reset(seed=...) builds it again (the
    terrain's disturbance is drawn from the seed), not a built-in looked up by its name."""
    (tmp_path / "gym_twin_backend.py").write_text(
        "from sphere_track.backends.sim import make_sim_backend\n"
        "SEEDS = []\n\n\n"
        "def twin(robot, terrain, seed, rtol: float):\n"
        "    SEEDS.append(seed)\n"
        "    return make_sim_backend({'method': 'RK45', 'rtol': rtol, 'atol': 1e-8}, robot, terrain, seed)\n")
    (tmp_path / "backend").mkdir()
    (tmp_path / "backend" / "twin.yaml").write_text("_target_: gym_twin_backend.twin\nname: twin\nrtol: 1.0e-6\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import gym_twin_backend

    env = make(*SHORT, "backend=twin", config_dirs=tmp_path)
    env.reset(seed=5)
    env.step(env.action_space.sample())
    env.close()
    assert gym_twin_backend.SEEDS == [0, 5]


def test_episodes_log_run_dirs_that_read_back(tmp_path):
    env = make(*SHORT, log_dir=tmp_path, policy_name="random")
    _, rewards, info = rollout(env, random_policy(env, 0), seed=2)
    env.reset()  # a second episode, left after two steps
    env.step(env.action_space.sample())
    env.step(env.action_space.sample())
    so_far = env.unwrapped.metrics()
    assert so_far["complete"] is False and so_far["sim_time_s"] == pytest.approx(0.2)
    env.close()
    done, cut = tmp_path / "episode-0000", tmp_path / "episode-0001"
    m = json.loads((done / "metrics.json").read_text())
    assert m["complete"] and m["planner"] == "random" and m["seed"] == 2
    assert m["d_m"] == pytest.approx(-np.mean(rewards), abs=1e-12)
    log = read_run(done / "run.mcap")
    assert log.complete_file
    pose = log.topics["/robot/pose"]
    assert len(pose) == 50  # 10 steps of 5 samples at 50 Hz
    d = log.topics["/tracking/distance"]["distance"].to_numpy()
    assert np.mean(d) == pytest.approx(m["d_m"], abs=1e-9)
    assert "name: random" in log.metadata["run"]["config"] and "seed: 2" in log.metadata["run"]["config"]
    assert len(log.topics["/planner/command"]) == 10
    m_cut = json.loads((cut / "metrics.json").read_text())
    assert m_cut["complete"] is False
    assert len(read_run(cut / "run.mcap").topics["/robot/pose"]) == 10


def test_the_example_script_drives_both_policies(tmp_path):
    script = REPO / "scripts" / "gym_example.py"
    res = subprocess.run([sys.executable, str(script), "trajectory.t_end=1", "--log-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=240, env=ENV)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["random policy", "mpc policy"], res.stdout
    labels = [json.loads((tmp_path / f"episode-000{i}" / "metrics.json").read_text())["planner"] for i in (0, 1)]
    assert labels == ["random", "mpc-policy"]
    bad = subprocess.run([sys.executable, str(script), "terrain=nope"], capture_output=True, text=True,
                         timeout=120, env=ENV)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "unknown terrain 'nope'" in bad.stderr
