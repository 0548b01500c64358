"""Bring your own component: `_target_` configs checked against the target's signature, built by
the loop, and the tutorial's files run from outside the repository."""

from __future__ import annotations

import pytest
from conftest import REPO, plain_config, schema_error, tutorial_parts


def test_tutorial_code_is_the_shipped_baseline_and_short():
    files, _ = tutorial_parts()
    assert files["pursuit.py"] == (REPO / "sphere_track" / "baselines" / "pure_pursuit.py").read_text()
    assert sum(len(body.splitlines()) for body in files.values()) <= 60


def test_tutorial_runs_outside_the_repo(tutorial_sweep):
    """The tutorial's files and Run: commands in a dir outside the repository (conftest's
    tutorial_sweep, which test_sweeps and test_slurm read too): every command exits 0, and the
    report has the user's planner beside the paper's, never bolded as the paper's best."""
    work, info = tutorial_sweep
    assert REPO not in work.resolve().parents
    _, commands = tutorial_parts()
    assert [c["cmd"] for c in info["commands"]] == commands
    for c in info["commands"]:
        assert c["returncode"] == 0, (c["cmd"], c["stderr"][-3000:])
    table = (work / "report" / "tables" / "table2.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| Grass |")]
    assert any("| my_pursuit |" in r for r in rows) and any("| MPC |" in r for r in rows), table
    assert not any("**" in r for r in rows if "my_pursuit" in r), "a user's row is never bolded as the paper's best"


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A module of the user's, outside the repository, on sys.path."""
    (tmp_path / "mine.py").write_text('''
import numpy as np
from sphere_track.trajectories import sampled
from sphere_track.uncertainty import ArtificialUncertainty


def straight(robot, speed: float, t_end: float):
    """X = speed t, Y = 0."""
    def pos_fn(t):
        z = np.zeros_like(t)
        return np.stack([speed * t, z], -1), np.stack([np.full_like(t, speed), z], -1), np.stack([z, z], -1)
    return sampled("straight", t_end, robot.R, pos_fn)


def slowdown(fraction: float):
    return ArtificialUncertainty(xi_v=fraction, dq_r=0.0)
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_user_trajectory_and_uncertainty_are_built_and_run(user_module):
    from sphere_track.experiment import build, run

    plain = plain_config("planner=pure_pursuit", "terrain=flat", "log_mcap=false")
    plain["trajectory"] = {"_target_": "mine.straight", "name": "straight", "speed": 0.4, "t_end": 2.0}
    plain["uncertainty"] = {"_target_": "mine.slowdown", "name": "slow", "fraction": 0.1}
    c = build(plain)
    assert c.trajectory.name == "straight" and c.du_module.xi_v == 0.1
    result = run(c)
    assert result.metrics["trajectory"] == "straight" and result.metrics["uncertainty"] == "slow"
    assert result.metrics["complete"] and result.metrics["d_m"] < 0.3


@pytest.mark.parametrize("change,message", [
    ({"speedd": 1.0}, "trajectory.speedd is not an argument of straight (it takes: speed, t_end)"),
    ({"speed": "fast"}, "trajectory.speed: input should be a valid number"),
    ({"_target_": "mine.nothere"}, "trajectory._target_ 'mine.nothere': 'mine' has no 'nothere'"),
    ({"_target_": "nomodule.f"}, "cannot import 'nomodule'"),
    ({"robot": 1}, "trajectory.robot is given by the loop"),
])
def test_user_config_is_checked_against_the_signature(user_module, change, message):
    plain = plain_config()
    plain["trajectory"] = {"_target_": "mine.straight", "name": "s", "speed": 0.4, "t_end": 2.0, **change}
    assert message in schema_error(plain)


def test_missing_argument_is_named(user_module):
    plain = plain_config()
    plain["trajectory"] = {"_target_": "mine.straight", "name": "s", "speed": 0.4}
    assert schema_error(plain) == "trajectory.t_end is missing (an argument of straight)"


def test_user_planner_unknown_argument_exits_2_in_one_line(cli, tmp_path):
    conf = tmp_path / "c" / "planner"
    conf.mkdir(parents=True)
    (conf / "pp.yaml").write_text("_target_: sphere_track.baselines.pure_pursuit.PurePursuit\nname: pp\nlookahead: 2\n")
    code, _, err = cli("run", "-cd", str(tmp_path / "c"), "planner=pp", f"hydra.run.dir={tmp_path / 'r'}")
    assert code == 2 and err.count("\n") == 1
    assert err.startswith("error: planner.lookahead is not an argument of PurePursuit")
    assert not (tmp_path / "r").exists()
