"""Sweeps on a real SLURM cluster (``hydra/launcher=slurm``, submitit): a 4-job sweep with the
cluster's progress counts, resume after ``scancel`` of half the array, a failing job, and the same
indicators as the local launcher.

The cluster is the single-node one of ``scripts/slurm-local up`` (or any cluster whose default
partition takes 1-CPU jobs).  Without one these tests skip, with the reason; under CI (CI=true)
they fail instead, since CI brings the cluster up first (.ci/run).  The pure parts of the
cluster's view (array ids, states, counts) are tested without a cluster.  Runs are 2 to 6 s long;
the 4-job grid's are the tutorial's 10 s, to compare them with the tutorial's own runs."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_report, tutorial_grid

from sphere_track.cli.sweep import Counts, expand_task_ids, fill_vanished, merge, parse_states, status_line, tally
from sphere_track.metrics import INDICATORS

EXE = str(Path(sys.executable).with_name("sphere-track"))
ENV = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1", "HYDRA_FULL_ERROR": "0"}
SHORT = "trajectory.t_end=3"
SLURM = ["hydra/launcher=slurm", "hydra.launcher.timeout_min=5"]  # a stuck job ends in minutes, not 20
GRID = tutorial_grid()  # planner=mpc,vanmpc seed=0,1 on grass, 10 s: the paper planners of the tutorial's sweep
NAMES = ["0_mpc_grass_sine_none_s0", "1_mpc_grass_sine_none_s1",
         "2_vanmpc_grass_sine_none_s0", "3_vanmpc_grass_sine_none_s1"]
RUN_FILES = {".hydra", "run.log", "metrics.json", "run.mcap"}
TOL = 1e-9

pytestmark = pytest.mark.timeout(300)


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def sphere_track(*args: str, env: dict | None = None, cwd: Path | None = None,
                 timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=timeout,
                          env=env or ENV, cwd=cwd)


def _out(cmd: list[str]) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=True).stdout


def cluster_problem() -> str | None:
    """Why no job can be run on a SLURM cluster from here, or None when one answers: a node that
    takes jobs, and accounting (without sacct submitit cannot tell a job's end)."""
    missing = [c for c in ("sbatch", "squeue", "sacct", "sinfo", "scancel") if shutil.which(c) is None]
    if missing:
        return f"no SLURM client commands ({', '.join(missing)} not on PATH)"
    try:
        nodes = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True, timeout=20)
        acct = subprocess.run(["sacct", "-n", "-X", "-S", "now"], capture_output=True, text=True, timeout=20)
    except subprocess.SubprocessError as exc:
        return f"the SLURM controller does not answer ({exc})"
    if nodes.returncode != 0:
        return f"sinfo failed: {((nodes.stderr or nodes.stdout).strip().splitlines() or ['no output'])[0]}"
    # comp: up and finishing a job (another test's, in this suite): it takes the next one after
    if not any(s.strip().rstrip("*~#") in ("idle", "mix", "alloc", "comp") for s in nodes.stdout.split()):
        return f"no node takes jobs (sinfo: {nodes.stdout.split()})"
    if acct.returncode != 0:
        return f"sacct failed (no slurmdbd?): {acct.stderr.strip()[:200]}"
    return None


@pytest.fixture(scope="module")
def cluster() -> None:
    why = cluster_problem()
    if why is None:
        return
    if in_ci():
        pytest.fail(f"CI needs the SLURM cluster (scripts/slurm-local up): {why}", pytrace=False)
    pytest.skip(f"no SLURM cluster here: {why}; `sudo scripts/slurm-local up` starts one")


def _complete(run_dir: Path) -> bool:
    p = run_dir / "metrics.json"
    return p.is_file() and json.loads(p.read_text()).get("complete") is True


def _sweep_json(d: Path) -> dict:
    return json.loads((d / "sweep.json").read_text())


def _task_states(job_id: str, tasks: int = 0, timeout_s: float = 20.0) -> dict[str, tuple[str, str]]:
    """sacct's word on an array's tasks: task id → (job name, state). With ``tasks``, asked again
    (up to ``timeout_s``) until tasks 0..tasks-1 are there in an ended state: slurmdbd records a
    task's end a moment after slurmctld has it, so a sweep can be over before sacct says so."""
    deadline = time.monotonic() + timeout_s
    while True:
        out = {}
        for line in _out(["sacct", "-n", "-X", "-P", "-j", job_id, "-o", "JobID,JobName,State"]).splitlines():
            task, name, state = line.split("|")
            out[task] = (name, state.split()[0])
        ended = all(out.get(f"{job_id}_{i}", ("", "PENDING"))[1] not in ("PENDING", "RUNNING", "COMPLETING")
                    for i in range(tasks))
        if ended or time.monotonic() > deadline:
            return out
        time.sleep(0.5)


def _progress(stderr: str) -> list[tuple[int, int, int]]:
    """(done, running, pending) of each progress line a sweep printed."""
    pat = re.compile(r"^sweep: (\d+)/\d+ done, (?:\d+ skipped, )?(\d+) running, (\d+) pending", re.M)
    return [tuple(int(x) for x in m.groups()) for m in pat.finditer(stderr)]


# --- the cluster's view, pure -----------------------------------------------------------------


def test_array_ids_expand_to_tasks():
    assert expand_task_ids("12_[0-2,5%2]") == ["12_0", "12_1", "12_2", "12_5"]
    assert expand_task_ids("12_[7]") == ["12_7"]
    assert expand_task_ids("12_3") == ["12_3"] and expand_task_ids("99") == ["99"]


def test_states_from_sacct_and_squeue():
    acct = "12_0|COMPLETED\n12_1|CANCELLED by 0\n12_[2-3%2]|PENDING\n12|PENDING\n\n"
    states = parse_states(acct)
    assert states == {"12_0": "COMPLETED", "12_1": "CANCELLED", "12_2": "PENDING", "12_3": "PENDING",
                      "12": "PENDING"}
    c = tally(states)  # the array's parent line is not a task of its own
    assert (c.pending, c.running, c.completed, c.ended, c.known) == (2, 0, 1, 1, 4)
    assert tally({"7": "RUNNING"}).running == 1  # a plain (non-array) job counts


def test_tasks_cancelled_while_queued_are_named():
    # SLURM drops a queued array task that is cancelled while others of its array run: it is in
    # neither squeue -t all nor sacct.  Once the whole rest is cancelled, the array's own record
    # carries the state.
    seen = {"12_0": "COMPLETED", "12_1": "RUNNING"}
    assert fill_vanished(seen, ["12_0", "12_1", "12_2"]) == {**seen, "12_2": "CANCELLED"}
    seen = {"12_0": "RUNNING", "12": "TIMEOUT"}
    assert fill_vanished(seen, ["12_0", "12_3"])["12_3"] == "TIMEOUT"
    assert fill_vanished({"12": "PENDING"}, ["12_3"])["12_3"] == "CANCELLED"
    # the bare record may be a task that ran (sacct writes its index a moment later): a task that
    # never ran is not COMPLETED (seen under load: the scancel test's tally said COMPLETED 3)
    seen = {"12_0": "COMPLETED", "12_1": "CANCELLED", "12": "COMPLETED"}
    assert fill_vanished(seen, ["12_0", "12_1", "12_2", "12_3"])["12_3"] == "CANCELLED"


def test_a_task_dropped_before_it_ran_is_not_waited_for(tmp_path: Path, monkeypatch):
    """submitit waits 15 s for the result file of a job that ended without one (a shared
    filesystem's lag); a task the watcher found dropped before it ran (``fill_vanished``: in
    neither squeue nor sacct) never writes one, so it is not waited for; a task that ran is.
    Pure: the watcher's reading of sacct and squeue answers given here."""
    from submitit.slurm import slurm

    from sphere_track.cli import sweep as S

    S.install_array_aware_watcher()
    monkeypatch.setattr(S, "_NEVER_STARTED", set())
    monkeypatch.setattr(S, "queue_states", lambda ids: {"12_1": "RUNNING", "12_2": "COMPLETED"})
    watcher = type(slurm.SlurmJob.watcher)(delay_s=60)  # ours, not the process's shared one
    monkeypatch.setattr(slurm.SlurmJob, "watcher", watcher)
    jobs = {t: slurm.SlurmJob(folder=tmp_path, job_id=t) for t in ("12_0", "12_1", "12_2", "12_3")}
    info = watcher.read_info("JobID|State\n12_0|COMPLETED\n")  # sacct knows 12_0 only
    assert {k: v["State"] for k, v in info.items()} == {
        "12_0": "COMPLETED", "12_1": "RUNNING", "12_2": "COMPLETED", "12_3": "CANCELLED"}
    assert {t: j._results_timeout_s for t, j in jobs.items()} == {"12_0": 15, "12_1": 15, "12_2": 15, "12_3": 0}


def test_merge_takes_pending_running_done_from_the_cluster():
    # 7 jobs: 1 not yet submitted, 2 queued, 1 running, 3 completed for SLURM, of which the run
    # dirs say one raised (failed.json) and one has not shown up yet (a shared filesystem's lag)
    states = {"5_0": "COMPLETED", "5_1": "COMPLETED", "5_2": "RUNNING", "5_3": "PENDING",
              "5_4": "PENDING", "5_5": "COMPLETED", "5": "PENDING"}
    files = {"5_0": "done", "5_1": "failed", "5_2": "running"}
    c = merge(states, files, total=7)
    assert (c.done, c.failed, c.skipped, c.running, c.pending) == (2, 1, 0, 1, 3)
    # --resume: a complete run dir is skipped once the cluster has run its task; a task the
    # cluster ended is failed whatever its run dir holds (here: stopped early, complete: false)
    states = {"9_0": "COMPLETED", "9_1": "RUNNING", "9_2": "CANCELLED", "9_3": "CANCELLED"}
    files = {"9_0": "skipped", "9_1": "skipped", "9_2": "failed"}
    c = merge(states, files, total=4)
    assert (c.done, c.skipped, c.failed, c.running, c.pending) == (0, 1, 2, 1, 0)
    line = status_line(merge({"9_0": "COMPLETED", "9_1": "RUNNING"}, {}, total=4), 10.0)
    assert "1/4 done" in line and "1 running" in line and "2 pending" in line
    assert "pending" not in status_line(Counts(total=4), 1.0)  # without the cluster: not known


def test_paper_rejects_an_unknown_launcher(cli, tmp_path: Path):
    code, _, err = cli("paper", "--launcher", "pbs", "--out", str(tmp_path / "p"))
    assert code == 2 and "unknown launcher 'pbs'" in err
    assert not (tmp_path / "p").exists()


# --- a 4-job sweep on the cluster ----------------------------------------------------------------


@pytest.fixture(scope="module")
def slurm_grid(cluster, tmp_path_factory) -> tuple[Path, Path, subprocess.CompletedProcess]:
    """planner mpc, vanmpc × seed 0, 1 through hydra/launcher=slurm, from a working dir of its
    own with a relative sweep dir (as on a cluster's shared filesystem), progress shown."""
    work = tmp_path_factory.mktemp("slurm_grid")
    env = {k: v for k, v in ENV.items() if k != "SPHERE_TRACK_NO_PROGRESS"}
    res = sphere_track("run", "-m", *SLURM, *GRID, "hydra.sweep.dir=sweep", env=env, cwd=work)
    assert res.returncode == 0, res.stderr[-3000:]
    return work, work / "sweep", res


def test_four_job_sweep_runs_as_one_array_on_the_cluster(slurm_grid):
    work, sweep, res = slurm_grid
    assert "sweep: 4 done, 0 skipped, 0 failed of 4" in res.stderr
    s = _sweep_json(sweep)
    assert s["launcher"] == "slurm" and s["done"] == NAMES
    [job] = s["cluster"]["jobs"]
    assert s["cluster"]["states"] == {"COMPLETED": 4}
    tasks = _task_states(job, tasks=4)
    assert tasks == {f"{job}_{i}": ("sphere-track", "COMPLETED") for i in range(4)}
    # the jobs wrote into their own run dirs and nowhere else
    assert sorted(p.name for p in work.iterdir()) == ["sweep"]
    assert {p.name for p in sweep.iterdir()} == {*NAMES, ".submitit", "multirun.yaml", "sweep.json"}
    for name in NAMES:
        assert _complete(sweep / name)
        assert {p.name for p in (sweep / name).iterdir()} == RUN_FILES


def test_progress_line_counts_pending_and_running_from_the_cluster(slurm_grid):
    _, _, res = slurm_grid
    counts = _progress(res.stderr)
    assert counts, res.stderr[-2000:]
    assert all(d + r + p <= 4 for d, r, p in counts)
    assert counts[0][2] > 0                        # before anything ran, the jobs were pending
    assert any(r > 0 for _, r, _ in counts)        # then some ran ...
    cpus = sum(int(c.split("/")[3]) for c in _out(["sinfo", "-h", "-o", "%C"]).split())
    assert max(r for _, r, _ in counts) <= min(cpus, 4)  # ... one CPU each, no more at once than there are
    assert [d for d, _, _ in counts] == sorted(d for d, _, _ in counts)  # done never goes back


def test_same_indicators_as_the_local_launcher(slurm_grid, tutorial_sweep):
    # the joblib launcher's runs of the same GRID: the tutorial's sweep (conftest's tutorial_sweep,
    # shared with test_sweeps and test_extension), whose jobs 0-3 are GRID's
    _, sweep, _ = slurm_grid
    work, info = tutorial_sweep
    local, res = work / "sweep", info["commands"][0]
    assert res["returncode"] == 0, res["stderr"][-3000:]
    for name in NAMES:
        a = json.loads((sweep / name / "metrics.json").read_text())
        b = json.loads((local / name / "metrics.json").read_text())
        assert a["planner"] == b["planner"] and a["seed"] == b["seed"]
        for k in INDICATORS:
            if a[k] is None or b[k] is None:
                assert a[k] is None and b[k] is None, (name, k, a[k], b[k])
            else:
                assert math.isfinite(a[k]) and abs(a[k] - b[k]) <= TOL, (name, k, a[k], b[k])


# --- scancel of half the array, then --resume ---------------------------------------------------


def _array_id(submitit: Path, timeout_s: float = 60.0) -> str:
    """The array job id submitit recorded under .submitit/ once it has submitted the sweep."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        ids = [p.name for p in submitit.iterdir() if p.name.isdigit()] if submitit.is_dir() else []
        if ids:
            return ids[0]
        time.sleep(0.1)
    raise AssertionError(f"no job submitted under {submitit} in {timeout_s} s")


def _wait_for(path: Path, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while not path.exists():
        assert time.monotonic() - t0 < timeout_s, f"{path} did not appear in {timeout_s} s"
        time.sleep(0.05)


def _closed_mcap(path: Path) -> bool:
    """The file ends with MCAP's summary and footer: its writer was closed, not killed."""
    from mcap.reader import make_reader

    with path.open("rb") as f:
        return make_reader(f).get_summary() is not None


def test_resume_after_scancel_of_half_the_array_skips_the_finished(cluster, tmp_path: Path):
    # Half the array cancelled in both ways a user meets: task 1 while it runs, task 3 while it
    # waits behind the array's throttle of 2.  Task 2 starts after the cancel and must finish.
    sweep = tmp_path / "s"
    # paced to the wall clock, so task 1 is still running when the cancel lands: 6 s unpaced took
    # ~0.2 s with the compiled libraries cached, and once it had finished before the cancel came
    grid = ["planner=mpc,vanmpc", "seed=0,1", "trajectory.t_end=4", "realtime=true"]
    args = ["run", "-m", *SLURM, "hydra.launcher.array_parallelism=2", *grid, f"hydra.sweep.dir={sweep}"]
    proc = subprocess.Popen([EXE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    job = ""
    try:
        job = _array_id(sweep / ".submitit")
        _wait_for(sweep / NAMES[1] / "run.mcap")  # task 1's loop has started
        subprocess.run(["scancel", f"{job}_1", f"{job}_3"], check=True, timeout=30)
        _, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            if job:
                subprocess.run(["scancel", job], timeout=30)
    assert proc.returncode == 1, stderr[-3000:]
    tasks = _task_states(job, tasks=3)
    assert [tasks[f"{job}_{i}"][1] for i in range(3)] == ["COMPLETED", "CANCELLED", "COMPLETED"]
    # task 3, cancelled while queued, has no accounting line of its own (see fill_vanished)
    assert tasks.get(f"{job}_3", ("", "CANCELLED"))[1] == "CANCELLED", tasks
    assert _out(["squeue", "-h", "-r", "-j", job]).strip() == ""
    # the cancelled run stopped at a planner step: partial metrics, a closed log
    stopped = json.loads((sweep / NAMES[1] / "metrics.json").read_text())
    assert stopped["complete"] is False and 0.0 <= stopped["sim_time_s"] < 4.0
    assert _closed_mcap(sweep / NAMES[1] / "run.mcap")
    first = _sweep_json(sweep)
    assert first["done"] == [NAMES[0], NAMES[2]]
    # the cluster's final word: the stopped task ends normally (its StoppedByCluster is the job's
    # error, at once), and SLURM may call it COMPLETED for a moment before CANCELLED (seen under
    # load), which the sweep waits for (SweepMonitor.wait_for_cluster)
    assert first["cluster"]["states"] == {"CANCELLED": 2, "COMPLETED": 2}
    assert [f["job"] for f in first["failed"]] == [NAMES[1], "1 job(s)"]
    # the cancelled run's stop is its job's error (cli.task.StoppedByCluster), written at once:
    # no wait for a result file that would never come (submitit's 15 s)
    assert first["failed"][0]["type"] == "StoppedByCluster" and "by SIGTERM" in first["failed"][0]["error"]
    assert json.loads((sweep / NAMES[1] / "failed.json").read_text())["type"] == "StoppedByCluster"
    assert "never started (cluster: 2 CANCELLED)" in first["failed"][1]["error"]
    assert "Traceback" not in stderr and "failed: 1 job(s): NotStarted" in stderr
    files = [sweep / n / f for n in (NAMES[0], NAMES[2]) for f in ("metrics.json", "run.mcap", "run.log")]
    before = {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}

    res = sphere_track("run", "-m", "--resume", *SLURM, *grid, f"hydra.sweep.dir={sweep}")
    assert res.returncode == 0, res.stderr[-3000:]
    assert {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files} == before
    assert all(_complete(sweep / n) for n in NAMES)
    s = _sweep_json(sweep)
    assert s["skipped"] == [NAMES[0], NAMES[2]] and s["done"] == [NAMES[1], NAMES[3]] and s["failed"] == []
    [again] = s["cluster"]["jobs"]
    assert again != job and s["cluster"]["states"] == {"COMPLETED": 4}  # a new array; the old one is history


# --- a failing job --------------------------------------------------------------------------------


def test_failing_job_leaves_failed_json_and_the_others_finish(cluster, tmp_path: Path):
    # A disturbance torque of 1e300 N m passes validation (a finite, positive number) and makes
    # the plant's integration fail at t = 0 inside the job: a real numerical failure, in job 1 only.
    sweep = tmp_path / "s"
    res = sphere_track("run", "-m", *SLURM, "planner=mpc", "terrain.disturbance_std_nm=2.0,1e300,3.0", SHORT,
                       f"hydra.sweep.dir={sweep}")
    names = ["0_mpc_grass_sine_none_s0", "1_mpc_grass_sine_none_s0", "2_mpc_grass_sine_none_s0"]
    assert res.returncode == 1, res.stderr[-3000:]
    assert f"failed: {names[1]}: FloatingPointError: plant integration failed" in res.stderr
    info = json.loads((sweep / names[1] / "failed.json").read_text())
    assert info["type"] == "FloatingPointError" and "plant integration failed" in info["error"]
    assert _complete(sweep / names[0]) and _complete(sweep / names[2])
    assert not (sweep / names[0] / "failed.json").exists() and not (sweep / names[2] / "failed.json").exists()
    s = _sweep_json(sweep)
    assert s["done"] == [names[0], names[2]] and [f["job"] for f in s["failed"]] == [names[1]]
    # For SLURM the job that raised ended normally: Hydra caught the error inside it.
    assert s["cluster"]["states"] == {"COMPLETED": 3}
    rep = run_report(str(sweep), "--out", str(tmp_path / "rep"))
    assert rep.returncode == 0, rep.stderr
    assert "failed job:" in rep.stderr and names[1] in rep.stderr
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Failed jobs (1)" in md and md.index("Failed jobs (1)") < md.index("## Tables")


# --- the paper's set through the cluster -----------------------------------------------------------


def test_paper_runs_on_the_cluster(cluster, tmp_path: Path):
    out = tmp_path / "p"
    res = sphere_track("paper", "--launcher", "slurm", "--only", "table1", "--out", str(out),
                       "planner=mpc", "trajectory.t_end=2", "hydra.launcher.timeout_min=5")
    assert res.returncode == 0, res.stderr[-3000:]
    summary = json.loads((out / "paper.json").read_text())
    assert summary["launcher"] == "slurm" and summary["runs_reported"] == 3 and summary["failed_sweeps"] == []
    s = _sweep_json(out / "table1")
    assert s["launcher"] == "slurm" and s["cluster"]["states"] == {"COMPLETED": 3}
    assert (out / "report" / "report.md").is_file()
