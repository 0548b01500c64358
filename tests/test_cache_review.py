"""Cases where a cached compose could differ from Hydra's own (a review of sphere_track.config_cache
and its callers): each compares the cached result with the uncached one, on real config files."""

from __future__ import annotations

import os

import pytest

from sphere_track.compose import HydraArgs, UserError, compose

_SINE = "name: sine\nspeed: 0.5\namplitude: {}\nomega: 0.25\nt_end: 5.0\n"


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SPHERE_TRACK_CONFIG_CACHE", raising=False)
    return tmp_path / "cache" / "config"


@pytest.mark.parametrize("with_hydra", [False, True])
def test_an_edit_behind_a_symlinked_group_folder_is_seen(tmp_path, with_hydra):
    # a user's config dir whose group folder is a symlink to a shared one (Hydra follows it)
    shared = tmp_path / "shared" / "trajectory"
    shared.mkdir(parents=True)
    mine = shared / "mine.yaml"
    mine.write_text(_SINE.format(1.0))
    conf = tmp_path / "user_conf"
    conf.mkdir()
    (conf / "trajectory").symlink_to(shared, target_is_directory=True)
    (shared / "up").symlink_to(conf, target_is_directory=True)  # a cycle: each real folder is read once
    args = HydraArgs(config_dirs=[str(conf)])

    def amplitude(cached):
        return compose(["trajectory=mine"], args, with_hydra=with_hydra, cached=cached).trajectory.amplitude

    assert amplitude(True) == 1.0
    st = mine.stat()
    mine.write_text(_SINE.format(9.0))
    os.utime(mine, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert amplitude(False) == 9.0
    assert amplitude(True) == 9.0


def test_a_same_size_edit_that_keeps_the_mtime_is_seen(tmp_path):
    # cp -p, rsync -t, tar x and touch -r keep a file's mtime: a same-size edit made that way keeps
    # size and mtime, so the stamp holds the ctime too, which every write sets
    conf = tmp_path / "user_conf"
    (conf / "trajectory").mkdir(parents=True)
    mine = conf / "trajectory" / "mine.yaml"
    mine.write_text(_SINE.format(1.0))
    st = mine.stat()
    args = HydraArgs(config_dirs=[str(conf)])

    def amplitude(cached):
        return compose(["trajectory=mine"], args, cached=cached).trajectory.amplitude

    assert amplitude(True) == 1.0
    mine.write_text(_SINE.format(9.0))  # the same size
    os.utime(mine, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert (mine.stat().st_size, mine.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    assert amplitude(False) == 9.0
    assert amplitude(True) == 9.0


@pytest.mark.parametrize("with_hydra", [False, True])
def test_an_environment_variable_in_a_defaults_list_is_part_of_the_key(tmp_path, monkeypatch, with_hydra):
    # Hydra resolves a defaults list's ${oc.env:...} while composing: the choice is the environment's
    conf = tmp_path / "user_conf"
    (conf / "trajectory").mkdir(parents=True)
    (conf / "experiment").mkdir()
    (conf / "trajectory" / "a.yaml").write_text(_SINE.format(1.0))
    (conf / "trajectory" / "b.yaml").write_text(_SINE.format(2.0))
    (conf / "experiment" / "by_env.yaml").write_text(
        "# @package _global_\ndefaults:\n  - override /trajectory: ${oc.env:ST_REVIEW_TRAJ,a}\n")
    args = HydraArgs(config_dirs=[str(conf)])

    def amplitude(cached):
        return compose(["experiment=by_env"], args, with_hydra=with_hydra, cached=cached).trajectory.amplitude

    monkeypatch.setenv("ST_REVIEW_TRAJ", "a")
    assert amplitude(True) == 1.0
    monkeypatch.setenv("ST_REVIEW_TRAJ", "b")
    assert amplitude(False) == 2.0
    assert amplitude(True) == 2.0
    monkeypatch.delenv("ST_REVIEW_TRAJ")
    assert amplitude(True) == 1.0  # the default of the interpolation


@pytest.mark.parametrize("cached", [False, True])
def test_a_key_that_only_begins_with_hydra_is_the_jobs(cached):
    # `hydra.*` and `hydra/*` lines are Hydra's own (Override.is_hydra_override); `hydrant` is not
    assert compose(["+hydrant=1"], cached=cached).hydrant == 1
    assert compose(["+hydraulics.gain=2.5"], cached=cached).hydraulics.gain == 2.5
    with pytest.raises(UserError, match="unknown key 'hydrant'"):
        compose(["hydrant=1"], cached=cached)


# Numbers with a leading zero, exponents, signs: Hydra's lexer (OverrideLexer.g4: INT_UNSIGNED is
# '0' or [1-9] then digits, in an INT and in a FLOAT's integer part) is the reference.
@pytest.mark.parametrize("text", [
    "01.5", "00.5", "01e3", "00e1", "-01.5", "+00.", "0.5", "0.", "0e3", "10.25", "1.e3", "-0.0", "+.5e-2",
    "1e03", "00", "0", "-0", "10", "1.5e+0", "TRUE", "nULL", "x_1", "_",
])
def test_a_plain_value_is_the_one_hydras_parser_reads(text):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from sphere_track.compose import _NOT_PLAIN, plain_value

    ours = plain_value(text)
    if ours is _NOT_PLAIN:
        return  # left to Hydra's parser
    hydra = OverridesParser.create().parse_override(f"k={text}").value()
    assert (ours, type(ours)) == (hydra, type(hydra))


def test_a_value_with_a_leading_zero_on_a_composed_config_is_hydras(cache):
    for _ in range(2):  # the groups' compose stored, then read back
        assert compose(["seed=01.5"], cached=True).seed == compose(["seed=01.5"]).seed == "01.5"


@pytest.mark.parametrize("lines", [
    ["hydra.run.dir=/tmp/st_review/a", "++hydra.run.dir=/tmp/st_review/b"],
    ["hydra.run.dir=/tmp/st_review/a", "hydra.run={dir:/tmp/st_review/c}"],
    ["++hydra.run.dir=/tmp/st_review/b", "hydra.run.dir=/tmp/st_review/a"],
])
def test_a_run_dir_set_twice_is_the_one_hydra_sets(lines):
    # the cache composes without the `hydra.run.dir=` line and applies it last: a later line that
    # sets the same key (or its node) must still win, as it does in Hydra's compose
    from sphere_track.compose import compose_run

    hydra = compose_run(lines).hydra.run.dir
    for _ in range(2):  # stored, then read back
        assert compose_run(lines, cached=True).hydra.run.dir == hydra


def test_a_sweep_dir_set_twice_is_the_one_hydra_sets():
    lines = ["hydra.sweep.dir=/tmp/st_review/a", "++hydra.sweep.dir=/tmp/st_review/b"]
    hydra = compose(lines, with_hydra=True).hydra.sweep.dir
    assert hydra == "/tmp/st_review/b"
    for _ in range(2):
        assert compose(lines, with_hydra=True, cached=True).hydra.sweep.dir == hydra


class _RaisesOnLoad:
    def __init__(self, exc):
        self.exc = exc

    def __reduce__(self):  # unpickling calls int(*args): TypeError, or an import that fails
        return (int, ("1", 2, 3)) if self.exc is TypeError else (__import__, ("sphere_track_no_such_module",))


@pytest.mark.parametrize("exc", [TypeError, ImportError])
def test_a_damaged_check_entry_is_checked_again(exc):
    # a remembered check whose file no longer unpickles (damaged, or from other code) is a miss, as
    # a damaged composed entry is: never an error of the command
    import pickle

    from sphere_track import config_cache
    from sphere_track.compose import to_plain

    plain = to_plain(compose(["planner=mpc"]))
    key = config_cache.check_key(plain)
    config_cache._path("checked", key).parent.mkdir(parents=True, exist_ok=True)
    config_cache._path("checked", key).write_bytes(pickle.dumps({"planner": _RaisesOnLoad(exc)}))
    from sphere_track.schema import check

    assert config_cache.checked(plain) == check(plain).model_dump(by_alias=True)
    assert config_cache.checked_dump(key) == check(plain).model_dump(by_alias=True)  # rewritten


def test_a_config_with_a_number_for_a_key_is_reported_with_the_cache_on(tmp_path):
    # a YAML key `1:` beside string keys: the schema's one-line error, not the cache key's TypeError
    # (json.dumps(sort_keys=True) cannot order 1 and "name")
    from sphere_track.compose import validate_composed

    conf = tmp_path / "user_conf"
    (conf / "trajectory").mkdir(parents=True)
    (conf / "trajectory" / "int_key.yaml").write_text(_SINE.format(1.0) + "1: 2\n")
    args = HydraArgs(config_dirs=[str(conf)])
    for cached in (False, True):
        with pytest.raises(UserError, match="keys should be strings"):
            validate_composed(compose(["trajectory=int_key"], args, cached=cached), cached=cached)


def test_a_check_remembered_for_string_keys_is_not_one_for_number_keys(tmp_path):
    # surfaces named '1' and '2' pass the schema, 1 and 2 do not (names are strings): the key of a
    # remembered check tells them apart (JSON alone would write both as "1" and "2")
    from sphere_track.compose import conf_root, validate_composed

    conf = tmp_path / "user_conf"
    (conf / "terrain").mkdir(parents=True)
    text = (conf_root() / "terrain" / "varied.yaml").read_text()
    text = (text.replace("  rubber:\n", "  '1':\n").replace("  grass:\n", "  '2':\n")
            .replace("surface: rubber,", "surface: '1',").replace("{surface: grass}", "{surface: '2'}"))
    (conf / "terrain" / "named.yaml").write_text(text)
    (conf / "terrain" / "numbered.yaml").write_text(text.replace("  '1':\n", "  1:\n").replace("  '2':\n", "  2:\n"))
    args = HydraArgs(config_dirs=[str(conf)])
    validate_composed(compose(["terrain=named"], args, cached=True), cached=True)  # passes, remembered
    for cached in (False, True):
        with pytest.raises(UserError, match=r"terrain\.surfaces\[1\].*valid string"):
            validate_composed(compose(["terrain=numbered"], args, cached=cached), cached=cached)


def test_a_relative_search_path_is_read_from_the_current_dir(tmp_path, monkeypatch):
    # `hydra.searchpath=[file://my_conf]` is read from the cwd: two projects' my_conf whose files
    # happen to share names, sizes and mtimes (unpacked from archives, copied with cp -p) differ
    mtime = 1_700_000_000_000_000_000
    for project, amplitude in (("a", 1.0), ("b", 2.0)):
        mine = tmp_path / project / "my_conf" / "trajectory" / "mine.yaml"
        mine.parent.mkdir(parents=True)
        mine.write_text(_SINE.format(amplitude))
        os.utime(mine, ns=(mtime, mtime))
    lines = ["hydra.searchpath=[file://my_conf]", "trajectory=mine"]
    for project, amplitude in (("a", 1.0), ("b", 2.0)):
        monkeypatch.chdir(tmp_path / project)
        assert compose(lines).trajectory.amplitude == amplitude
        assert compose(lines, cached=True).trajectory.amplitude == amplitude


def test_a_compose_stored_by_other_code_is_a_new_key(tmp_path, monkeypatch):
    # the key's software: Hydra, OmegaConf... and the code that makes a cached compose out of
    # Hydra's (values applied on a groups' compose, run and sweep dirs applied): `git pull` in an
    # editable install changes no conf/ file, and an entry made by the old code must not be read
    # back.  A module of the tmp dir stands in for that code (rewriting the package's own would
    # change the keys of the tests running beside this one).
    from sphere_track import config_cache
    from sphere_track.compose import conf_root

    code = tmp_path / "st_review_code.py"
    code.write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(config_cache, "_CODE", (*config_cache._CODE, "st_review_code"))

    def key():
        return config_cache.compose_key(conf_root(), "config", ["seed=01.5"], False)

    before = key()
    assert key() == before
    st = code.stat()
    code.write_text("X = 2\n")  # the same size, as a checkout rewrites it
    os.utime(code, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert key() != before


_PLUGIN = '''
from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin


class LabSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider="lab", path="pkg://st_review_lab_conf")
'''

_EDIT_AND_COMPOSE = '''
import os, sys
from pathlib import Path
from sphere_track.compose import compose
mine = Path(sys.argv[1])
print(compose(["trajectory=lab"], cached=True).trajectory.amplitude)
st = mine.stat()
mine.write_text(mine.read_text().replace("amplitude: 1.0", "amplitude: 4.0"))
os.utime(mine, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
print(compose(["trajectory=lab"]).trajectory.amplitude, compose(["trajectory=lab"], cached=True).trajectory.amplitude)
'''


def test_config_dirs_a_search_path_plugin_adds_are_never_read_from_the_cache(tmp_path):
    # a lab's Hydra plugin (a SearchPathPlugin) puts its own config package on every search path:
    # its files are in no key, so an edit there must not be hidden by the cache. In a process of
    # its own: Hydra discovers plugins once per process.
    import subprocess
    import sys

    (tmp_path / "hydra_plugins" / "st_review_lab").mkdir(parents=True)
    (tmp_path / "hydra_plugins" / "st_review_lab" / "__init__.py").write_text(_PLUGIN)
    (tmp_path / "st_review_lab_conf" / "trajectory").mkdir(parents=True)
    (tmp_path / "st_review_lab_conf" / "__init__.py").write_text("")
    mine = tmp_path / "st_review_lab_conf" / "trajectory" / "lab.yaml"
    mine.write_text(_SINE.format(1.0))
    env = {**os.environ, "PYTHONPATH": str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", _EDIT_AND_COMPOSE, str(mine)], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1.0", "4.0", "4.0"]


def test_a_search_path_package_mapped_elsewhere_is_read_where_it_is(tmp_path, monkeypatch):
    # `pkg://st_review_lab.conf` whose conf/ is not inside st_review_lab/ (package-dir mapped, as
    # this project maps sphere_track.conf to conf/): the dir next to the package is not the one read
    (tmp_path / "st_review_lab").mkdir()
    (tmp_path / "st_review_lab" / "__init__.py").write_text(
        f"__path__.append({str(tmp_path / 'mapped')!r})  # st_review_lab.conf is mapped/conf\n")
    mine = tmp_path / "mapped" / "conf" / "trajectory" / "lab.yaml"
    mine.parent.mkdir(parents=True)
    (tmp_path / "mapped" / "conf" / "__init__.py").write_text("")
    mine.write_text(_SINE.format(1.0))
    monkeypatch.syspath_prepend(str(tmp_path))
    lines = ["hydra.searchpath=[pkg://st_review_lab.conf]", "trajectory=lab"]
    assert compose(lines, cached=True).trajectory.amplitude == 1.0
    st = mine.stat()
    mine.write_text(_SINE.format(4.0))
    os.utime(mine, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
    assert compose(lines).trajectory.amplitude == 4.0
    assert compose(lines, cached=True).trajectory.amplitude == 4.0


@pytest.mark.parametrize("run", [False, True])
def test_a_value_for_a_key_inside_a_list_fails_as_hydra_fails_it(run):
    # OmegaConf.update raises a ValueError for `planner.Q.x` (Q is a list): Hydra's compose reports
    # it as a mistake, so must the cached compose that applies the value itself (not a traceback)
    from sphere_track.compose import compose_run

    def go(cached):
        return compose_run(["planner.Q.x=1"], cached=cached) if run else compose(["planner.Q.x=1"], cached=cached)

    with pytest.raises(UserError) as hydra:
        go(False)
    for _ in range(2):  # the groups' compose stored, then read back
        with pytest.raises(UserError) as ours:
            go(True)
        assert str(ours.value) == str(hydra.value)


@pytest.mark.parametrize("cached", [False, True])
def test_a_config_dir_and_a_search_path_both_join_the_search_path(tmp_path, cached):
    # `-cd A hydra.searchpath=[file://B]`: hydra.main searches A (command line) and B (the
    # override); Hydra reads only the first hydra.searchpath line, so -cd as a line of its own
    # before the user's hid B from the check (`unknown trajectory 'from_b'`) of what Hydra runs
    from hydra.types import RunMode

    from sphere_track.compose import run_hydra

    dirs = {}
    for name, amplitude in (("a", 3.0), ("b", 2.0)):
        dirs[name] = tmp_path / name
        (dirs[name] / "trajectory").mkdir(parents=True)
        (dirs[name] / "trajectory" / f"from_{name}.yaml").write_text(_SINE.format(amplitude))
    args = HydraArgs(config_dirs=[str(dirs["a"])])
    for choice in ("from_a", "from_b"):
        lines = [f"hydra.searchpath=[file://{dirs['b']}]", f"trajectory={choice}"]
        hydra = run_hydra((str(dirs["a"]),)).compose_config(config_name="config", overrides=lines,
                                                            run_mode=RunMode.RUN)
        assert compose(lines, args, cached=cached).trajectory == hydra.trajectory
