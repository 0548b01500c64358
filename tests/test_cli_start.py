"""A cheap start (issue #13): commands import only what they use, `config` prints its YAML as
it is, and one run composed once by the CLI runs as hydra.main would run it."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest
import typer
import yaml


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))


def test_the_lazy_command_table_is_what_the_modules_register():
    """Every command a module registers is in LAZY_COMMANDS under that module, and nothing else is
    (a command added to a module but not to the table would vanish from the CLI)."""
    import importlib

    from sphere_track.cli.main import LAZY_COMMANDS

    registered = {}
    for module in set(LAZY_COMMANDS.values()):
        sub = typer.Typer()
        importlib.import_module(module).register(sub)
        for info in sub.registered_commands:
            registered[info.name or info.callback.__name__.replace("_", "-")] = module
    assert registered == LAZY_COMMANDS


def test_every_command_is_listed_and_runs_its_help(cli):
    from sphere_track.cli.main import LAZY_COMMANDS

    code, out, _ = cli("--help")
    assert code == 0
    listed = [line.split()[1] for line in out.splitlines() if line.startswith("│ ") and len(line.split()) > 2
              and line.split()[1][:1].isalpha() and not line.split()[1].startswith("-")]
    for name in ["run", "config", *LAZY_COMMANDS]:
        assert name in listed, name
        if name != "run":  # run's -h/--help is its own page
            code, out, err = cli(name, "--help")
            assert code == 0 and "Usage" in out, (name, err)


def _config_imports(*heavy: str, env: dict | None = None, fork: bool = True) -> tuple[str, list[str]]:
    code = ("import sys, importlib.metadata as md\n"
            "groups, scan = [], md.entry_points\n"
            "md.entry_points = lambda **kw: groups.append(kw.get('group')) or scan(**kw)\n"
            "from sphere_track.cli.main import main\n"
            + ("" if fork else "from sphere_track import forked_check\nforked_check._forkable = lambda: False\n") +
            "try:\n    main(['config', 'planner=mpc'])\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print('SCANNED', groups, file=sys.stderr)\n"
            f"print('HEAVY', sorted({{m.split('.')[0] if not m.startswith('sphere_track') else m for m in sys.modules if m.startswith({heavy!r})}}), file=sys.stderr)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=None if env is None else {**os.environ, **env})
    assert res.returncode == 0, res.stderr
    scanned = res.stderr.split("SCANNED", 1)[1].split("HEAVY", 1)[0].strip()
    assert "pydantic" not in scanned, scanned  # no scan of every distribution for pydantic plugins (cli/main.py)
    return res.stdout, res.stderr.split("HEAVY", 1)[1].strip()


def test_config_imports_no_other_command_nor_rich(tmp_path):
    heavy = ("rich", "sphere_track.cli.report_cmd", "sphere_track.cli.bench_cmd", "sphere_track.cli.robot_cmd",
             "scipy", "casadi", "pandas", "hydra", "pydantic")  # pydantic: Typer's options (cli/unset_options.py)
    # an empty cache, the check in this process (no fork): Hydra composes, the schema checks
    out, cold = _config_imports(*heavy, env={"SPHERE_TRACK_CACHE": str(tmp_path / "here")}, fork=False)
    assert "horizon:" in out and "pydantic" in cold  # the schema was built (and scanned for no plugin: above)
    assert "rich" not in cold and "cli" not in cold, cold
    # an empty cache, as the command runs: the schema is built in the child (sphere_track/forked_check.py)
    env = {"SPHERE_TRACK_CACHE": str(tmp_path / "cache")}
    out_forked, forked = _config_imports(*heavy, env=env)
    assert out_forked == out and forked == "['hydra', 'hydra_plugins']", forked
    out_warm, warm = _config_imports(*heavy, env=env)  # warm: the composed config and its passed check
    assert out_warm == out
    assert warm == "[]", warm


def test_options_not_given_build_no_coercion_and_given_ones_keep_typers():
    """cli/unset_options.py: the options a `run` command line does not give (Typer's --help and
    completion flags, -j/--jobs) build no pydantic adapter, and a given --jobs is still checked
    by Typer as before (exit 2 below 1, the value reaching the command)."""
    from typer.testing import CliRunner

    from sphere_track.cli import main

    cmd = typer.main.get_command(main.app)
    with cmd.make_context("sphere-track", ["run", "planner=mpc"]) as ctx:
        run = cmd.get_command(ctx, "run")
        with run.make_context("run", ["planner=mpc"], parent=ctx) as sub:
            assert sub.params["jobs"] is None and sub.args == ["planner=mpc"]
            unset = [p for p in [*cmd.get_params(ctx), *run.get_params(sub)] if hasattr(p, "_runtime_param")]
            assert {p.name for p in unset} >= {"install_completion", "show_completion", "help", "jobs", "multirun"}
            assert all(p._runtime_param is None for p in unset)
        with run.make_context("run", ["-j", "3", "planner=mpc"], parent=ctx) as sub:
            assert sub.params["jobs"] == 3
    res = CliRunner().invoke(main.app, ["run", "--jobs", "0", "planner=mpc"])
    assert res.exit_code == 2 and "Invalid value for '--jobs' / '-j': Input should be greater than or equal to 1" in res.output


def test_config_prints_long_values_on_one_line(cli):
    """The YAML is printed as it is: a console's line wrapping would break it when piped."""
    long_name = "a-planner-name-" + "x" * 150
    code, out, err = cli("config", "planner=mpc", f"planner.name={long_name}")
    assert code == 0, err
    assert yaml.safe_load(out)["planner"]["name"] == long_name
    code2, out2, _ = cli("config", "planner=mpc", f"planner.name={long_name}")  # from the cache
    assert (code2, out2) == (code, out)


def _hydra_files(run_dir):
    return {name: (run_dir / ".hydra" / name).read_text().replace(str(run_dir), "RUN_DIR")
            for name in ("config.yaml", "hydra.yaml", "overrides.yaml")}


def test_one_run_composed_once_runs_as_hydra_main_runs_it(cli, tmp_path):
    """The run dir of a run composed once by the CLI (compose_run, then Hydra's run_job) holds
    what hydra.main's own run leaves: the same .hydra files, run.log and metrics."""
    from sphere_track.cli import main
    from sphere_track.compose import HydraArgs

    base = ["planner=mpc", "terrain=flat", "trajectory.t_end=0.4", "log_mcap=false", "progress=false"]
    fast, slow = tmp_path / "once", tmp_path / "hydra_main"
    code, out, err = cli("run", *base, f"hydra.run.dir={fast}")
    assert code == 0, err
    # rich folds the line at the terminal's width (80 here): a long tmp path (xdist's popen-gwN
    # dirs) lands on lines of its own, so compare with the whitespace taken out
    assert "d_m" in out and f"rundir:{fast}" in "".join(out.split())
    main._launch([*base, f"hydra.run.dir={slow}"], HydraArgs(), False, None, False, composed=None)  # hydra.main
    assert _hydra_files(fast) == _hydra_files(slow)
    drop = ("wall_time_s", "planner_ms_p50", "planner_ms_p95", "planner_ms_max", "overruns")
    m_fast, m_slow = (json.loads((d / "metrics.json").read_text()) for d in (fast, slow))
    assert {k: v for k, v in m_fast.items() if k not in drop} == {k: v for k, v in m_slow.items() if k not in drop}
    assert "metrics:" in (fast / "run.log").read_text()


def test_a_job_that_raises_exits_1_with_failed_json(cli, tmp_path, monkeypatch):
    from sphere_track import experiment

    def broken(cfg):
        raise RuntimeError("the solver exploded")

    monkeypatch.setattr(experiment, "build", broken)
    run_dir = tmp_path / "r"
    code, _, err = cli("run", "planner=mpc", "terrain=flat", "trajectory.t_end=0.4", f"hydra.run.dir={run_dir}")
    assert code == 1
    assert "the solver exploded" in err
    failed = json.loads((run_dir / "failed.json").read_text())
    assert failed["type"] == "RuntimeError" and failed["error"] == "the solver exploded"


def test_the_recorded_versions_are_the_installed_distributions():
    """run.mcap's version.* metadata comes from the modules' own __version__ (and SciPy's
    version file), not a metadata lookup per run: it must say what the metadata says."""
    from importlib import metadata

    import casadi  # noqa: F401 - a run has imported every module it reads the version of
    import hydra  # noqa: F401
    import mcap  # noqa: F401

    from sphere_track.cli import task

    got = task._versions()
    assert got.pop("python") == platform.python_version()
    assert got == {dist: metadata.version(dist) for dist in task._VERSION_MODULES}
    assert task._scipy_version() == metadata.version("scipy")


def test_the_progress_bar_reports_sim_time_when_shown_and_is_absent_otherwise(monkeypatch):
    from rich.progress import Progress

    from sphere_track.cli import task

    with task._progress_bar(False, "vanmpc flat sine dv02", 2.0) as progress:
        assert progress is None  # the loop then calls nothing per step
    shown = []
    update = Progress.update
    monkeypatch.setattr(Progress, "update", lambda self, tid, **kw: (shown.append(kw["completed"]),
                                                                     update(self, tid, **kw)))
    with task._progress_bar(True, "vanmpc flat sine dv02", 2.0) as progress:
        for t in (0.5, 1.0, 5.0):
            progress(t)
    assert shown == [0.5, 1.0, 2.0]  # simulated seconds, past t_end shown as t_end


def test_the_progress_bar_is_drawn_only_on_a_terminal_and_when_asked(monkeypatch):
    import io

    from sphere_track.cli import task

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.delenv("SPHERE_TRACK_NO_PROGRESS", raising=False)
    monkeypatch.setattr(task.sys, "stdout", Terminal())
    assert task.shows_progress({"progress": True})
    assert not task.shows_progress({"progress": False})
    monkeypatch.setenv("SPHERE_TRACK_NO_PROGRESS", "1")
    assert not task.shows_progress({"progress": True})
    monkeypatch.delenv("SPHERE_TRACK_NO_PROGRESS")
    monkeypatch.setattr(task.sys, "stdout", io.StringIO())  # piped or captured
    assert not task.shows_progress({"progress": True})


def test_a_piped_run_prints_no_empty_line_where_the_bar_was(tmp_path):
    """A real process with stdout on a pipe: its first line is the run's title, not the empty
    line a transient bar leaves on a non-terminal."""
    from conftest import ENV, sphere_track

    env = {k: v for k, v in ENV.items() if k != "SPHERE_TRACK_NO_PROGRESS"}
    out = sphere_track("run", "planner=mpc", "terrain=flat", "trajectory.t_end=0.2", "log_mcap=false",
                       "progress=true", f"hydra.run.dir={tmp_path / 'run'}", timeout=120, env=env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].startswith("mpc · flat"), out.stdout[:200]


@pytest.mark.parametrize("preset, expected", [(None, "1"), ("3", "3")])
def test_the_cli_runs_one_blas_thread_unless_told_otherwise(preset, expected):
    """OpenBLAS's spinning threads cost every run ~0.15 s of CPU on the other core (cli/main.py);
    a user's own OPENBLAS_NUM_THREADS wins. Set before numpy is imported, so in a fresh process."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = "import os; import sphere_track.cli.main; print(os.environ['OPENBLAS_NUM_THREADS'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == expected


def test_checking_a_terrain_map_imports_neither_casadi_nor_numpy():
    """The schema's map check (regions name known surfaces and cover the plane) reads
    sphere_track.terrain.regions only: the terrain package's names are imported on first use, so
    `sphere-track config terrain=varied` does not import CasADi and NumPy (~0.2 s) to check it."""
    code = ("import sys, yaml\n"
            "from sphere_track.schema.terrain import MultiSurface\n"
            "cfg = yaml.safe_load(open(sys.argv[1]))\n"
            "MultiSurface.model_validate(cfg)\n"
            "print('HEAVY', sorted(m for m in ('casadi', 'numpy', 'sphere_track.terrain.base') if m in sys.modules))\n"
            "bad = dict(cfg, regions=[{'surface': 'rubber', 'normal': [1.0, 0.0], 'offset': 0.0}])\n"
            "try:\n    MultiSurface.model_validate(bad)\nexcept Exception as e:\n    print('REJECTED', 'cover the plane' in str(e))\n")
    from sphere_track.compose import conf_root

    res = subprocess.run([sys.executable, "-c", code, str(conf_root() / "terrain" / "varied.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "REJECTED True" in res.stdout  # a half-plane alone leaves X < 0 uncovered: the LP (NumPy, SciPy) says so
    assert "HEAVY []" in res.stdout, res.stdout  # the map with its catch-all entry, checked
