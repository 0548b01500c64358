"""The on-disk cache of composed configs and passed schema checks (sphere_track.config_cache):
a cached config is the one Hydra composes, an edit to a config file is seen at once, and nothing
that failed, or whose check reads more than the config, is remembered."""

from __future__ import annotations

import os

import pytest
from omegaconf import OmegaConf

from sphere_track import config_cache
from sphere_track.compose import HydraArgs, UserError, compose, compose_run, to_plain, validate_composed


@pytest.fixture(autouse=True)
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SPHERE_TRACK_CONFIG_CACHE", raising=False)
    return tmp_path / "cache" / "config"


@pytest.fixture(scope="module")
def _shared_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("shared-cache")


@pytest.fixture
def shared_cache(cache, _shared_dir, monkeypatch):
    """One cache for a parametrised comparison's cases (in place of the test's own): a case may
    read the groups' compose another case stored, as a user's second config does. For tests that
    compare results with Hydra's and count no entries; the first case of each group combination
    still composes it."""
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(_shared_dir))
    return _shared_dir / "config"


def _stored(cache, kind):
    return sorted(p.name for p in cache.glob(f"{kind}-*")) if cache.is_dir() else []


@pytest.mark.parametrize("with_hydra", [False, True])
def test_a_cached_compose_is_the_composed_config(cache, with_hydra):
    overrides = ["planner=mpc", "trajectory=gerono", "seed=4"]
    fresh = compose(overrides, with_hydra=with_hydra)
    first = compose(overrides, with_hydra=with_hydra, cached=True)
    # without the hydra node the groups' compose is kept too: seed=4 is applied to it (below)
    assert len(_stored(cache, "composed")) == (1 if with_hydra else 2)
    again = compose(overrides, with_hydra=with_hydra, cached=True)  # from the file
    for cfg in (first, again):
        # unresolved: ${now:...} in the hydra node reads the clock when resolved
        assert OmegaConf.to_container(cfg) == OmegaConf.to_container(fresh)
        assert OmegaConf.to_yaml(cfg) == OmegaConf.to_yaml(fresh)
        assert OmegaConf.is_struct(cfg)  # unknown keys still raise, as on Hydra's own config
    if with_hydra:
        assert OmegaConf.get_type(again, "hydra") is OmegaConf.get_type(fresh, "hydra")
    compose(["planner=mpc", "seed=5"], cached=True)
    # other overrides: another entry, and its groups' compose (["planner=mpc"]) another
    assert len(_stored(cache, "composed")) == (3 if with_hydra else 4)


def test_an_edited_config_file_is_composed_afresh(cache, tmp_path):
    conf = tmp_path / "user_conf"
    (conf / "trajectory").mkdir(parents=True)
    mine = conf / "trajectory" / "mysine.yaml"
    mine.write_text("name: sine\nspeed: 0.5\namplitude: 1.0\nomega: 0.25\nt_end: 5.0\n")
    args = HydraArgs(config_dirs=[str(conf)])
    assert compose(["trajectory=mysine"], args, cached=True).trajectory.amplitude == 1.0
    assert compose(["trajectory=mysine"], args, cached=True).trajectory.amplitude == 1.0
    st = mine.stat()
    mine.write_text("name: sine\nspeed: 0.5\namplitude: 3.0\nomega: 0.25\nt_end: 5.0\n")
    os.utime(mine, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a new stamp even on a coarse clock
    assert compose(["trajectory=mysine"], args, cached=True).trajectory.amplitude == 3.0
    (conf / "trajectory" / "other.yaml").write_text(mine.read_text())  # a file added: a new key too
    assert compose(["trajectory=other"], args, cached=True).trajectory.amplitude == 3.0


def test_mistakes_are_never_cached(cache):
    for _ in range(2):
        with pytest.raises(UserError, match="unknown planner 'nope'"):
            compose(["planner=nope"], cached=True)
        with pytest.raises(UserError, match="planner.horizon"):
            validate_composed(compose(["planner.horizon=0"], cached=True), cached=True)
    assert _stored(cache, "checked") == []


def test_a_passed_check_is_remembered_only_for_self_contained_configs(cache):
    validate_composed(compose(["planner=mpc"]), cached=True)
    assert len(_stored(cache, "checked")) == 1
    plain = to_plain(compose(["planner=mpc"]))
    assert config_cache.passed_before(config_cache.check_key(plain))
    # what the check reads beyond the config: a port (live), a key file (robot), the user's code
    assert config_cache.check_key({**plain, "live": True}) is None
    assert config_cache.check_key({**plain, "backend": {"name": "robot"}}) is None
    assert config_cache.check_key({**plain, "planner": {"_target_": "my.Planner", "name": "x"}}) is None
    # another value is another key, never a pass it did not earn
    other = {**plain, "seed": plain["seed"] + 1}
    assert not config_cache.passed_before(config_cache.check_key(other))


def test_switched_off(cache, monkeypatch):
    monkeypatch.setenv("SPHERE_TRACK_CONFIG_CACHE", "0")
    compose(["planner=mpc"], cached=True)
    validate_composed(compose(["planner=mpc"]), cached=True)
    assert not cache.exists()


def test_compose_run_is_the_job_config_hydra_runs(cache):
    """The config one run is composed into (once, by the CLI) holds the same job config as a
    compose does, and the hydra node Hydra's run mode fills: the job's name and mode."""
    for overrides in ([], ["planner=mpc", "trajectory=gerono"], ["terrain=varied", "seed=3"]):
        run_cfg = compose_run(overrides, cached=True)
        assert to_plain(run_cfg) == to_plain(compose(overrides))
        assert to_plain(compose_run(overrides, cached=True)) == to_plain(run_cfg)  # from the cache
        assert run_cfg.hydra.job.name == "main" and str(run_cfg.hydra.mode) == "RunMode.RUN"
        assert list(run_cfg.hydra.overrides.task) == overrides


def test_the_cache_stays_bounded(cache, monkeypatch):
    monkeypatch.setattr(config_cache, "MAX_ENTRIES", 4)
    for seed in range(7):
        compose(["planner=mpc", f"seed={seed}"], cached=True)
    kept = _stored(cache, "composed")
    assert 2 <= len(kept) <= 4
    from sphere_track.compose import conf_root

    newest = config_cache.compose_key(conf_root(), "config", ["planner=mpc", "seed=6"], False)
    assert f"composed-{newest}" in kept  # the oldest went, the newest stays


def test_the_bound_drops_the_least_recently_used_not_the_oldest_written(cache, monkeypatch):
    """The bound dropped the oldest-written entries: a config read every day but composed long
    ago went first, where `cache --prune` goes by last use (cache_prune.last_used)."""
    import os
    import time

    from sphere_track.compose import conf_root

    monkeypatch.setattr(config_cache, "MAX_ENTRIES", 4)
    planners = ("mpc", "vanmpc", "anmpc_small", "anmpc_large")
    keys = [config_cache.compose_key(conf_root(), "config", [f"planner={p}"], False) for p in planners]
    for p in planners:
        compose([f"planner={p}"], cached=True)
    now = time.time()
    for i, key in enumerate(keys):
        path = cache / f"composed-{key}"
        written = now - 86400 * (10 - i)  # planner=mpc's written first, ten days ago
        os.utime(path, (now if i == 0 else written, written))  # ... and read just now
    compose(["planner=mpc_oracle"], cached=True)  # a fifth entry: the bound removes three
    kept = _stored(cache, "composed")
    assert f"composed-{keys[0]}" in kept and f"composed-{keys[1]}" not in kept, kept


@pytest.mark.parametrize("run_dir", ["/tmp/somewhere/r1", "out/${now:%H-%M}_${planner.name}", "'a dir, quoted'"])
def test_a_run_dir_of_its_own_shares_the_cached_config(cache, run_dir):
    """Runs that differ only in hydra.run.dir share one cache entry, and each gets the config a
    compose with its run dir gives (the value as Hydra parses it, the override recorded in order)."""
    for d in (run_dir, run_dir.replace("r1", "r2").replace("a dir", "b dir")):
        overrides = ["planner=mpc", f"hydra.run.dir={d}", "seed=2"]
        cached = compose_run(overrides, cached=True)
        fresh = compose_run(overrides)
        assert OmegaConf.to_container(cached) == OmegaConf.to_container(fresh)
        assert OmegaConf.to_container(cached.hydra.overrides.hydra) == [f"hydra.run.dir={d}", "hydra.mode=RUN"]
    # one entry for both runs, and one for its groups' compose (planner=mpc: seed=2 applied to it)
    assert len(_stored(cache, "composed")) == 2


def test_values_copied_from_the_environment_are_not_cached(cache, monkeypatch):
    monkeypatch.setenv("ST_TEST_VALUE", "one")
    overrides = ["planner=mpc", "hydra.job.env_copy=[ST_TEST_VALUE]"]
    assert compose_run(overrides, cached=True).hydra.job.env_set.ST_TEST_VALUE == "one"
    assert compose(overrides, with_hydra=True, cached=True).hydra.job.env_set.ST_TEST_VALUE == "one"
    monkeypatch.setenv("ST_TEST_VALUE", "two")
    assert compose_run(overrides, cached=True).hydra.job.env_set.ST_TEST_VALUE == "two"
    assert compose(overrides, with_hydra=True, cached=True).hydra.job.env_set.ST_TEST_VALUE == "two"
    assert _stored(cache, "composed") == []


@pytest.mark.parametrize("overrides", [["planner=vanmpc"], ["planner=mpc_oracle", "terrain=grass", "seed=3"],
                                       ["trajectory=gerono", "initial_pose=[1.0,2.0,0.5]", "realtime=true"]])
def test_a_run_built_from_a_remembered_check_is_the_run_built_from_the_schema(cache, overrides):
    """build() reads the schema's dump kept with a passed check (config_cache.checked): the
    components it makes from it are those it makes from the RunConfig itself."""
    from sphere_track.experiment import build
    from sphere_track.schema import check

    plain = to_plain(compose(["progress=false", "log_mcap=false", *overrides]))
    validate_composed(compose(["progress=false", "log_mcap=false", *overrides]), cached=True)
    assert config_cache.checked_dump(config_cache.check_key(plain)) == check(plain).model_dump(by_alias=True)
    ours, theirs = build(plain), build(check(plain))
    for field in ("robot", "control_dt_s", "labels", "terrain_cfg", "realtime", "metric_params"):
        assert getattr(ours, field) == getattr(theirs, field), field
    assert (ours.initial_pose == theirs.initial_pose).all()
    assert ours.trajectory.name == theirs.trajectory.name and ours.trajectory.t_end == theirs.trajectory.t_end


def test_a_run_of_a_config_checked_before_imports_no_schema(cache, tmp_path):
    """The schema's pydantic models (~60 ms to build at a run's start) are not built for a config
    that passed before: checked once in one process, built in a fresh one."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from sphere_track.compose import compose, to_plain, validate_composed\n"
            "cfg = compose(['progress=false', 'log_mcap=false', 'trajectory.t_end=0.3'])\n"
            "if sys.argv[1] == 'check':\n"
            "    validate_composed(cfg, cached=True)\n"
            "else:\n"
            "    from sphere_track.experiment import build, run\n"
            "    run(build(to_plain(cfg)))\n"
            "    print('schema' if 'sphere_track.schema' in sys.modules else 'no schema')\n")
    env = {**os.environ, "SPHERE_TRACK_CACHE": str(cache.parent)}
    subprocess.run([sys.executable, "-c", code, "check"], env=env, check=True, timeout=60)
    out = subprocess.run([sys.executable, "-c", code, "run"], env=env, check=True, timeout=60,
                         capture_output=True, text=True)
    assert out.stdout.strip() == "no schema"


@pytest.mark.parametrize("overrides, run_dir", [
    (["planner=vanmpc", "terrain=flat", "hydra/launcher=joblib", "+hydra.job.env_set.X=1", "seed=2"], "/tmp/r1"),
    (["~metrics", "++trajectory.t_end=3", "hydra.verbose=false", "planner.Q=[1,2,3]"], "runs/a-b/c_d.e"),
    (["hydra=x", "hydras.key=1", "planner@foo=mpc"], "rel/dir"),
])
def test_the_run_dir_shortcut_reads_overrides_as_hydras_parser_does(overrides, run_dir):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from sphere_track.compose import _simple_hydra_lines, run_overrides

    full = run_overrides([*overrides, f"hydra.run.dir={run_dir}"])
    line = f"hydra.run.dir={run_dir}"
    got = _simple_hydra_lines(full, line)
    parser = OverridesParser.create()
    override = parser.parse_override(line)
    assert got == (override.key_or_group, override.value(),
                   [o.input_line for o in parser.parse_overrides(full) if o.is_hydra_override()])


@pytest.mark.parametrize("line", [f"hydra.run.dir={d}" for d in
                                  ("1234", "true", "null", "'/quoted/dir'", "/tmp/${now:%H}", "/tmp/a b", "/tmp/a,b",
                                   "[/tmp/a]")] + ["+hydra.run.dir=/tmp/a", "hydra.run.dir@x=/tmp/a", "planner.x=/tmp/a"])
def test_anything_but_a_plain_hydra_path_goes_through_hydras_parser(line):
    from sphere_track.compose import _simple_hydra_lines

    assert _simple_hydra_lines([line], line) is None


# --- value overrides applied to the groups' compose (compose._with_values) -----------------------

VALUE_CASES = [
    ["seed=3"], ["planner=vanmpc", "terrain=grass", "seed=7"], ["trajectory.t_end=1.5", "planner=mpc"],
    ["planner=mpc", "planner.horizon=20", "planner.horizon=12"], ["planner.solver.name=ipopt"],
    ["planner.solver.compiled=false", "progress=False"], ["robot.R=0.41", "backend.rtol=1e-7"],
    ["experiment=table1", "seed=2"], ["terrain=rubber", "trajectory=gerono", "uncertainty=dv04", "trajectory.scale=2"],
    ["seed=-0"], ["trajectory.t_end=.5"], ["trajectory.t_end=5."], ["trajectory.t_end=5e1"], ["log_mcap=NULL"],
    ["trajectory.name=gerono"],
]


@pytest.mark.parametrize("overrides", VALUE_CASES, ids=" ".join)
def test_plain_values_on_the_groups_compose_are_hydras_compose(shared_cache, overrides):
    """A config whose overrides are group options and plain values is the compose of the groups
    alone with the values applied as Hydra applies a config override; it equals Hydra's own
    compose of the whole line (text, contents, struct flag), from the cache too."""
    from sphere_track.compose import _hydra_compose

    want = _hydra_compose(HydraArgs(), overrides, False)
    for _ in range(2):
        got = compose(overrides, cached=True)
        assert OmegaConf.to_yaml(got) == OmegaConf.to_yaml(want)
        assert OmegaConf.to_container(got) == OmegaConf.to_container(want)
        assert OmegaConf.is_struct(got)


def test_a_new_value_of_a_composed_config_composes_nothing(cache, monkeypatch):
    from sphere_track import compose as C

    compose(["planner=mpc", "seed=1"], cached=True)  # the groups' compose is left in the cache
    calls = []
    hydra_compose = C._hydra_compose
    monkeypatch.setattr(C, "_hydra_compose", lambda *a: calls.append(a) or hydra_compose(*a))
    cfg = compose(["planner=mpc", "seed=99", "trajectory.t_end=2.5"], cached=True)
    assert calls == [] and cfg.seed == 99 and cfg.trajectory.t_end == 2.5 and cfg.planner.name == "mpc"
    compose(["planner=mpc", "seed='99'"], cached=True)  # quoted: Hydra's parser reads it
    assert len(calls) == 1


@pytest.mark.parametrize("line, value", [
    ("7", 7), ("-0", 0), ("+3", 3), ("1.5", 1.5), (".5", 0.5), ("5.", 5.0), ("1e-3", 1e-3), ("2E+2", 200.0),
    ("true", True), ("FALSE", False), ("Null", None), ("ipopt", "ipopt"), ("_x1", "_x1"),
])
def test_plain_values_read_as_hydras_grammar_reads_them(line, value):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from sphere_track.compose import plain_value

    hydra = OverridesParser.create().parse_override(f"k={line}").value()
    assert plain_value(line) == hydra == value and type(plain_value(line)) is type(hydra)


@pytest.mark.parametrize("line", ["inf", "nan", "-inf", "1_000", "007", "'a'", "a-b", "a.b", "[1,2]", "${seed}",
                                  "1,2", "", "a b", "range(3)"])
def test_anything_else_is_left_to_hydras_parser(line):
    from sphere_track.compose import _NOT_PLAIN, plain_value

    assert plain_value(line) is _NOT_PLAIN


def test_a_bad_value_override_fails_as_hydra_fails_it(cache):
    for _ in range(2):
        with pytest.raises(UserError, match="unknown key 'trajectory.nope'"):
            compose(["planner=mpc", "trajectory.nope=1"], cached=True)
        with pytest.raises(UserError, match="unknown planner 'nope'"):
            compose(["planner=nope", "seed=1"], cached=True)


RUN_CASES = [
    ["seed=3"], ["planner=vanmpc", "terrain=grass", "seed=7"],
    ["trajectory.t_end=1.5", "planner=mpc", "hydra.run.dir=/tmp/x/y"],
    ["planner=mpc", "planner.horizon=20", "hydra.job.chdir=False", "seed=2"], ["experiment=table1", "seed=2"],
    ["log_mcap=false", "progress=false", "trajectory.t_end=0.5", "hydra.run.dir=/tmp/q"],
]


@pytest.mark.parametrize("overrides", RUN_CASES, ids=" ".join)
def test_plain_values_on_the_groups_run_compose_are_hydras_run_compose(shared_cache, overrides):
    """The same for one run's config, hydra node and all: the values applied, and the task
    overrides and the override dirname Hydra records, as Hydra's run compose of the whole line."""
    from sphere_track.compose import _compose_run, run_overrides

    want = _compose_run(run_overrides(overrides))
    for _ in range(2):
        got = compose_run(overrides, cached=True)
        assert OmegaConf.to_yaml(got) == OmegaConf.to_yaml(want)
        assert OmegaConf.to_container(got) == OmegaConf.to_container(want)
        assert OmegaConf.get_type(got, "hydra") is OmegaConf.get_type(want, "hydra")


def test_a_new_value_of_a_run_composed_before_composes_nothing(cache, monkeypatch):
    from sphere_track import compose as C

    compose_run(["planner=mpc", "seed=1"], cached=True)
    calls = []
    compose_run_ = C._compose_run
    monkeypatch.setattr(C, "_compose_run", lambda lines: calls.append(lines) or compose_run_(lines))
    cfg = compose_run(["seed=5", "planner=mpc", "trajectory.t_end=2", "hydra.run.dir=/tmp/r5"], cached=True)
    assert calls == []
    assert list(cfg.hydra.overrides.task) == ["seed=5", "planner=mpc", "trajectory.t_end=2"]
    assert cfg.hydra.job.override_dirname == "planner=mpc,seed=5,trajectory.t_end=2"
    assert cfg.seed == 5 and cfg.trajectory.t_end == 2 and cfg.hydra.run.dir == "/tmp/r5"
    with pytest.raises(UserError, match="unknown key 'trajectory.nope'"):  # Hydra's compose, Hydra's error
        compose_run(["planner=mpc", "trajectory.nope=1"], cached=True)
    assert len(calls) == 1


def test_switched_off_every_compose_is_hydras_of_the_whole_line(cache, monkeypatch):
    """SPHERE_TRACK_CONFIG_CACHE=0 is the switch back to Hydra's own compose: no compose of the
    groups alone with the values applied."""
    from sphere_track import compose as C

    monkeypatch.setenv("SPHERE_TRACK_CONFIG_CACHE", "0")
    lines, runs = [], []
    hydra_compose, compose_run_ = C._hydra_compose, C._compose_run
    monkeypatch.setattr(C, "_hydra_compose", lambda h, o, w: lines.append(list(o)) or hydra_compose(h, o, w))
    monkeypatch.setattr(C, "_compose_run", lambda o: runs.append(list(o)) or compose_run_(o))
    compose(["planner=mpc", "seed=3"], cached=True)
    compose_run(["planner=mpc", "seed=3"], cached=True)
    assert lines == [["planner=mpc", "seed=3"]] and runs == [["planner=mpc", "seed=3", "hydra.mode=RUN"]]


# --- each YAML file's parse, kept on disk (sphere_track.yaml_memo) ---------------------------

def _count_parses(monkeypatch) -> list:
    """Every PyYAML parse OmegaConf.load makes from here on, counted (one entry per file parsed)."""
    import omegaconf.omegaconf as oc

    parses: list = []
    real = oc.yaml.load

    def load(stream, Loader):  # noqa: N803 - PyYAML's own argument name
        parses.append(getattr(stream, "name", stream))
        return real(stream, Loader=Loader)

    monkeypatch.setattr(oc.yaml, "load", load)
    return parses


def test_a_fresh_process_parses_no_yaml_file_parsed_before(cache, monkeypatch):
    """A compose parses each config file once and keeps the parse on disk; a process that has
    not parsed them (the per-process memo emptied) composes another group combination from
    those copies, parsing only files it never saw, and gets Hydra's own compose."""
    from sphere_track import yaml_memo as YM
    from sphere_track.compose import conf_root

    parses = _count_parses(monkeypatch)
    YM._YAML.clear()
    compose(["planner=mpc", "terrain=rubber"])
    first = len(parses)
    assert first >= 10 and len(_stored(cache, "yaml")) == first  # ours and Hydra's own files

    YM._YAML.clear()  # a new process: only the disk remembers
    del parses[:]
    combo = ["planner=anmpc_large", "terrain=rubber", "trajectory=gerono"]
    ours = compose(combo, with_hydra=True)
    assert sorted(os.path.relpath(p, conf_root()) for p in parses) == [  # the files the first did not read
        "planner/anmpc_large.yaml", "planner/shared/adaptive.yaml", "trajectory/gerono.yaml"]
    monkeypatch.setenv("SPHERE_TRACK_CONFIG_CACHE", "0")  # Hydra's compose, every file parsed
    hydras = compose(combo, with_hydra=True)
    assert OmegaConf.to_yaml(ours) == OmegaConf.to_yaml(hydras)
    assert OmegaConf.to_container(ours) == OmegaConf.to_container(hydras)


def test_a_damaged_parse_on_disk_is_parsed_again(cache, monkeypatch):
    from sphere_track import yaml_memo as YM

    YM._YAML.clear()
    expected = OmegaConf.to_yaml(compose(["planner=mpc"]))
    for p in cache.glob("yaml-*"):
        p.write_bytes(p.read_bytes()[:7])  # truncated, as by a full disk
    YM._YAML.clear()
    parses = _count_parses(monkeypatch)
    assert OmegaConf.to_yaml(compose(["planner=mpc"])) == expected
    assert len(parses) >= 10  # every file parsed afresh, none read from the damaged copies


def test_a_multiruns_parent_parses_each_yaml_file_once_and_a_second_sweep_composes_nothing(cache, tmp_path,
                                                                                         monkeypatch, cli):
    """Hydra composes a sweep several times in its parent (its mode, the master, the batch check,
    each job of the basic launcher): inside yaml_memo every file is parsed once at most; and the
    same sweep in another dir takes every compose from the cache."""
    from sphere_track import yaml_memo as YM

    YM._YAML.clear()
    parses = _count_parses(monkeypatch)
    code, _, err = cli("run", "-m", "planner=mpc", "trajectory.t_end=0.2", "log_mcap=false",
                       f"hydra.sweep.dir={tmp_path / 'sweep'}")  # one job: Hydra still composes four times
    assert code == 0, err
    assert (tmp_path / "sweep" / "0_mpc_grass_sine_none_s0" / "metrics.json").is_file()
    assert parses and len(parses) == len(set(parses)), sorted(parses)

    # the same sweep again, elsewhere: every compose Hydra makes for it is read from the cache
    # (cli/sweep_configs.py), and each job's .hydra files are the first sweep's but for its dir
    from hydra._internal.config_loader_impl import ConfigLoaderImpl

    composed: list = []
    real = ConfigLoaderImpl.load_configuration
    monkeypatch.setattr(ConfigLoaderImpl, "load_configuration", lambda self, *a, **k: composed.append(k) or real(self, *a, **k))
    code, _, err = cli("run", "-m", "planner=mpc", "trajectory.t_end=0.2", "log_mcap=false",
                       f"hydra.sweep.dir={tmp_path / 'again'}")
    assert code == 0, err
    assert composed == []
    one, two = (tmp_path / d / "0_mpc_grass_sine_none_s0" / ".hydra" for d in ("sweep", "again"))
    for name in ("config.yaml", "overrides.yaml"):
        assert (one / name).read_text() == (two / name).read_text()
    assert (one / "hydra.yaml").read_text().replace(str(tmp_path / "sweep"), "DIR") == \
        (two / "hydra.yaml").read_text().replace(str(tmp_path / "again"), "DIR")


@pytest.mark.parametrize("sweep_dir", ["/tmp/sweeps/a", "'a dir, quoted'"])
def test_a_sweep_dir_of_its_own_shares_the_cached_config(cache, sweep_dir):
    """`run -m`'s plan composes the sweep with its dir: composed and cached without the dir line,
    which is then applied as Hydra applies it; another dir reads the same entry."""
    from conftest import same_config

    for d in (sweep_dir, sweep_dir.replace("a", "b")):
        lines = ["planner=mpc", "seed=3", f"hydra.sweep.dir={d}", "hydra/launcher=submitit_local"]
        ours = compose(lines, with_hydra=True, cached=True)
        same_config(ours, compose(lines, with_hydra=True), cache=False)  # ${now:} is resolved at different times
    assert len(_stored(cache, "composed")) == 1


def test_a_config_read_back_has_the_time_of_this_call(cache):
    """A run's default dir is ``runs/${now:...}``: a config read back from the cache resolves
    ``${now:}`` at this call, as a compose now does, not at the time it was first composed (every
    run of a config once went into its first run's dir)."""
    from hydra.core.utils import setup_globals

    overrides = ["planner=mpc", "seed=1"]
    first = compose_run(overrides, cached=True)  # composed by Hydra: its merges resolve some ${now:}
    assert OmegaConf.get_cache(first).get("now"), "nothing to resolve again: the test would prove nothing"
    try:
        OmegaConf.register_new_resolver("now", lambda fmt: "later-" + fmt, use_cache=True, replace=True)
        again = compose_run(overrides, cached=True)  # read back from the cache
        assert OmegaConf.select(again, "hydra.run.dir").startswith("runs/later-%Y-%m-%d/later-%H-%M-%S_mpc")
        OmegaConf.clear_resolver("now")  # a process that has made no Hydra yet (`run` on a hit)
        fresh = compose_run(overrides, cached=True)
        assert not OmegaConf.get_cache(fresh).get("now")  # nothing stale: resolved when first read
    finally:
        setup_globals()  # Hydra's own ${now:} back


def test_a_config_that_no_longer_pickles_is_not_kept_and_the_compose_goes_on(tmp_path, monkeypatch):
    """In a SLURM task Hydra's plugin scan executes each plugin's module again: a structured node
    made before it names a class its module no longer holds, pickle refuses it, and the job failed
    in store_composed (seen once in make test: "Can't pickle SlurmQueueConf: it's not the same
    object").  Here the same: a node of a dataclass whose module then holds another class of
    that name.  Nothing is stored, nothing raised; the next compose is a miss."""
    import dataclasses
    import sys
    import types

    from omegaconf import OmegaConf

    from sphere_track import config_cache

    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path))
    mod = types.ModuleType("st_replugged")
    monkeypatch.setitem(sys.modules, "st_replugged", mod)

    def conf_class():
        @dataclasses.dataclass
        class QueueConf:
            partition: str = "debug"
        QueueConf.__module__, QueueConf.__qualname__ = "st_replugged", "QueueConf"
        return QueueConf

    mod.QueueConf = conf_class()
    cfg = OmegaConf.create({"launcher": OmegaConf.structured(mod.QueueConf)})
    mod.QueueConf = conf_class()  # the module executed again
    key = "a" * 64
    config_cache.store_composed(key, cfg)
    assert config_cache.load_composed(key) is None
    assert not list(tmp_path.rglob("composed-*"))
