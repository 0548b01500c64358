"""Review findings on the `_target_` extension path: each test failed on the code before its fix."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import plain_config, schema_error


@pytest.fixture
def typed_module(tmp_path, monkeypatch):
    """A user planner whose constructor annotates its arguments (as the tutorial's does)."""
    (tmp_path / "typed_mine.py").write_text('''
import json

import numpy as np


class Typed:
    def __init__(self, trajectory, gain: float = 1.0, horizon: int = 15, flag: bool = False,
                 box: tuple[float, float] = (0.0, 1.0), weights: list[float] = (1.0,),
                 corners: list[tuple[float, float]] = (), W0: np.ndarray = None):
        self.dt_s = 0.1

    def reset(self, obs):
        pass

    def step(self, obs, k):
        raise NotImplementedError
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def _planner(**keys) -> dict:
    plain = plain_config()
    plain["planner"] = {"_target_": "typed_mine.Typed", "name": "typed", **keys}
    return plain


@pytest.mark.parametrize("key, value, message", [
    # a bool is not a number: the target would get True and use it as 1.0, silently
    ("gain", True, "planner.gain: input should be a valid number for Typed (got True)"),
    # a quoted number is a string: the target would get '3' (range('3'): a traceback mid-run)
    ("horizon", "3", "planner.horizon: input should be a valid integer for Typed (got '3')"),
    ("gain", "1.5", "planner.gain: input should be a valid number for Typed (got '1.5')"),
    # the string 'false' is truthy: the target would run with the flag on
    ("flag", "false", "planner.flag: input should be a valid boolean for Typed (got 'false')"),
    # NaN is no parameter (the built-in schema refuses it too)
    ("gain", float("nan"), "planner.gain: NaN is not a value for Typed (got nan)"),
])
def test_a_user_argument_of_the_wrong_type_is_refused_as_the_built_ins_are(typed_module, key, value, message):
    """The built-in groups are strict (sphere_track.schema.types.Schema: no silent coercion); a
    user's target is checked by the same rule, so the value it gets is of its annotated type."""
    assert schema_error(_planner(**{key: value})) == message


def test_values_of_the_annotated_types_still_pass(typed_module):
    from sphere_track.schema import check

    # an int where a float is asked for, and a YAML list for a tuple, as the built-ins accept
    check(_planner(gain=2, horizon=10, flag=True, box=[0.0, 2.0], weights=[1.0, 2.0], corners=[[0, 1], [2.5, 3]]))
    assert "planner.corners: input should be a valid number" in schema_error(_planner(corners=[[0, "1"]]))
    assert "planner.box: tuple should have at most 2 items" in schema_error(_planner(box=[0.0, 1.0, 2.0]))


def test_an_annotation_pydantic_cannot_check_is_left_to_the_target(typed_module, cli):
    """`W0: np.ndarray` (a list in the YAML, converted by the target) printed pydantic's 80-line
    schema-generation traceback and exited 1, for `config` and `run` alike; the other keys are
    still checked."""
    conf = typed_module / "c" / "planner"
    conf.mkdir(parents=True)
    (conf / "arr.yaml").write_text("_target_: typed_mine.Typed\nname: arr\nW0: [1.0, 2.0]\n")
    code, _, err = cli("config", "-cd", str(typed_module / "c"), "planner=arr")
    assert code == 0, err
    code, _, err = cli("config", "-cd", str(typed_module / "c"), "planner=arr", "+planner.gain=true")
    assert code == 2 and err == "error: planner.gain: input should be a valid number for Typed (got True)\n"


@pytest.fixture
def forgetful_module(tmp_path, monkeypatch):
    (tmp_path / "forgetful_mine.py").write_text('''
from sphere_track.terrain import make_terrain
from conftest import plain_config


def soft_floor(robot, seed, rolling_coulomb: float = 0.5):
    grass = dict(plain_config("terrain=grass")["terrain"], rolling_coulomb=rolling_coulomb)
    terrain = make_terrain(grass, robot, seed)
    # ... and no `return terrain`


class NotAPlanner:
    def __init__(self, gain: float = 1.0):
        self.gain = gain
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_terrain_target_that_returns_none_is_an_error_not_the_nominal_floor(forgetful_module):
    """make_terrain reads None as the nominal flat floor: a user's terrain function without its
    `return` ran on the flat floor under the user's terrain name, exit 0, d_m that of flat."""
    from sphere_track.experiment import build

    plain = plain_config("planner=pure_pursuit", "trajectory.t_end=1", "log_mcap=false")
    plain["terrain"] = {"_target_": "forgetful_mine.soft_floor", "name": "soft"}
    with pytest.raises(TypeError) as exc:
        build(plain)
    assert str(exc.value) == ("terrain._target_ 'forgetful_mine.soft_floor' returned None, not a terrain "
                              "(a return missing?)")


def test_a_planner_target_is_checked_for_the_planner_interface(forgetful_module):
    """An object without dt_s/reset/step got as far as the loop (AttributeError on dt_s inside the
    period check); it is named once, when it is built."""
    from sphere_track.experiment import build

    plain = plain_config("trajectory.t_end=1", "log_mcap=false")
    plain["planner"] = {"_target_": "forgetful_mine.NotAPlanner", "name": "np"}
    with pytest.raises(TypeError) as exc:
        build(plain)
    assert str(exc.value) == ("planner._target_ 'forgetful_mine.NotAPlanner' built a NotAPlanner without "
                              "dt_s, reset, step (sphere_track.interfaces.Planner)")


@pytest.mark.parametrize("group, name", [("planner", "vanmpc"), ("planner", "mpc"), ("terrain", "grass"),
                                         ("trajectory", "sine")])
def test_a_target_cannot_take_a_built_in_configs_name(group, name, tmp_path, monkeypatch):
    """The report tells planners, terrains and trajectories apart by their names: a pure pursuit
    named `vanmpc` stood in Table II as the paper's VAN-MPC, bolded as the paper's best, and the
    claim "VAN-MPC has the lowest d_m" was scored held on it."""
    from sphere_track.experiment import build
    from sphere_track.schema import ConfigError

    (tmp_path / "open_mine.py").write_text("def anything(**kwargs):\n    raise AssertionError('built')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    plain = plain_config("planner=pure_pursuit", "terrain=grass", "trajectory.t_end=1", "log_mcap=false")
    plain[group] = dict(plain[group], name=name)
    if group != "planner":  # any target will do: the name is refused before it is called
        plain[group] = {"_target_": "open_mine.anything", "name": name}
    # refused by the schema's check, which builds nothing (exit 2 at the CLI), and by the build
    assert schema_error(plain).startswith(f"{group}.name: '{name}' is the name of the packaged {group} config ")
    with pytest.raises(ConfigError) as exc:
        build(plain)
    assert str(exc.value).startswith(f"{group}.name: '{name}' is the name of the packaged {group} config "), exc.value


def test_the_shipped_target_baseline_keeps_its_name():
    from sphere_track.experiment import build

    c = build(plain_config("planner=pure_pursuit", "trajectory.t_end=1", "log_mcap=false"))
    assert c.labels["planner"] == "pure_pursuit"


@pytest.mark.parametrize("body, message", [
    ("def f(:\n    pass\n", "cannot import 'broken_mine' (SyntaxError: invalid syntax (broken_mine.py, line 1))"),
    ("import math\nraise RuntimeError('no licence file')\n",
     "cannot import 'broken_mine' (RuntimeError: no licence file, at "),
])
def test_a_user_module_that_fails_to_import_is_one_line(tmp_path, monkeypatch, cli, body, message):
    """Only ImportError was caught: a syntax error or an exception in the module's body printed
    a 70-line traceback through pydantic and exited 1, for `config` as for `run`."""
    (tmp_path / "broken_mine.py").write_text(body)
    monkeypatch.syspath_prepend(str(tmp_path))
    conf = tmp_path / "c" / "planner"
    conf.mkdir(parents=True)
    (conf / "bk.yaml").write_text("_target_: broken_mine.Planner\nname: bk\n")
    code, _, err = cli("config", "-cd", str(tmp_path / "c"), "planner=bk")
    assert code == 2 and err.count("\n") == 1, err
    assert message in err, err
    assert "line 1))" in err or err.endswith("broken_mine.py:2)\n"), err


def test_a_terrain_target_changed_after_building_runs_its_own_physics(tmp_path, monkeypatch):
    """make_terrain keys a terrain's compiled plant RHS by its config: a user's terrain that takes
    grass and then makes it stickier (a surface replaced) ran the compiled RHS of plain grass —
    d_m that of grass to the last bit — while the interpreted plant (backend.compiled=false) ran
    the stickier ground."""
    from sphere_track.experiment import build, run

    (tmp_path / "sticky_mine.py").write_text('''
import dataclasses

from sphere_track.terrain import make_terrain


def stickier(robot, seed, grass: dict, factor: float = 5.0):
    t = make_terrain(grass, robot, seed)
    s = t.surfaces["grass"]
    t.surfaces["grass"] = dataclasses.replace(s, rolling_coulomb=s.rolling_coulomb * factor)
    return t
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    base = plain_config("planner=pure_pursuit", "terrain=grass", "trajectory.t_end=3", "log_mcap=false")
    grass = run(build(base)).metrics["d_m"]
    d_m = {}
    for compiled in (True, False):
        plain = dict(base, terrain={"_target_": "sticky_mine.stickier", "name": "sticky",
                                    "grass": dict(base["terrain"])},
                     backend=dict(base["backend"], compiled=compiled))
        d_m[compiled] = run(build(plain)).metrics["d_m"]
    assert d_m[True] != grass
    assert d_m[True] == pytest.approx(d_m[False], abs=1e-9)


@pytest.fixture
def careless_module(tmp_path, monkeypatch):
    (tmp_path / "careless_mine.py").write_text('''
import json

import numpy as np

from sphere_track.baselines.pure_pursuit import PurePursuit
from sphere_track.interfaces import PlannerOutput


class LocalFrame(PurePursuit):
    """Pure pursuit that also keeps its position from the start, computed in obs.x as if that
    array were its own."""

    def reset(self, obs):
        self.origin = np.array(obs.x[:2])

    def step(self, obs, k):
        out = super().step(obs, k)
        x = self.own(obs.x)
        x[:2] -= self.origin
        self.from_start = x[:2]
        return out

    def own(self, x):
        return x


class Copying(LocalFrame):
    def own(self, x):
        return x.copy()


class Bad(PurePursuit):
    def __init__(self, trajectory, robot, what: str = "shape"):
        super().__init__(trajectory, robot)
        self.what = what

    def step(self, obs, k):
        out = super().step(obs, k)
        if k < 2:
            return out
        if self.what == "shape":
            out.command = np.array([0.3, 0.0, 1.0])
        elif self.what == "nan":
            out.command = np.array([np.nan, 0.0])
        elif self.what == "array":
            return out.command
        elif self.what == "prediction":
            out.prediction = obs.x
        return out
''')
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_planner_writing_into_its_observation_does_not_move_the_robot(careless_module):
    """The backend's obs.x, obs.q, obs.qdot are views of the plant's state: a user's planner that
    subtracted its origin from obs.x in place (and added it back) teleported the simulated robot
    by the origin within each planner step — the logged pose at t = 0 was (0, 0), not the initial
    pose — and the run exited 0 with a wrong d_m. The Gym environment copies its observations, so
    the same planner as a policy there gave another d_m than `run`."""
    from sphere_track.experiment import build, run

    base = plain_config("terrain=flat", "trajectory.t_end=3", "initial_pose=[1.0,0.5,0.0]", "log_mcap=false")
    results = {}
    for cls in ("LocalFrame", "Copying"):
        plain = dict(base, planner={"_target_": f"careless_mine.{cls}", "name": cls.lower()})
        results[cls] = run(build(plain))
    pose = results["LocalFrame"].records.array("pose")
    np.testing.assert_array_equal(pose[0], [1.0, 0.5, 0.0])
    assert results["LocalFrame"].metrics["d_m"] == results["Copying"].metrics["d_m"]


@pytest.mark.parametrize("what, error, message", [
    ("shape", ValueError,
     "planner 'careless_mine.Bad': step(k=2) returned a command of shape (3,), not (2,) [v_d, q_rd]"),
    ("nan", FloatingPointError, "planner 'careless_mine.Bad': step(k=2) returned a non-finite command [nan, 0.0]"),
    ("array", TypeError, "planner 'careless_mine.Bad': step(k=2) returned a ndarray, not a PlannerOutput"),
    ("prediction", ValueError,
     "planner 'careless_mine.Bad': step(k=2) returned a prediction of shape (3,), not (n, 3) poses"),
])
def test_a_planner_step_that_breaks_the_interface_is_named(careless_module, what, error, message):
    """They failed later and elsewhere: 'operands could not be broadcast', 'bottom controllers got
    a non-finite state or command', "'numpy.ndarray' object has no attribute 'command'"."""
    from sphere_track.experiment import build, run

    plain = plain_config("terrain=flat", "trajectory.t_end=1", "log_mcap=false")
    plain["planner"] = {"_target_": "careless_mine.Bad", "name": "bad", "what": what}
    with pytest.raises(error) as exc:
        run(build(plain))
    assert str(exc.value) == message


def test_a_user_planners_rate_known_once_built_is_bad_input_in_one_line(tmp_path, monkeypatch, cli):
    # a planner whose dt_s the config does not give (a property here) is checked when it is built:
    # a single run says it in one line with exit 2, as the schema's checks do; run.log and
    # failed.json keep it
    (tmp_path / "odd_rate.py").write_text(
        "from sphere_track.baselines.pure_pursuit import PurePursuit\n\n"
        "class Odd(PurePursuit):\n"
        "    dt_s = property(lambda self: 0.03, lambda self, value: None)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    conf = tmp_path / "conf" / "planner"
    conf.mkdir(parents=True)
    (conf / "odd.yaml").write_text("_target_: odd_rate.Odd\nname: odd\n")
    run_dir = tmp_path / "run"
    code, _, err = cli("run", "-cd", str(tmp_path / "conf"), "planner=odd", "trajectory.t_end=0.2",
                       "log_mcap=false", f"hydra.run.dir={run_dir}")
    assert code == 2, err
    assert err.strip() == "error: planner.dt_s (0.03) must be a whole multiple of controller.dt_s (0.02)"
    assert json.loads((run_dir / "failed.json").read_text())["type"] == "ConfigError"
    assert "job refused: ConfigError: planner.dt_s (0.03)" in (run_dir / "run.log").read_text()


def test_a_user_planner_may_ask_for_the_runs_seed(tmp_path, monkeypatch):
    # a stochastic planner (an RL policy's sampling) follows seed=0,1,...: the loop hands it the
    # run's seed when its signature names one, as it does a terrain's
    from sphere_track.experiment import build

    (tmp_path / "seeded_mine.py").write_text(
        "from sphere_track.baselines.pure_pursuit import PurePursuit\n\n"
        "class Seeded(PurePursuit):\n"
        "    def __init__(self, trajectory, robot, seed):\n"
        "        super().__init__(trajectory, robot)\n"
        "        self.seed_given = seed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    plain = plain_config("planner=pure_pursuit", "terrain=flat", "trajectory.t_end=1", "log_mcap=false", "seed=7")
    plain["planner"] = {"_target_": "seeded_mine.Seeded", "name": "seeded"}
    assert build(plain).planner.seed_given == 7
    plain["planner"]["seed"] = 3  # the loop's to give, not the config's
    assert "seed is given by the loop to a planner" in schema_error(plain)
