"""Sweeps at scale: joblib and submitit_local multiruns, failure isolation, --resume, and the seed
statistics of the report (t-intervals, paired VAN-MPC comparison).  Runs are 3 s long, but for
the joblib grid: the tutorial's sweep, 10 s runs (conftest's tutorial_sweep)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import run_report

from sphere_track.cli.sweep import Counts, JobFiles, classify, covering, time_left_s
from sphere_track.report.seed_stats import Sample, group_stats, paired, t_interval

EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}
SHORT = "trajectory.t_end=3"


def sphere_track(*args: str, env: dict | None = None, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout, env=env or ENV)


def _sweep_json(d: Path) -> dict:
    return json.loads((d / "sweep.json").read_text())


def _complete(run_dir: Path) -> bool:
    p = run_dir / "metrics.json"
    return p.is_file() and json.loads(p.read_text()).get("complete") is True


# --- pure parts ---------------------------------------------------------------------------


def test_t_interval_matches_scipy():
    from scipy import stats  # here, not at collection: ~1 s of imports in every xdist worker

    xs = [0.31, 0.29, 0.35, 0.30]
    iv = t_interval(xs)
    lo, hi = stats.t.interval(0.95, len(xs) - 1, loc=sum(xs) / 4, scale=stats.sem(xs))
    assert iv.n == 4 and iv.low == pytest.approx(lo) and iv.high == pytest.approx(hi)
    assert t_interval([0.3]).half is None and t_interval([]).mean is None
    assert t_interval([0.3, None, 0.5]).n == 2  # a quantity that does not exist is left out


def test_t_quantile_is_scipy_stats_t_ppf_bit_for_bit():
    """seed_stats.t_quantile (scipy.special.stdtrit, a report without scipy.stats) gives the very
    floats scipy.stats.t.ppf does, over the levels and seed counts a report uses and beyond."""
    from scipy import stats

    from sphere_track.report.seed_stats import t_quantile

    for df in (1, 2, 3, 4, 5, 7, 9, 19, 29, 99):
        for p in (0.8, 0.9, 0.95, 0.975, 0.99, 0.995):
            assert t_quantile(p, df).hex() == float(stats.t.ppf(p, df)).hex(), (p, df)


def test_paired_comparison_pairs_by_seed():
    from scipy import stats

    c = ("grass", "sine", "none")
    van = {0: 0.30, 1: 0.40, 2: 0.20}
    mpc = {0: 0.35, 1: 0.38, 2: 0.30, 3: 0.10}  # seed 3 has no VAN-MPC partner
    ss = [Sample(c, "vanmpc", s, {"d_m": v, "t_r": None}) for s, v in van.items()]
    ss += [Sample(c, "mpc", s, {"d_m": v, "t_r": 1.0}) for s, v in mpc.items()]
    [p] = paired(ss)
    diffs = [-0.05, 0.02, -0.10]
    assert p.other == "mpc" and p.n_pairs == 3 and p.wins == 2
    assert p.diff.mean == pytest.approx(sum(diffs) / 3)
    assert p.diff.half == pytest.approx(stats.t.ppf(0.975, 2) * stats.sem(diffs))
    g = {x.planner: x for x in group_stats(ss)}
    assert g["mpc"].n_seeds == 4 and g["mpc"].t_r_exists == 4 and g["vanmpc"].t_r_exists == 0
    assert g["vanmpc"].values["t_r"].mean is None


def test_job_states_and_time_left():
    j = JobFiles("0_x", started_at=10.0, complete_at=None, incomplete_at=None, failed_at=None)
    assert classify(j, since=5.0, resume=False) == "running"
    assert classify(j, since=20.0, resume=False) == "stale"
    old = JobFiles("1_x", 1.0, 2.0, None, None)
    assert classify(old, since=5.0, resume=True) == "skipped"
    assert classify(old, since=5.0, resume=False) == "stale"
    assert classify(JobFiles("2_x", 6.0, None, None, 7.0), since=5.0, resume=False) == "failed"
    assert time_left_s(Counts(total=10), 30.0) is None
    # 4 jobs worked in 40 s, 2 skipped for free: the 4 left take as long again
    assert time_left_s(Counts(total=10, done=3, failed=1, skipped=2), 40.0) == pytest.approx(40.0)


def test_covering_holds_every_value_once():
    jobs = [[f"planner={p}", f"seed={s}"] for p in ("mpc", "vanmpc", "foo") for s in range(3)]
    cover = covering(jobs)
    assert {o for j in cover for o in j} == {o for j in jobs for o in j}
    assert len(cover) == 5  # 3 planners + seeds 1 and 2, instead of 9 jobs


def test_launcher_configs_compose():
    from sphere_track.compose import compose

    slurm = compose(["hydra/launcher=slurm"], with_hydra=True)
    local = compose(["hydra/launcher=local"], with_hydra=True)
    assert slurm.hydra.launcher._target_.endswith("SlurmLauncher")
    assert slurm.hydra.launcher.array_parallelism > 0 and slurm.hydra.launcher.cpus_per_task == 1
    assert local.hydra.launcher._target_.endswith("LocalLauncher")


def test_bad_sweep_flags_exit_2(cli, tmp_path):
    # in-process (the console script's own exit codes: tests/test_cli.py)
    code, _, err = cli("run", "--resume", "planner=mpc", f"hydra.run.dir={tmp_path / 'r'}")
    assert code == 2 and "--resume" in err
    code, _, err = cli("run", "--jobs", "2", "hydra/launcher=submitit_local", "planner=mpc,vanmpc",
                       f"hydra.sweep.dir={tmp_path / 's'}")
    assert code == 2 and "joblib" in err
    assert not (tmp_path / "s").exists()


# --- joblib: the tutorial's 3 × 2 sweep and its report -------------------------------------

GRID_NAMES = ["0_mpc_grass_sine_none_s0", "1_mpc_grass_sine_none_s1", "2_vanmpc_grass_sine_none_s0",
              "3_vanmpc_grass_sine_none_s1", "4_my_pursuit_grass_sine_none_s0", "5_my_pursuit_grass_sine_none_s1"]


@pytest.fixture(scope="module")
def grid(tutorial_sweep) -> Path:
    """planner mpc, vanmpc and a user's my_pursuit × seed 0, 1 on grass, two joblib processes:
    the tutorial's sweep (conftest's tutorial_sweep; test_slurm compares the cluster's runs of its
    mpc and vanmpc jobs with these), run from outside the repository."""
    work, info = tutorial_sweep
    res = info["commands"][0]
    assert res["returncode"] == 0, res["stderr"][-3000:]
    assert "sweep: 6 done, 0 skipped, 0 failed of 6" in res["stderr"]
    return work / "sweep"


def test_joblib_grid_gives_six_complete_runs(grid: Path):
    dirs = sorted(p for p in grid.iterdir() if p.is_dir() and (p / ".hydra").is_dir())
    assert [d.name for d in dirs] == GRID_NAMES
    assert all(_complete(d) and (d / "run.mcap").is_file() for d in dirs)
    s = _sweep_json(grid)
    assert s["counts"] == {"total": 6, "done": 6, "skipped": 0, "failed": 0} and s["launcher"] == "joblib"


def test_report_has_confidence_intervals(grid: Path, tutorial_sweep):
    """The seed statistics of the tutorial's report (`sphere-track report sweep --out report`, the
    tutorial's second command) of the grid: each planner's t-intervals over its two seeds, and
    VAN-MPC paired with each other planner by seed."""
    work, info = tutorial_sweep
    assert [c["returncode"] for c in info["commands"]] == [0, 0], info["commands"][-1]["stderr"][-3000:]
    rep = work / "report"
    tables = rep / "tables"
    rows = list(csv.DictReader((tables / "seed_stats.csv").open()))
    assert {(r["planner"], r["seeds"]) for r in rows} == {("mpc", "2"), ("vanmpc", "2"), ("my_pursuit", "2")}
    for r in rows:
        assert r["d_m_n"] == "2" and float(r["d_m_ci_half"]) >= 0.0 and math.isfinite(float(r["d_m_mean"]))
    pairs = list(csv.DictReader((tables / "paired_d_m.csv").open()))
    assert sorted(p["other"] for p in pairs) == ["mpc", "my_pursuit"]
    for pair in pairs:
        assert pair["reference"] == "vanmpc" and pair["n_pairs"] == "2"
        assert float(pair["ci_low"]) <= float(pair["d_m_diff_mean"]) <= float(pair["ci_high"])
    md = (rep / "report.md").read_text()
    assert "## Seed statistics" in md and " ± " in md and "VAN-MPC wins" in md
    assert "Seed statistics" in (rep / "report.html").read_text()


# --- failure isolation, then --resume -----------------------------------------------------


@pytest.fixture(scope="module")
def failed_sweep(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """mpc, vanmpc with a fault injected into the mpc job (tests/plugins/fault/sitecustomize.py)."""
    out = tmp_path_factory.mktemp("fail") / "s"
    plugin = Path(__file__).resolve().parent / "plugins" / "fault"
    env = {**ENV, "SPHERE_TRACK_TEST_FAULT_PLANNER": "mpc",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(plugin), ENV.get("PYTHONPATH")]))}
    res = sphere_track("run", "--jobs", "2", "planner=mpc,vanmpc", SHORT, f"hydra.sweep.dir={out}", env=env)
    return out, res


def test_failing_job_is_recorded_and_others_finish(failed_sweep, tmp_path: Path):
    out, res = failed_sweep
    assert res.returncode == 1
    assert "failed: 0_mpc_grass_sine_none_s0: RuntimeError: injected fault" in res.stderr
    assert _complete(out / "1_vanmpc_grass_sine_none_s0")
    info = json.loads((out / "0_mpc_grass_sine_none_s0" / "failed.json").read_text())
    assert info["type"] == "RuntimeError" and "injected fault" in info["error"]
    s = _sweep_json(out)
    assert s["done"] == ["1_vanmpc_grass_sine_none_s0"] and [f["job"] for f in s["failed"]] == ["0_mpc_grass_sine_none_s0"]
    rep = run_report(str(out), "--out", str(tmp_path / "rep"))
    assert rep.returncode == 0, rep.stderr
    assert "failed job:" in rep.stderr and "0_mpc_grass_sine_none_s0" in rep.stderr
    md = (tmp_path / "rep" / "report.md").read_text()
    assert md.index("Failed jobs (1)") < md.index("## Tables")


def test_resume_skips_complete_jobs_and_reruns_the_failed(failed_sweep):
    """--resume of the joblib sweep above, on Hydra's basic launcher (``-m``, no --jobs): what is
    skipped and what is rerun is decided by our sweep callback whatever the launcher, and two
    joblib workers for the one job left would only add their imports (~3 s of CPU)."""
    out, _ = failed_sweep
    done = out / "1_vanmpc_grass_sine_none_s0"
    files = [done / n for n in ("metrics.json", "run.mcap", "run.log")]
    before = {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}
    res = sphere_track("run", "-m", "--resume", "planner=mpc,vanmpc", SHORT, f"hydra.sweep.dir={out}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files} == before
    assert _complete(out / "0_mpc_grass_sine_none_s0")
    assert not (out / "0_mpc_grass_sine_none_s0" / "failed.json").exists()
    s = _sweep_json(out)
    assert s["skipped"] == ["1_vanmpc_grass_sine_none_s0"] and s["done"] == ["0_mpc_grass_sine_none_s0"]
    assert s["failed"] == []


# --- submitit_local -------------------------------------------------------------------------


def test_submitit_local_runs_a_two_job_sweep(tmp_path: Path):
    out = tmp_path / "s"
    res = sphere_track("run", "-m", "hydra/launcher=submitit_local", "planner=mpc,vanmpc", SHORT,
                       f"hydra.sweep.dir={out}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert _complete(out / "0_mpc_grass_sine_none_s0") and _complete(out / "1_vanmpc_grass_sine_none_s0")
    assert (out / ".submitit").is_dir()  # the jobs went through submitit, one process each
    assert _sweep_json(out)["counts"]["done"] == 2


def test_resume_runs_again_a_finished_run_of_another_config(cli, tmp_path: Path):
    """--resume keeps a finished run only when it is this job's run: metrics.json records the
    digest of the config it ran (sphere_track.config_digest).  Resumed with the same overrides the
    run is kept, byte for byte; resumed with another trajectory.t_end it is made again, and its
    log says why.  Before, it was kept, and the dir's .hydra/config.yaml (rewritten by Hydra for
    the job) named a t_end its metrics were not made with."""
    from sphere_track.config_digest import DIGEST_KEY

    sweep = tmp_path / "s"
    grid = ["planner=mpc", "terrain=flat", "uncertainty=none", f"hydra.sweep.dir={sweep}"]
    code, _, err = cli("run", "-m", *grid, "trajectory.t_end=0.5")
    assert code == 0, err
    metrics = sweep / "0_mpc_flat_sine_none_s0" / "metrics.json"
    first = metrics.read_bytes()
    assert len(json.loads(first)[DIGEST_KEY]) == 64

    code, _, err = cli("run", "-m", "--resume", *grid, "trajectory.t_end=0.5")
    assert code == 0, err
    # kept: the same bytes, and nothing logged (its run.log stays the finished run's; sweep.json's
    # done/skipped comes from file times, too close together here to tell)
    assert metrics.read_bytes() == first
    assert "another config" not in (metrics.parent / "run.log").read_text()

    code, _, err = cli("run", "-m", "--resume", *grid, "trajectory.t_end=1")
    assert code == 0, err
    again = json.loads(metrics.read_text())
    assert again["complete"] is True and again["sim_time_s"] == pytest.approx(1.0, abs=0.05)
    assert again[DIGEST_KEY] != json.loads(first)[DIGEST_KEY]
    assert _sweep_json(sweep)["done"] == ["0_mpc_flat_sine_none_s0"]
    assert "made with another config; running it again" in (metrics.parent / "run.log").read_text()


def test_the_config_digest_leaves_out_only_what_shows_a_run():
    from sphere_track.config_digest import config_digest

    base = {"seed": 0, "progress": True, "live": False, "live_port": 8765, "trajectory": {"t_end": 1.0}}
    same = {**base, "progress": False, "live": True, "live_port": 0}
    assert config_digest(same) == config_digest(base)
    for key, value in (("seed", 1), ("trajectory", {"t_end": 2.0}), ("realtime", True)):
        assert config_digest({**base, key: value}) != config_digest(base), key


def test_a_failed_attempt_leaves_no_earlier_metrics_for_a_resume_to_keep(cli, tmp_path: Path):
    """A job run again into the dir of a finished run, and failing (an exception writes no
    metrics.json), left the earlier run's complete metrics.json beside its own run.mcap; a later
    --resume of the earlier config kept that pair: metrics of one run, the log of another.  A run
    dir holds one attempt's outputs now: the attempt removes the earlier metrics.json first."""
    from sphere_track.log import read_run

    sweep = tmp_path / "s"
    grid = ["planner=mpc", "terrain=grass", "uncertainty=none", f"hydra.sweep.dir={sweep}", "trajectory.t_end=0.5"]
    run_dir = sweep / "0_mpc_grass_sine_none_s0"
    assert cli("run", "-m", *grid)[0] == 0
    # the same job, another config that fails at t = 0 (a finite, absurd disturbance: test_slurm's)
    code, _, _ = cli("run", "-m", "--resume", *grid, "terrain.disturbance_std_nm=1e300")
    assert code == 1 and (run_dir / "failed.json").is_file() and not (run_dir / "metrics.json").exists()
    assert cli("run", "-m", "--resume", *grid)[0] == 0  # the first config again: run, not kept
    m = json.loads((run_dir / "metrics.json").read_text())
    t_log = read_run(run_dir / "run.mcap").topics["/plant/state"]["t_s"].iloc[-1]
    assert m["complete"] is True and m["sim_time_s"] == pytest.approx(t_log + 0.02, abs=0.03)
    assert not (run_dir / "failed.json").exists()
