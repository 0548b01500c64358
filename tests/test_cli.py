"""The command line end to end, as a user types it: real processes, real run dirs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}


def sphere_track(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout, env=ENV)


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


BAD_INPUTS = [
    (["planner=foo"], "unknown planner 'foo'"),
    (["planner.no_such_key=1"], "no_such_key"),
    (["planner.horizon=abc"], "horizon"),
    (["planner.horizon=-3"], "horizon"),
    (["trajectory.t_end=0"], "t_end"),
    (["trajectory.t_end=-5"], "t_end"),
    (["seed=abc"], "seed"),
]


@pytest.mark.parametrize("args,needle", BAD_INPUTS, ids=[a[0] for a, _ in BAD_INPUTS])
def test_bad_input_exits_2_with_one_line(tmp_path, args, needle):
    run_dir = tmp_path / "bad"
    res = sphere_track("run", *args, f"hydra.run.dir={run_dir}", timeout=60)
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert needle in lines[0]
    assert "Traceback" not in res.stderr
    assert not run_dir.exists()


def test_nan_gain_is_rejected(tmp_path, nan_gain_override):
    run_dir = tmp_path / "bad"
    res = sphere_track("run", nan_gain_override, f"hydra.run.dir={run_dir}", timeout=60)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert nan_gain_override.split("=")[0].split(".")[-1] in res.stderr
    assert not run_dir.exists()


def test_bad_sweep_value_is_caught_before_any_job(tmp_path):
    res = sphere_track("run", "-m", "planner=mpc,foo", f"hydra.sweep.dir={tmp_path / 's'}", timeout=60)
    assert res.returncode == 2
    assert "unknown planner 'foo'" in res.stderr
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_cleanly_with_incomplete_metrics(tmp_path, sig):
    run_dir = tmp_path / "int"
    # Gerono's 100 s take a few seconds of wall time: long enough to be stopped part way.
    proc = subprocess.Popen([EXE, "run", "planner=mpc", "trajectory=gerono", f"hydra.run.dir={run_dir}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / "run.mcap").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert (run_dir / "run.mcap").exists(), "the run never started"
        time.sleep(0.5)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["complete"] is False
    assert 0 < m["sim_time_s"] < 100.0
    assert "Traceback" not in stderr
    from sphere_track.log import read_run

    log = read_run(run_dir / "run.mcap")  # closed and readable after the stop
    assert log.complete_file and len(log.topics["/robot/pose"]) > 0


def test_a_run_dir_that_cannot_be_created_is_a_user_error():
    res = sphere_track("run", "trajectory.t_end=1", "hydra.run.dir=/proc/no/such/run", timeout=60)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert "hydra.run.dir" in res.stderr
