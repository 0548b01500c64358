"""The command line as a user types it: in-process through Typer's runner, and end to end in a
real process where the process is the point (exit codes of the installed script, signals)."""

from __future__ import annotations

import json
import signal

import pytest
from conftest import interrupt_once_started, sphere_track

def test_help_lists_commands_and_groups():
    top = sphere_track("--help")
    assert top.returncode == 0
    assert "run" in top.stdout and "config" in top.stdout
    run_help = sphere_track("run", "--help")
    assert run_help.returncode == 0
    for group in ("planner", "trajectory", "uncertainty", "robot", "controller"):
        assert f"  {group}" in run_help.stdout
    assert "mpc" in run_help.stdout and "gerono" in run_help.stdout


def test_config_prints_composed_yaml():
    res = sphere_track("config", "planner=mpc", "trajectory=gerono")
    assert res.returncode == 0, res.stderr
    assert "horizon:" in res.stdout and "name: gerono" in res.stdout


def test_short_run_writes_valid_metrics(tmp_path):
    run_dir = tmp_path / "r1"
    res = sphere_track("run", "planner=mpc", "terrain=flat", "uncertainty=none", "trajectory.t_end=3",
                       f"hydra.run.dir={run_dir}")
    assert res.returncode == 0, res.stderr
    m = json.loads((run_dir / "metrics.json").read_text())
    expected = {"planner", "terrain", "trajectory", "uncertainty", "seed", "t_r", "d_m", "d_mr",
                "d_fp", "e_rmsv", "e_rmsq", "t_re", "e_rmser", "planner_ms_p50", "planner_ms_p95",
                "planner_ms_max", "solver_failures", "sim_time_s", "wall_time_s", "complete"}
    assert expected <= set(m)
    assert m["complete"] is True and m["planner"] == "mpc" and m["terrain"] == "flat" and m["uncertainty"] == "none"
    assert m["sim_time_s"] == pytest.approx(3.0, abs=0.05)
    assert m["e_rmsv"] is None  # plain MPC has no estimate
    assert (run_dir / ".hydra" / "config.yaml").is_file()
    assert (run_dir / "run.mcap").stat().st_size > 0
    assert "d_m" in res.stdout  # the indicator table


def test_bad_sweep_value_is_caught_before_any_job(cli, tmp_path):
    code, _, err = cli("run", "-m", "planner=mpc,foo", f"hydra.sweep.dir={tmp_path / 's'}")
    assert code == 2 and "unknown planner 'foo'" in err
    assert not (tmp_path / "s").exists()


def test_bad_input_from_the_installed_script_exits_2():
    res = sphere_track("run", "planner.horizon=abc", timeout=60)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == ["error: planner.horizon: input should be a valid integer (got 'abc')"]
    res = sphere_track("report", "--nope", timeout=60)  # one of Typer's own usage errors (cli/usage_errors.py)
    assert (res.returncode, res.stdout) == (2, ""), res.stderr
    assert res.stderr.strip().splitlines() == ["error: No such option: --nope (see `sphere-track report --help`)"]


@pytest.mark.parametrize("args, says", [
    (["run", "--jobs", "0", "planner=mpc"], "Invalid value for '--jobs' / '-j': Input should be greater than or equal to 1"),
    (["report", "--nope"], "No such option: --nope"),
    (["report", "--styel", "paper", "runs"], "No such option: --styel (Possible options: --help, --style)"),
    (["report"], "Missing argument 'directory'."),
    (["nope"], "No such command 'nope'."),
    (["calibrate", "--budget", "0"], "Invalid value for '--budget' / '-b': Input should be greater than or equal to 1"),
    (["robot-emulator", "--port", "abc"], "Invalid value for '--port': Input should be a valid integer"),
])
def test_typers_usage_errors_are_one_line_and_exit_2(cli, args, says):
    code, out, err = cli(*args)
    assert code == 2 and out == "", (out, err)
    [line] = err.strip().splitlines()
    assert line.startswith(f"error: {says}") and line.endswith(f" (see `sphere-track {args[0] if args[0] != 'nope' else ''}".rstrip() + " --help`)"), line


def test_no_command_prints_the_help_and_exits_2(cli):
    code, out, err = cli()
    assert code == 2 and "Usage" in out and "run" in out and err == ""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_cleanly_with_incomplete_metrics(tmp_path, sig):
    run_dir = tmp_path / "int"
    # Gerono's 100 s take a few seconds of wall time: long enough to be stopped part way.
    code, stderr = interrupt_once_started(["run", "planner=mpc", "trajectory=gerono", f"hydra.run.dir={run_dir}"],
                                          (run_dir / "run.mcap").exists, sig, exit_timeout=60)
    assert code == 130, stderr
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["complete"] is False
    assert 0 < m["sim_time_s"] < 100.0
    assert "Traceback" not in stderr
    from sphere_track.log import read_run

    log = read_run(run_dir / "run.mcap")  # closed and readable after the stop
    assert log.complete_file and len(log.topics["/robot/pose"]) > 0


def test_a_run_dir_that_cannot_be_created_is_a_user_error(cli):
    code, _, err = cli("run", "trajectory.t_end=1", "hydra.run.dir=/proc/no/such/run")
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "hydra.run.dir" in err


# --- Hydra's and Typer's own flags --------------------------------------------------------------


def test_version(cli):
    from importlib import metadata

    code, out, _ = cli("--version")
    assert code == 0 and out.strip() == f"sphere-track {metadata.version('sphere-track')}"


def test_cfg_job_prints_the_config_and_runs_nothing(cli, tmp_path):
    code, out, err = cli("run", "--cfg", "job", "planner=mpc", f"hydra.run.dir={tmp_path / 'r'}")
    assert code == 0, err
    assert "kind: mpc" in out and "horizon: 15" in out and "hydra:" not in out
    assert not (tmp_path / "r").exists()
    code, out, _ = cli("run", "--cfg", "hydra", "planner=mpc")
    assert code == 0 and "hydra:" in out and "sweeper:" in out


def test_cfg_hydra_resolve_prints_the_resolved_run_dir(cli):
    """hydra.run.dir interpolates the job's keys, which Hydra's `--cfg hydra` leaves out: resolving
    it was an InterpolationKeyError traceback, exit 1."""
    code, out, err = cli("run", "--cfg", "hydra", "--resolve", "planner=mpc", "terrain=flat")
    assert code == 0, err
    assert "_mpc_flat_sine_none" in out and "${" not in out and "Traceback" not in err
    code, out, err = cli("run", "--cfg", "hydra", "--resolve", "-p", "hydra.run", "planner=mpc")
    assert code == 0 and "# @package hydra.run" in out and "_mpc_grass_sine_none" in out, err


def test_a_print_flag_with_a_sweep_is_one_line_exit_2(cli):
    """--cfg/--info print one job's config; with -m or --jobs Hydra itself would raise a
    ValueError (a traceback, exit 1): one line, exit 2."""
    for args in (["-m", "--cfg", "job"], ["--jobs", "2", "--info"], ["-m", "--cfg", "hydra", "planner=mpc,vanmpc"]):
        code, out, err = cli("run", *args)
        assert code == 2 and out == "", (args, out)
        assert err.strip().count("\n") == 0 and "prints one job's config" in err and "Traceback" not in err, (args, err)


def test_info_and_hydra_help(cli):
    code, out, err = cli("run", "--info", "searchpath")
    assert code == 0, err
    assert "pkg://sphere_track.conf" in out
    code, out, _ = cli("run", "--hydra-help")
    assert code == 0 and "--config-dir" in out


USER_PLANNER = """\
defaults:
  - shared/mpc@_here_
  - _self_
name: mympc
kind: mpc
horizon: 8
"""


@pytest.fixture
def user_conf(tmp_path):
    d = tmp_path / "myconf"
    (d / "planner").mkdir(parents=True)
    (d / "planner" / "mympc.yaml").write_text(USER_PLANNER)
    return d


def test_a_user_config_dir_adds_a_planner(cli, user_conf, tmp_path):
    run_dir = tmp_path / "r"
    code, out, err = cli("run", "-cd", str(user_conf), "planner=mympc", "terrain=flat", "trajectory.t_end=1",
                         f"hydra.run.dir={run_dir}")
    assert code == 0, err
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["planner"] == "mympc" and m["complete"] is True
    assert "horizon: 8" in (run_dir / ".hydra" / "config.yaml").read_text()


def test_hydra_searchpath_adds_a_planner_too(cli, user_conf):
    code, out, err = cli("config", f"hydra.searchpath=[file://{user_conf}]", "planner=mympc")
    assert code == 0, err
    assert "name: mympc" in out and "horizon: 8" in out
    code, _, err = cli("config", "planner=mympc")  # without the dir it is unknown
    assert code == 2 and "unknown planner 'mympc'" in err


USER_PRIMARY = """\
defaults:
  - config
  - _self_
seed: 3
trajectory:
  t_end: 0.4
"""


def test_a_primary_config_of_a_user_config_dir_runs_with_cn(cli, user_conf, tmp_path):
    """``-cd DIR -cn myexp``: a lab's own primary config (the packaged one, then its changes), found
    in DIR as hydra.main finds it.  `config` prints it, `run` runs it, an edit of it is seen (such
    composes are not cached: the file could set a search path of its own), and a name neither
    DIR nor the package has is a one-line error."""
    primary = user_conf / "myexp.yaml"
    primary.write_text(USER_PRIMARY)
    code, out, err = cli("config", "-cd", str(user_conf), "-cn", "myexp", "planner=mympc")
    assert code == 0, err
    assert "\nseed: 3\n" in out and "t_end: 0.4" in out and "name: mympc" in out
    run_dir = tmp_path / "r"
    code, _, err = cli("run", "-cd", str(user_conf), "-cn", "myexp", "terrain=flat", f"hydra.run.dir={run_dir}")
    assert code == 0, err
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["seed"] == 3 and m["complete"] is True and m["sim_time_s"] == pytest.approx(0.4, abs=0.05)
    primary.write_text(USER_PRIMARY.replace("seed: 3", "seed: 4"))
    code, out, err = cli("config", "-cd", str(user_conf), "-cn", "myexp", "planner=mympc")
    assert code == 0 and "\nseed: 4\n" in out, err
    code, _, err = cli("config", "-cd", str(user_conf), "-cn", "nope")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Cannot find primary config 'nope'" in err


def test_a_user_config_is_checked_like_the_shipped_ones(cli, user_conf):
    (user_conf / "planner" / "mympc.yaml").write_text(USER_PLANNER.replace("horizon: 8", "horizon: 0"))
    code, _, err = cli("run", "-cd", str(user_conf), "planner=mympc")
    assert code == 2 and err.strip() == "error: planner.horizon: input should be greater than 0 (got 0)"


def test_a_sweep_experiment_without_m_runs_as_its_sweep(cli, user_conf, tmp_path):
    (user_conf / "experiment").mkdir()
    (user_conf / "experiment" / "two.yaml").write_text(
        "# @package _global_\nprogress: false\ntrajectory:\n  t_end: 0.5\n"
        "hydra:\n  sweeper:\n    params:\n      planner: mpc,vanmpc\n")
    sweep = tmp_path / "s"
    code, _, err = cli("run", "-cd", str(user_conf), "experiment=two", "terrain=flat", f"hydra.sweep.dir={sweep}")
    assert code == 0, err
    assert "running it as a sweep" in err
    assert sorted(p.name for p in sweep.iterdir() if (p / "metrics.json").is_file()) == [
        "0_mpc_flat_sine_none_s0", "1_vanmpc_flat_sine_none_s0"]


def test_cache_command_lists_and_clears(cli, tmp_path, monkeypatch):
    root = tmp_path / "cache"
    (root / "compiled").mkdir(parents=True)
    (root / "compiled" / "tracking_nlp-0123456789abcdef0123.so").write_bytes(b"\0" * 2048)
    (root / "compiled" / "sphere_rhs-0123456789abcdef0123.failed").write_text("rhs.c:1: error: boom\n")
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(root))
    code, out, _ = cli("cache")
    assert code == 0 and str(root) in out.replace("\n", "")
    assert "tracking_nlp: 1 compiled library" in out and "failed: sphere_rhs-" in out and "boom" in out
    assert root.is_dir()  # listing deletes nothing
    code, out, _ = cli("cache", "--clear")
    assert code == 0 and not root.exists()


def test_paper_refuses_to_add_one_of_its_own_planners(cli, tmp_path):
    # `paper --add-planner mpc` ran MPC twice per condition at the same seeds: Table II's cell
    # read "MPC | 2 runs", as a mean over two seeds would
    out = tmp_path / "p"
    code, _, err = cli("paper", "--add-planner", "mpc", "--only", "table2", "--out", str(out))
    assert code == 2, err
    assert err.strip().splitlines() == ["error: --add-planner mpc: already in table2's planners (mpc, anmpc_small, "
                                        "anmpc_large, vanmpc) or given twice; add planners of your own"]
    assert not out.exists()


@pytest.mark.parametrize("override, message", [
    ("trajectory.t_end=1,-1", "trajectory.t_end: input should be greater than 0 (got -1)"),
    ("planner.R=[10,-1]", "planner.R[1]: input should be greater than 0 (got -1)"),
])
def test_paper_checks_every_value_of_its_extra_overrides_before_any_run(cli, tmp_path, override, message):
    # docs/sweeps.md: the parent checks one job per override value, as `run -m` does; an extra
    # override with a comma (a swept value, a list) was left out of the check, so its jobs ran
    # and failed (exit 1, after the runs)
    out = tmp_path / "p"
    code, _, err = cli("paper", "--only", "varied", "--out", str(out), override)
    assert code == 2, err
    assert err.strip().splitlines() == [f"error: {message}"]
    assert not out.exists()


def test_a_user_config_file_the_packaged_one_shadows_is_named(cli, tmp_path):
    # Hydra's search path reads the packaged conf/ before -cd DIR (as hydra.main does): a user's
    # planner/mpc.yaml is never the planner=mpc that runs, which went unsaid
    conf = tmp_path / "my_conf"
    (conf / "planner").mkdir(parents=True)
    (conf / "planner" / "mpc.yaml").write_text("name: mpc\nhorizon: 5\n")
    (conf / "planner" / "mine_unique.yaml").write_text("name: mine_unique\n")
    for args in (["-cd", str(conf)], [f"hydra.searchpath=[file://{conf}]"]):
        code, out, err = cli("config", *args, "planner=mpc")
        assert code == 0, err
        assert err.strip().splitlines() == [f"warning: {conf / 'planner' / 'mpc.yaml'} is not read: the packaged "
                                            "planner/mpc.yaml comes first in the search path (give yours a name of its own)"]
        assert "horizon: 15" in out  # the packaged one ran
    (conf / "planner" / "mpc.yaml").unlink()
    code, _, err = cli("config", "-cd", str(conf), "planner=mpc")
    assert code == 0 and err == ""


def test_cfg_of_a_sweep_experiment_says_the_sweep_applies_values_it_does_not_show(cli):
    # `run --cfg job experiment=varied planner=mpc` printed terrain grass, while the run itself
    # runs varied (the experiment's sweep sets it): said in a note; the command line's own
    # planner=mpc wins over the sweep's list, so it is not named
    code, out, err = cli("run", "--cfg", "job", "experiment=varied", "planner=mpc")
    assert code == 0, err
    assert err.strip().splitlines() == ["note: this experiment sweeps terrain=varied; Hydra's --cfg/--info show its "
                                        "config before those values, which its runs apply"]
    assert "name: mpc" in out
    code, _, err = cli("run", "--cfg", "job", "planner=mpc")
    assert code == 0 and err == ""


def test_a_second_signal_while_the_log_closes_keeps_the_log_and_the_metrics(cli, tmp_path, monkeypatch):
    # two Ctrl-C while run.mcap is being finished (a live viewer's stop can take up to 2 s): the
    # second raised inside the close, leaving the file unfinished and no metrics.json
    import signal as sig

    from sphere_track.cli import task
    from sphere_track.log import RunLogWriter, read_run

    real = RunLogWriter.close

    def close_with_two_signals(self):
        task.request_stop(sig.SIGINT, None)
        task.request_stop(sig.SIGINT, None)
        real(self)

    monkeypatch.setattr(RunLogWriter, "close", close_with_two_signals)
    monkeypatch.setattr(task, "STOP", task.threading.Event())
    run_dir = tmp_path / "r"
    code, _, err = cli("run", "planner=mpc", "terrain=flat", "trajectory.t_end=0.3", f"hydra.run.dir={run_dir}")
    assert code == 0, err
    assert json.loads((run_dir / "metrics.json").read_text())["complete"] is True
    assert read_run(run_dir / "run.mcap").complete_file


def test_the_indicator_table_names_the_runs_own_rise_threshold(cli, tmp_path):
    # t_r's meaning said "below 0.2 m" whatever metrics.rise_threshold_m the run used
    code, out, err = cli("run", "planner=mpc", "terrain=flat", "trajectory.t_end=0.3", "log_mcap=false",
                         "metrics.rise_threshold_m=0.5", f"hydra.run.dir={tmp_path / 'r'}")
    assert code == 0, err
    assert "first fall of the distance below 0.5 m" in out and "0.2 m" not in out


def test_an_in_process_run_gives_the_callers_signal_handlers_back(cli, tmp_path):
    # run set SIGINT and SIGTERM to its stop request for good: a caller's Ctrl-C (a notebook, the
    # pool that `paper` starts next in the same process) no longer raised KeyboardInterrupt
    import signal as sig

    before = sig.getsignal(sig.SIGINT), sig.getsignal(sig.SIGTERM)
    code, _, err = cli("run", "planner=mpc", "terrain=flat", "trajectory.t_end=0.2", "log_mcap=false",
                       f"hydra.run.dir={tmp_path / 'r'}")
    assert code == 0, err
    assert (sig.getsignal(sig.SIGINT), sig.getsignal(sig.SIGTERM)) == before


def test_paper_whose_logs_are_all_unreadable_says_why_and_exits_1(cli, tmp_path, monkeypatch):
    # the report step's NoRuns escaped `paper` as a traceback
    from sphere_track.cli import report_cmd
    from sphere_track.report.document import NoRuns

    def unreadable(root, *a, **k):
        raise NoRuns(f"no readable runs (run.mcap) under {root}", [(root / "x" / "run.mcap", "truncated")])

    monkeypatch.setattr(report_cmd, "build", unreadable)
    out = tmp_path / "p"
    code, _, err = cli("paper", "--only", "varied", "--launcher", "joblib", "--jobs", "1", "--out", str(out),
                       "trajectory.t_end=0.2", "planner=mpc")
    assert code == 1, err
    assert f"skipped {out / 'x' / 'run.mcap'}: truncated" in err and "no report built" in err
    assert "Traceback" not in err and (out / "paper.json").is_file()


@pytest.mark.parametrize("command", [["calibrate", "--stages", "robot", "--budget", "1", "--seeds", "1", "--jobs", "1"],
                                     ["ablation", "--seeds", "1"]], ids=["calibrate", "ablation"])
def test_a_list_value_is_not_a_sweep_for_calibrate_and_ablation(cli, tmp_path, command):
    # any override holding a comma was refused as a sweep: planner.x_min=[...] is one value
    out = ["--out", str(tmp_path / "o")]
    code, _, err = cli(*command, *out, "trajectory.t_end=1,2")
    assert code == 2 and "single-valued overrides (no sweeps)" in err
    code, _, err = cli(*command, *out, "planner.x_min=[0,0]")  # past the sweep check, to the schema's
    assert code == 2 and err.strip().startswith("error: planner.x_min: list should have at least 3 items"), err


def test_a_bad_compile_policy_is_bad_input_before_anything_runs(cli, tmp_path, monkeypatch):
    # SPHERE_TRACK_COMPILE=bogus warned at each load and ran interpreted with exit 0, or, with
    # every library cached, said nothing
    monkeypatch.setenv("SPHERE_TRACK_COMPILE", "bogus")
    code, _, err = cli("run", "trajectory.t_end=0.2", f"hydra.run.dir={tmp_path / 'r'}")
    assert code == 2 and err.strip() == "error: $SPHERE_TRACK_COMPILE must be one of background, wait, off (got 'bogus')"
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("args", [["run", "--info"], ["run", "--cfg", "job"], ["config"]])
def test_output_to_a_closed_pipe_ends_quietly_with_exit_1(args):
    """`sphere-track run --info | head`: Hydra prints through logging, whose handlers printed a
    traceback on stderr for each line written after the reader left (~4,000 lines), and exited 0
    (cli/closed_pipe.py). The pipe's reader is gone before the command writes anything."""
    import os
    import subprocess

    from conftest import ENV, EXE

    read, write = os.pipe()
    os.close(read)
    try:
        proc = subprocess.run([EXE, *args], stdout=write, stderr=subprocess.PIPE, text=True, env=ENV, timeout=60)
    finally:
        os.close(write)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert proc.stderr == "", proc.stderr[-2000:]


@pytest.mark.parametrize("args", [["run", "--info"], ["config"], ["config", "--help"]])
def test_output_to_a_full_disk_is_one_line_and_exit_1(args):
    """`sphere-track config > cfg.yaml` on a full disk (here /dev/full): the write's OSError was a
    traceback (exit 1), and Hydra's logging printed "--- Logging error ---" per line and exit 0:
    ~5,000 lines, and a YAML file that is not there (cli/closed_pipe.py)."""
    import subprocess

    from conftest import ENV, EXE

    with open("/dev/full", "w") as full:
        proc = subprocess.run([EXE, *args], stdout=full, stderr=subprocess.PIPE, text=True, env=ENV, timeout=60)
    assert (proc.returncode, proc.stderr) == (1, "error: could not write to stdout: No space left on device\n"), \
        proc.stderr[-2000:]


def test_ctrl_c_while_the_cli_imports_is_exit_130_without_a_traceback(tmp_path):
    """A Ctrl-C in the ~0.15 s the console script spends importing the CLI (before any command
    handles it) printed a KeyboardInterrupt traceback (cli/entry.py). Here the signal arrives for
    real, from a stand-in for Typer that the CLI's import reaches first."""
    import os
    import subprocess

    from conftest import ENV, EXE

    (tmp_path / "typer.py").write_text("import os, signal\nos.kill(os.getpid(), signal.SIGINT)\n")
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(tmp_path), ENV.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    proc = subprocess.run([EXE, "config"], capture_output=True, text=True, env=env, timeout=60)
    assert proc.returncode == 130, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and proc.stdout == ""


def test_output_to_a_closed_stdout_is_one_line_and_exit_1():
    """`sphere-track config >&-` (started without a stdout: sys.stdout is None) printed nothing
    and exited 0, where `cat >&-` exits 1 (cli/closed_pipe.py)."""
    import shlex
    import subprocess

    from conftest import ENV, EXE

    proc = subprocess.run(["/bin/sh", "-c", f"{shlex.quote(EXE)} config >&-"], capture_output=True, text=True,
                          env=ENV, timeout=60)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert proc.stderr == "error: could not write to stdout: stdout is closed\n"
