"""From run dirs to published numbers: the cases a correctness review of the report and the sweep
summary found, each on real runs where a run is what goes wrong.  A wrong number that looks right
is the failure mode under test: a stale file taken for this run's, runs of different settings
averaged as one cell."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from sphere_track.report.collect import collect

GRID = ["planner=mpc", "terrain=flat", "uncertainty=none"]
JOB = "0_mpc_flat_sine_none_s0"


def _fail_mid_run(monkeypatch, after_steps: int) -> None:
    """The run's planner raises at its step ``after_steps + 1``: a job that fails mid-run, after
    its log was opened (a solver or plant error), as any exception there does."""
    import sphere_track.experiment as E

    real = E.run

    def run(c, *args, **kwargs):
        step, n = c.planner.step, [0]

        def failing(obs, k):
            n[0] += 1
            if n[0] > after_steps:
                raise RuntimeError("injected mid-run")
            return step(obs, k)

        c.planner.step = failing
        return real(c, *args, **kwargs)

    monkeypatch.setattr(E, "run", run)


@pytest.fixture
def rerun_failed(cli, tmp_path: Path, monkeypatch) -> Path:
    """A sweep dir whose one job finished (3 s), then ran again into the same dir and raised at
    1 s: run.mcap is the failed attempt's (closed, 1 s long), metrics.json the finished one's."""
    import os

    sweep = tmp_path / "s"
    code, _, err = cli("run", "-m", *GRID, "trajectory.t_end=3", f"hydra.sweep.dir={sweep}")
    assert code == 0, err
    metrics = sweep / JOB / "metrics.json"
    earlier, stat = metrics.read_bytes(), metrics.stat()
    time.sleep(0.2)  # the sweep tells its own files by mtime, with a 50 ms margin: older than that
    _fail_mid_run(monkeypatch, after_steps=10)
    code, _, _ = cli("run", "-m", *GRID, "trajectory.t_end=3", f"hydra.sweep.dir={sweep}")
    assert code == 1
    assert (sweep / JOB / "failed.json").is_file()
    # An attempt now removes the earlier metrics.json first (cli.task.run_task: one attempt's
    # outputs per dir). A dir that an earlier sphere-track left holds it still, beside the failed
    # attempt's log: put it back as it was (bytes and time) to test what reads such a dir.
    assert not metrics.exists()
    metrics.write_bytes(earlier)
    os.utime(metrics, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert json.loads(metrics.read_text())["complete"] is True  # the earlier run's
    return sweep


def test_a_failed_rerun_is_not_reported_complete_on_the_earlier_runs_metrics(rerun_failed: Path) -> None:
    """Before, the 1 s log of the failed attempt was reported as a complete run (its d_m over
    1 s in the tables), because metrics.json, left by the earlier finished run, said complete."""
    (run,) = collect(rerun_failed).runs
    assert run.sim_time_s == pytest.approx(1.0, abs=0.05)
    assert not run.complete
    assert "metrics.json" in run.why_incomplete


def test_a_failed_rerun_counts_failed_in_the_sweep_summary(rerun_failed: Path) -> None:
    """Before, sweep.json called it "1 job(s) never started (launcher error?)": the older
    complete metrics.json hid the failed.json this invocation wrote (with --resume it would have
    counted skipped)."""
    s = json.loads((rerun_failed / "sweep.json").read_text())
    assert s["counts"]["failed"] == 1 and s["done"] == [] and s["skipped"] == []
    assert s["failed"] == [{"job": JOB, "error": "injected mid-run", "type": "RuntimeError"}]


def test_a_failed_rerun_shows_failed_in_the_sweeps_results_table(rerun_failed: Path) -> None:
    """Before, the table a sweep ends with showed the earlier run's numbers as "complete"."""
    import io

    from rich.console import Console

    from sphere_track.cli.sweep import print_results

    buf = io.StringIO()
    print_results(rerun_failed, Console(file=buf, width=200))
    (row,) = [line for line in buf.getvalue().splitlines() if line.startswith("│ 0 ")]
    assert "failed" in row and "complete" not in row and "0." not in row, row


# --- a table cell averages runs of one setting ----------------------------------------------


@pytest.fixture(scope="module")
def two_sweeps(tmp_path_factory) -> Path:
    """Two sweeps under one dir, as a user keeps them: MPC at seeds 0 and 1 with the default
    horizon, then MPC at seed 0 again with planner.horizon=5.  One table cell (flat · sine · none ×
    MPC) holds all three."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("two")
    for sub, extra in (("a", ["seed=0,1"]), ("b", ["seed=0", "planner.horizon=5"])):
        code, _, err = run_cli("run", "-m", *GRID, "trajectory.t_end=2", *extra, f"hydra.sweep.dir={root / sub}")
        assert code == 0, err
    return root


def _table1_warnings(root: Path) -> list[str]:
    from sphere_track.report.tables import TABLES, build_table

    table = build_table(TABLES[0], collect(root).runs)
    (row,) = [r for r in table.rows if r.condition == ("flat", "sine", "none") and r.planner == "mpc"]
    assert row.n_runs == len(collect(root).runs)
    return table.warnings.get(("flat", "sine", "none"), [])


def test_a_cell_of_runs_that_differ_in_a_setting_says_so(two_sweeps: Path) -> None:
    """Before, the MPC row averaged the horizon-15 and horizon-5 runs as "means over seeds (MPC 3)",
    seed 0 counted twice, with nothing to tell; the seed statistics kept one seed-0 run of the two."""
    warnings = _table1_warnings(two_sweeps)
    mixed = [w for w in warnings if "planner.horizon" in w]
    assert len(mixed) == 1 and "MPC" in mixed[0] and "5, 15" in mixed[0], warnings
    assert "seed (" not in mixed[0]  # seeds are what a cell averages over
    (twice,) = [w for w in warnings if "seed 0" in w]
    assert "MPC" in twice and "2 runs" in twice


def test_a_cell_of_seeds_of_one_setting_has_no_such_warning(two_sweeps: Path) -> None:
    warnings = _table1_warnings(two_sweeps / "a")
    assert not [w for w in warnings if "differ in" in w or "seed 0" in w], warnings


@pytest.fixture(scope="module")
def planners_apart(tmp_path_factory) -> Path:
    """MPC's runs of 2 s and VAN-MPC's of 3 s, each from its own sweep, under one dir: each cell
    is of one setting, but the condition's bold compares a 2 s d_m with a 3 s one."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("apart")
    for planner, t_end in (("mpc", 2), ("vanmpc", 3)):
        code, _, err = run_cli("run", "-m", f"planner={planner}", "terrain=flat", "uncertainty=none",
                               f"trajectory.t_end={t_end}", f"hydra.sweep.dir={root / planner}")
        assert code == 0, err
    return root


def test_planners_compared_on_runs_of_other_settings_says_so(planners_apart: Path) -> None:
    """Before, only "Runs of 2, 3 s against the paper's 37.7 s" was said, which reads as every
    planner's runs being of both lengths; the bold then compared MPC at 2 s with VAN-MPC at 3 s."""
    warnings = _table1_warnings_all(planners_apart)
    (apart,) = [w for w in warnings if "trajectory.t_end" in w]
    assert "MPC" in apart and "VAN-MPC" in apart and "2" in apart and "3" in apart, warnings


def _table1_warnings_all(root: Path) -> list[str]:
    from sphere_track.report.tables import TABLES, build_table

    return build_table(TABLES[0], collect(root).runs).warnings.get(("flat", "sine", "none"), [])


# --- the claims scoreboard says when its runs are not the paper's experiment ----------------


def test_claims_scored_on_short_runs_say_so(planners_apart: Path, tmp_path: Path, monkeypatch) -> None:
    """Before, `report` (and `paper trajectory.t_end=...`) printed "claims held k/n" for runs of
    2 s and 3 s as for the paper's 37.7 s, e.g. "MPC gets within 0.2 m on the flat floor" scored
    on 2 s of a 37.7 s experiment."""
    from conftest import run_report, save_png_only

    from sphere_track.report import figures as F

    monkeypatch.setattr(F, "save", save_png_only)
    res = run_report(str(planners_apart), "--out", str(tmp_path / "rep"))
    assert res.returncode == 0, res.stderr
    (line,) = [ln for ln in res.stdout.splitlines() if ln.startswith("claims held")]
    assert "not the paper's experiment" in line and "2, 3 s against the paper's 37.7 s (flat, none)" in line, line
    assert "differ in more than the planner" in line  # MPC 2 s, VAN-MPC 3 s
    assert "not the paper's experiment" in (tmp_path / "rep" / "tables" / "claims.md").read_text()


def test_claims_on_the_papers_run_length_have_no_caveat(planners_apart: Path) -> None:
    import dataclasses
    import math

    from sphere_track.report import claims as C

    runs = [r for r in collect(planners_apart).runs if r.labels["planner"] == "mpc"]
    full = [dataclasses.replace(r, config_yaml=r.config_yaml.replace("t_end: 2", f"t_end: {12 * math.pi!r}"))
            for r in runs]
    assert C.caveats(runs) and C.caveats(full) == ()


# --- the bold: the best of the runs that reached the trajectory's end -----------------------


def test_an_incomplete_run_is_not_bolded_best(cli, tmp_path: Path, monkeypatch) -> None:
    """MPC's run reaches the end (3 s); VAN-MPC's fails at 1 s, while the robot is still near the
    start, where the distance is small.  Before, VAN-MPC's 1 s d_m was bold as the condition's
    best beside MPC's 3 s one (its row said "incomplete", the bold said best)."""
    from sphere_track.report.tables import TABLES, build_table

    code, _, err = cli("run", "-m", *GRID, "trajectory.t_end=3", f"hydra.sweep.dir={tmp_path / 'mpc'}")
    assert code == 0, err
    _fail_mid_run(monkeypatch, after_steps=10)
    code, _, _ = cli("run", "-m", "planner=vanmpc", "terrain=flat", "uncertainty=none", "trajectory.t_end=3",
                     f"hydra.sweep.dir={tmp_path / 'vanmpc'}")
    assert code == 1
    table = build_table(TABLES[0], collect(tmp_path).runs)
    rows = {r.planner: r for r in table.rows if r.condition == ("flat", "sine", "none") and r.n_runs}
    assert rows["vanmpc"].n_incomplete == 1 and rows["mpc"].n_incomplete == 0
    assert rows["vanmpc"].values["d_m"] < rows["mpc"].values["d_m"]  # the 1 s mean is the smaller
    assert "d_m" not in rows["vanmpc"].bold


# --- a mean over the runs in which an indicator exists says over how many ------------------


def test_a_mean_over_the_runs_where_an_indicator_exists_says_how_many(two_sweeps: Path) -> None:
    """Two seeds of one setting, t_r and d_mr existing in one (as MPC's on rubber at 7.1 s: seeds 1
    and 3 got within 0.2 m, 0 and 2 did not; the table printed t_r 7.00 for "4 runs").  Before,
    the row showed the one seed's t_r as the mean of 2 runs, with nothing to say the other never
    got within 0.2 m — the paper's "None", its sign that a planner cannot work."""
    import dataclasses

    from sphere_track.report.tables import TABLES, build_table

    a, b = sorted(collect(two_sweeps / "a").runs, key=lambda r: r.labels["seed"])
    a = dataclasses.replace(a, indicators={**a.indicators, "t_r": 5.0, "d_mr": 0.1})
    b = dataclasses.replace(b, indicators={**b.indicators, "t_r": None, "d_mr": None})
    table = build_table(TABLES[0], [a, b])
    (row,) = [r for r in table.rows if r.planner == "mpc" and r.condition == ("flat", "sine", "none")]
    assert row.values["t_r"] == 5.0 and row.n_runs == 2  # the mean over the one seed, as before
    (w,) = [w for w in table.warnings[("flat", "sine", "none")] if "exist" in w]
    assert w.startswith("MPC: t_r, d_mr exist in 1 of 2 runs"), w


def test_a_rerun_killed_mid_run_is_lost_not_skipped_or_never_started(tmp_path: Path) -> None:
    """A finished run's dir, run again (another t_end) and its worker SIGKILLed mid-run: seen for
    real with `run --jobs 2` (joblib), sweep.json said "1 job(s) never started (launcher error?)"
    and would say "skipped" with --resume, from the earlier run's complete metrics.json.  The
    log this invocation rewrote tells: the job ran again and left no result (Lost)."""
    import os

    from sphere_track.cli.sweep import classify, read_job, summarize

    d = tmp_path / "s" / JOB
    (d / ".hydra").mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps({"complete": True, "sim_time_s": 30.0}))
    os.utime(d / "metrics.json", (1000.0, 1000.0))  # the earlier invocation's
    (d / ".hydra" / "config.yaml").write_text("{}\n")
    (d / "run.mcap").write_bytes(b"\x89MCAP0\r\n")  # rewritten now, cut short: no footer
    since = (d / "run.mcap").stat().st_mtime - 1.0
    job = read_job(d)
    for resume in (False, True):
        assert classify(job, since, resume) == "running"  # while the sweep runs; Lost once it ended
        (lost,) = summarize(tmp_path / "s", 1, since, resume, 1.0).failed
        assert lost["job"] == JOB and lost["type"] == "Lost", lost
    # the results table shows no result for it, not the earlier run's numbers as complete
    import io

    from rich.console import Console

    from sphere_track.cli.sweep import print_results

    buf = io.StringIO()
    print_results(tmp_path / "s", Console(file=buf, width=200), since, resume=False)
    (row,) = [line for line in buf.getvalue().splitlines() if line.startswith("│ 0 ")]
    assert "no result" in row and "complete" not in row, row
    # a resumed job left alone keeps its log as it was: skipped
    os.utime(d / "run.mcap", (999.0, 999.0))
    assert classify(read_job(d), since, True) == "skipped"


def test_the_seed_statistics_say_what_their_cells_mix(two_sweeps: Path) -> None:
    """Before, the seed statistics of the two sweeps gave MPC "2 seeds": seed 0 at horizon 5 (the
    last run found of the two seed-0 runs) beside seed 1 at horizon 15, and said nothing."""
    from sphere_track.report import seed_tables as S

    rep = S.seed_report(collect(two_sweeps).runs)
    (g,) = rep.groups
    assert g.n_seeds == 2
    md = S.to_markdown(rep)
    assert "⚠ No uncertainty: MPC's 3 runs differ in planner.horizon (5, 15)" in md, md
    assert "MPC has 2 runs of seed 0: the statistics keep one, the last found." in md


# --- the sweep's results table is this sweep's -----------------------------------------------


def test_the_results_table_leaves_out_an_earlier_sweeps_runs(cli, tmp_path: Path) -> None:
    """A sweep of MPC and VAN-MPC, then one of MPC alone into the same dir: sweep.json counts one
    job, but the results table the second sweep ends with listed VAN-MPC's earlier run as one of
    its own, "complete".  It lists this sweep's jobs and says how many of an earlier one the dir
    holds (which `report DIR` reads too)."""
    sweep = tmp_path / "s"
    common = ["terrain=flat", "uncertainty=none", "trajectory.t_end=1", f"hydra.sweep.dir={sweep}"]
    code, _, err = cli("run", "-m", "planner=mpc,vanmpc", *common)
    assert code == 0, err
    time.sleep(0.2)  # the sweep tells its own files by mtime, with a 50 ms margin
    code, _, err = cli("run", "-m", "planner=mpc", *common)
    assert code == 0, err
    assert json.loads((sweep / "sweep.json").read_text())["counts"] == {"total": 1, "done": 1, "skipped": 0, "failed": 0}
    rows = [line for line in err.splitlines() if line.startswith("│ ")]
    assert len(rows) == 1 and "mpc" in rows[0] and "vanmpc" not in rows[0], err
    assert "1 run dir of an earlier sweep" in err


def test_a_sweep_after_a_resumed_one_in_the_same_process_runs_its_jobs(cli, tmp_path: Path) -> None:
    """`run -m --resume` set SPHERE_TRACK_RESUME=1 in the process and left it there: the next
    `run -m` in the same process (a test's, a notebook's) skipped every finished job while its
    summary, not resumed, called each "never started" and exited 1 (this file's tests failed
    after tests/test_sweeps.py's resume test for that reason).  The sweep leaves the environment
    as it found it."""
    import os

    from sphere_track.cli.task import RESUME_ENV

    sweep = tmp_path / "s"
    grid = [*GRID, "trajectory.t_end=0.5", f"hydra.sweep.dir={sweep}"]
    before = os.environ.get(RESUME_ENV)
    code, _, err = cli("run", "-m", *grid)
    assert code == 0, err
    code, _, err = cli("run", "-m", "--resume", *grid)
    assert code == 0, err
    assert os.environ.get(RESUME_ENV) == before
    time.sleep(0.2)  # the sweep tells its own files by mtime, with a 50 ms margin
    code, _, err = cli("run", "-m", *grid)
    assert code == 0, err
    assert json.loads((sweep / "sweep.json").read_text())["done"] == [JOB]  # run again, as asked
