"""`paper` on its worker pool (cli/pool.py, cli/pool_jobs.py): the run dirs a Hydra multirun
makes, many jobs per worker, failure isolation, --resume, Ctrl-C, and a report read and rendered
in the pool that equals the one built in one process.  Runs are 2 s long.

One sweep serves most tests (the ``varied`` fixture): the varied-terrain set on a pool of 2 with
a user's planner added from a config dir of its own and one job made to raise, so failure
isolation, --resume and the user's planner reaching the workers are one sweep's five jobs
instead of two sweeps' nine."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from sphere_track.cli import pool as P

from conftest import ENV, interrupt_once_started, run_report, same_config
from conftest import sphere_track as _sphere_track

SHORT = "trajectory.t_end=2"
NAMES = ["0_mpc_varied_gerono_none_s0", "1_anmpc_small_varied_gerono_none_s0",
         "2_anmpc_large_varied_gerono_none_s0", "3_vanmpc_varied_gerono_none_s0",
         "4_my_pursuit_varied_gerono_none_s0"]
USER_PLANNER = ("_target_: sphere_track.baselines.pure_pursuit.PurePursuit\n"
                "name: my_pursuit\ndt_s: 0.1\nlookahead_s: 1.5\nspeed_gain: 1.0\n")
PLUGIN = Path(__file__).resolve().parent / "plugins" / "fault"


def sphere_track(*args: str, env: dict | None = None, timeout: float = 400.0) -> subprocess.CompletedProcess:
    return _sphere_track(*args, env=env, timeout=timeout)  # paper runs: a longer bound than conftest's


def _metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


# --- the pool itself ------------------------------------------------------------------------

def _pid(x: int) -> tuple[int, int]:
    return x, os.getpid()


def _raise(x: int) -> None:
    raise ValueError(f"bad {x}")


def _die(code: int) -> None:
    os._exit(code)


def _unpicklable(x: int):
    return lambda: x


def test_pool_runs_many_tasks_per_worker_and_isolates_failures():
    with P.WorkerPool(2) as pool:
        tasks = [(_pid, (i,)) for i in range(6)] + [(_raise, (7,)), (_die, (3,)), (_pid, (8,)), (_unpicklable, (9,))]
        out = pool.run(tasks)
        assert [o.status for o in out] == [P.OK] * 6 + [P.ERROR, P.LOST, P.OK, P.ERROR]
        assert "result not sent" in out[9].value
        assert [o.value[0] for o in out[:6]] == list(range(6))  # results in task order
        assert len({o.value[1] for o in out[:6]}) <= 2           # six tasks, two processes
        assert out[6].value == "ValueError: bad 7"
        assert "exit code 3" in out[7].value
        assert out[8].value[0] == 8 and pool.size == 2            # the dead worker was replaced
        # starmap: the serial result, a task lost to a dying worker redone in this process
        assert pool.starmap(_pid, [(1,), (2,)])[1][0] == 2


def _env_and_parent(name: str) -> tuple[str | None, int, bool]:
    import sys

    return os.environ.get(name), os.getppid(), "colorsys" in sys.modules


def test_a_preloading_pool_forks_its_workers_from_a_server_with_the_parents_environment(monkeypatch):
    """``preload``: the workers are forked from one fork server that imported the modules (here
    the stdlib's colorsys, which nothing else here imports), not spawned by this process; each
    still gets this process's environment as it is when the worker starts, as a spawned one does
    (the server's is from before); closing the pool stops the server (and waits for it)."""
    from multiprocessing import forkserver

    monkeypatch.setenv("ST_POOL_PROBE", "before")
    pool = P.WorkerPool(2, preload=["colorsys"], env={"ST_POOL_OWN": "1"})
    try:
        monkeypatch.setenv("ST_POOL_PROBE", "after")  # the server runs already, with "before"
        out = pool.run([(_env_and_parent, ("ST_POOL_PROBE",)), (_env_and_parent, ("ST_POOL_OWN",))])
        assert [o.status for o in out] == [P.OK, P.OK], out
        (probe, parent, preloaded), (own, _, _) = (o.value for o in out)
        assert (probe, own, preloaded) == ("after", "1", True)
        assert parent != os.getpid() and parent == forkserver._forkserver._forkserver_pid
    finally:
        pool.close()
    assert forkserver._forkserver._forkserver_pid is None


def test_a_pool_closed_unused_kills_its_fork_server_instead_of_waiting_for_its_imports(tmp_path: Path, monkeypatch):
    """A `paper` whose checks fail (or a Ctrl-C before its first run) closes its pool before any
    worker was forked: the fork server, which may still be importing, is killed and reaped, not
    asked to stop, which would let it finish its imports first (~2 s of CPU for nothing).  Here
    the preloaded module sleeps 3 s and then leaves a file: if close() had waited, the file would
    be there when it returns."""
    from multiprocessing import forkserver

    marker = tmp_path / "imported"
    (tmp_path / "st_slow_preload.py").write_text(
        f"import pathlib, time\ntime.sleep(3)\npathlib.Path({str(marker)!r}).touch()\n")
    # the server finds its preload modules on its own sys.path (multiprocessing does not pass it
    # this process's): PYTHONPATH, which it inherits
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    pool = P.WorkerPool(1, preload=["st_slow_preload"])
    pid = forkserver._forkserver._forkserver_pid
    assert pid is not None
    pool.close()
    assert forkserver._forkserver._forkserver_pid is None and not marker.exists()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # gone and reaped (a zombie would still take the signal)


# --- a job's config: Hydra's own, from the cache too ---------------------------------------

def test_every_jobs_config_is_hydras_load_sweep_config(tmp_path: Path, monkeypatch):
    """The config a pool job gets (``sweep_config``: composed once, then read from the on-disk
    cache with another sweep dir applied) equals Hydra's own ``load_sweep_config``, ``hydra`` node
    and resolver cache included, for the first and the last job of each of the three sets (the
    jobs between differ from those only in the swept values: planner, terrain, uncertainty; each
    job checked costs three of Hydra's composes, ~0.3 s of CPU each); so do the masters
    (``master_config``), whose ``${now:...}`` values are those of the second compose, not the
    stored ones.  On the second pass nothing is composed and each job gets its sweep dir.  This
    pins the Hydra internals the cache mirrors (what ``load_sweep_config`` does, the resolver
    cache a compose leaves): a Hydra that changes them fails here."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.core.utils import setup_globals
    from hydra.types import RunMode
    from omegaconf import OmegaConf

    from sphere_track import yaml_memo as YM
    from sphere_track.cli import pool_jobs as PJ

    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("SPHERE_TRACK_CONFIG_CACHE", "1")
    GlobalHydra.instance().clear()
    PJ._HYDRA.clear()
    YM._YAML.clear()
    h = PJ.hydra_instance(())
    clock = ["first-"]  # Hydra's ${now:FORMAT}, on a clock the test sets
    OmegaConf.register_new_resolver("now", lambda fmt: clock[0] + fmt, use_cache=True, replace=True)

    def lines(name: str, root: Path) -> list[str]:
        return [f"experiment={name}", "seed=0", SHORT, f"hydra.sweep.dir={root / name}", "hydra.mode=MULTIRUN"]

    def hydras_master(name: str, root: Path):
        return h.compose_config(config_name="config", overrides=lines(name, root), run_mode=RunMode.MULTIRUN)

    def jobs(master) -> list[list[str]]:
        swept = [f"{k}={v}" for k, v in master.hydra.sweeper.params.items()]
        task = list(OmegaConf.to_container(master.hydra.overrides.task))
        parsed = OverridesParser.create(config_loader=h.config_loader).parse_overrides(swept + task)
        return [j for batch in BasicSweeper.split_arguments(parsed, None) for j in batch]

    def picked(name: str, master) -> list[list[str]]:  # composed, cached and compared with Hydra's
        every = jobs(master)
        return [every[0], every[-1]]

    try:
        sweeps = ("table1", "table2", "varied")
        first = {n: PJ.master_config(h, (), "config", lines(n, tmp_path / "first")) for n in sweeps}
        for n in sweeps:                                        # misses: composed without the dir, dir applied
            same_config(first[n], hydras_master(n, tmp_path / "first"))
        assert OmegaConf.get_cache(first["varied"])["now"]  # Hydra's compose resolves some ${now:}
        for job in picked("varied", first["varied"]):
            same_config(PJ.sweep_config(h, first["varied"], (), job),
                         h.config_loader.load_sweep_config(first["varied"], job))
        for n in sweeps[:2]:
            for job in picked(n, first[n]):
                PJ.sweep_config(h, first[n], (), job)
        assert sum(len(jobs(m)) for m in first.values()) == 31  # 15 + 12 + 4 jobs, 6 of them picked
        assert len(list((tmp_path / "cache" / "config").glob("composed-*"))) == 3 + 6
        assert len(YM._YAML) >= 10  # the misses parsed each YAML file once (yaml_memo): Hydra still reads them so
        spec = PJ.prepare_sweep("table2", lines("table2", tmp_path / "first")[:3], tmp_path / "first" / "table2")
        same_config(spec.master, first["table2"])
        assert spec.jobs == jobs(first["table2"]) and (tmp_path / "first" / "table2" / "multirun.yaml").is_file()

        clock[0] = "second-"                                    # another paper, later, another dir
        hydra_masters = {n: hydras_master(n, tmp_path / "second") for n in sweeps}
        reference = {n: [h.config_loader.load_sweep_config(hydra_masters[n], j) for j in picked(n, hydra_masters[n])]
                     for n in sweeps}

        def no_compose(*a, **k):
            raise AssertionError("composed although the cache holds it")

        monkeypatch.setattr(h.config_loader, "load_configuration", no_compose)
        for n in sweeps:                                        # hits: nothing composed
            master = PJ.master_config(h, (), "config", lines(n, tmp_path / "second"))
            same_config(master, hydra_masters[n])
            assert all(v.startswith("second-") for v in OmegaConf.get_cache(master)["now"].values())
            for job, ref in zip(picked(n, master), reference[n], strict=True):
                ours = PJ.sweep_config(h, master, (), job)
                same_config(ours, ref)
                assert ours.hydra.sweep.dir == str(tmp_path / "second" / n)
        monkeypatch.undo()
        monkeypatch.setenv("SPHERE_TRACK_CONFIG_CACHE", "0")        # the switch back: Hydra's own call
        calls = []
        real = h.config_loader.load_sweep_config
        monkeypatch.setattr(h.config_loader, "load_sweep_config", lambda m, o: calls.append(o) or real(m, o))
        job = jobs(hydra_masters["varied"])[0]
        same_config(PJ.sweep_config(h, hydra_masters["varied"], (), job), reference["varied"][0])
        assert calls == [job]
    finally:
        setup_globals()  # Hydra's own resolvers back
        GlobalHydra.instance().clear()
        PJ._HYDRA.clear()


def test_jobs_go_longest_first_by_their_last_wall_times(tmp_path: Path, monkeypatch):
    """The pool's order: the jobs' wall times from an earlier set when known (a run's length is not
    its cost: terrain noise, solver iterations), a job never timed estimated from its run length at
    the timed jobs' rate; the given order where nothing is known.  The store round-trips."""
    from sphere_track.cli import pool_jobs as PJ

    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "cache"))
    keys = [PJ.duration_key("varied", (), ["planner=mpc"]), PJ.duration_key("table2", (), ["terrain=grass"]),
            PJ.duration_key("table1", (), ["terrain=flat"]), PJ.duration_key("table2", (), ["terrain=rubber"])]
    lengths = [100.0, 37.7, 37.7, 37.7]
    assert PJ.known_durations() == {} and PJ.longest_first(keys, lengths, {}) == [0, 1, 2, 3]
    PJ.remember_durations({keys[0]: 2.6, keys[1]: 3.4, keys[2]: 1.0})
    known = PJ.known_durations()
    assert known == {keys[0]: 2.6, keys[1]: 3.4, keys[2]: 1.0}
    # rubber never timed: 37.7 s at the median rate (2.6/100, 3.4/37.7, 1.0/37.7 s per s) = 1.0 s, after flat's tie
    assert PJ.longest_first(keys, lengths, known) == [1, 0, 2, 3]
    assert PJ.duration_key("t", (), ["b=1", "a=2"]) == PJ.duration_key("t", (), ["a=2", "b=1"])


# --- paper on the pool: one sweep, a job that fails -----------------------------------------

def _user_planner_args(root: Path) -> list[str]:
    """-cd DIR holding planner/my_pursuit.yaml, and --add-planner for it (the paper's sets then
    sweep it beside the paper's four)."""
    conf = root / "my_conf" / "planner"
    conf.mkdir(parents=True, exist_ok=True)
    (conf / "my_pursuit.yaml").write_text(USER_PLANNER)
    return ["-cd", str(root / "my_conf"), "--add-planner", "my_pursuit"]


@pytest.fixture(scope="module")
def varied(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """The varied-terrain sweep (the paper's 4 planners and a user's: 5 jobs) on a pool of 2, the
    anmpc_small job made to raise."""
    root = tmp_path_factory.mktemp("paper")
    out = root / "p"
    env = {**ENV, "SPHERE_TRACK_TEST_FAULT_PLANNER": "anmpc_small",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(PLUGIN), ENV.get("PYTHONPATH")]))}
    res = sphere_track("paper", *_user_planner_args(root), "--only", "varied", "--jobs", "2", "--out", str(out),
                       SHORT, env=env)
    return out, res


def test_run_dirs_are_a_hydra_multiruns(varied):
    out, res = varied
    sweep = out / "varied"
    assert sorted(p.name for p in sweep.iterdir() if (p / ".hydra").is_dir()) == NAMES
    assert (sweep / "multirun.yaml").is_file()
    first = sweep / NAMES[0]
    assert {p.name for p in first.iterdir()} >= {".hydra", "metrics.json", "run.mcap", "run.log"}
    # the basic sweeper's order of overrides, the job's number and id as the joblib launcher sets them
    assert yaml.safe_load((first / ".hydra" / "overrides.yaml").read_text()) == [
        "terrain=varied", "planner=mpc", "experiment=varied", "seed=0", SHORT]
    job = yaml.safe_load((sweep / NAMES[3] / ".hydra" / "hydra.yaml").read_text())["hydra"]["job"]
    assert (job["num"], job["id"], job["name"]) == (3, "main_3", "main")
    assert "metrics:" in (first / "run.log").read_text()  # run.log is the job's, via Hydra's job logging


def test_a_failing_job_is_recorded_and_the_others_finish(varied):
    out, res = varied
    assert res.returncode == 1, res.stderr[-2000:]
    assert f"failed: varied/{NAMES[1]}: RuntimeError: injected fault" in res.stderr
    info = json.loads((out / "varied" / NAMES[1] / "failed.json").read_text())
    assert info["type"] == "RuntimeError"
    assert all(_metrics(out / "varied" / n)["complete"] is True for n in (NAMES[0], *NAMES[2:]))
    s = json.loads((out / "varied" / "sweep.json").read_text())
    assert s["counts"] == {"total": 5, "done": 4, "skipped": 0, "failed": 1} and s["launcher"] == "pool"
    paper = json.loads((out / "paper.json").read_text())
    assert paper["launcher"] == "pool" and paper["runs_reported"] == 4
    assert paper["logs_read_by_jobs"] == 4  # each completed job read its log for the report
    # five jobs on two long-lived workers: some worker ran more than one
    assert paper["pool"]["workers"] == 2 and sum(paper["pool"]["jobs_per_worker"]) == 5
    assert len(paper["pool"]["jobs_per_worker"]) <= 2 and max(paper["pool"]["jobs_per_worker"]) >= 2
    assert paper["runs_wall_s"] + paper["report_wall_s"] == pytest.approx(paper["total_wall_s"], abs=0.2)
    assert "Failed jobs (1)" in (out / "report" / "report.md").read_text()
    assert "sweep: 4 done, 0 skipped, 1 failed of 5" in (out / "varied.log").read_text()


def test_the_pools_report_is_the_one_built_in_one_process(varied, tmp_path: Path):
    out, _ = varied
    res = run_report(str(out), "--out", str(tmp_path / "rep"))
    assert res.returncode == 0, res.stderr[-2000:]
    ours, serial = out / "report", tmp_path / "rep"
    strip = lambda p: [ln for ln in p.read_text().splitlines() if not ln.startswith("Built ")]  # noqa: E731
    assert strip(ours / "report.md") == strip(serial / "report.md")
    for t in sorted((serial / "tables").iterdir()):
        assert (ours / "tables" / t.name).read_bytes() == t.read_bytes(), t.name
    pngs = sorted((serial / "figures").glob("*.png"))
    assert len(pngs) >= 4
    for png in pngs:
        assert (ours / "figures" / png.name).read_bytes() == png.read_bytes(), png.name


def _read_by_the_mcap_library(mcap: Path):
    """Every topic of a closed log as the mcap package reads it (``iter_messages`` in log-time
    order) into the log reader's collector: the reference for the reader's own chunk scan."""
    from mcap.reader import make_reader

    from sphere_track.log import reader

    col = reader._Collector(None)
    with open(mcap, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        for schema, channel, message in r.iter_messages(log_time_order=True):
            col.message(schema, channel, message)
        for record in r.iter_metadata():
            col.meta(record)
    return col.result(complete=True)


def test_report_reads_only_its_topics_and_the_same_frames(varied, tmp_path: Path):
    import pandas as pd

    from sphere_track.log import read_run, reader
    from sphere_track.report.topics import REPORT_TOPICS, read_report_log

    for name in (NAMES[0], NAMES[3]):
        mcap = varied[0] / "varied" / name / "run.mcap"
        full = _read_by_the_mcap_library(mcap)
        mine = read_run(mcap)
        assert set(mine.topics) == set(full.topics) and mine.metadata == full.metadata
        for topic, df in mine.topics.items():  # the reader's scan of every topic, frame for frame
            if topic != "/reference/path":
                pd.testing.assert_frame_equal(df, full.topics[topic], check_exact=True)
        # the scan itself (not its fallback, the linear read) and the report's entry point
        for ours in (reader._read_indexed(mcap, REPORT_TOPICS), read_report_log(mcap)):
            assert ours.complete_file and ours.metadata == full.metadata and ours.epoch_ns == full.epoch_ns
            assert set(ours.topics) == {t for t in REPORT_TOPICS if t in full.topics}
            assert len(full.topics) > len(ours.topics)
            for topic, df in ours.topics.items():
                if topic == "/reference/path":
                    assert (df["poses"].iloc[0] == full.topics[topic]["poses"].iloc[0]).all()
                else:
                    pd.testing.assert_frame_equal(df, full.topics[topic], check_exact=True)
    # a chunk whose bytes do not match its CRC: the scan refuses it, read_run's error stands
    raw = bytearray(mcap.read_bytes())
    from mcap.reader import make_reader
    with open(mcap, "rb") as f:
        ci = make_reader(f).get_summary().chunk_indexes[0]
    raw[ci.chunk_start_offset + ci.chunk_length - 10] ^= 0xFF  # inside the compressed records
    bad = tmp_path / "bad_crc.mcap"
    bad.write_bytes(bytes(raw))
    with pytest.raises(Exception):
        reader._read_indexed(bad, REPORT_TOPICS)
    # a file cut short goes to the log's reader, which recovers its complete chunks
    cut = tmp_path / "cut.mcap"
    # (its footer and summary cut off: the run log's chunks are 256 KiB, so a cut through the
    # middle of this short run's file may leave no complete chunk to recover)
    cut.write_bytes(mcap.read_bytes()[:-64])
    recovered = read_report_log(cut)
    assert not recovered.complete_file and len(recovered.topics["/robot/pose"]) > 0


def test_the_reports_config_reader_is_yaml_safe_load(varied):
    """The report reads each log's resolved config with libyaml's parser (report.collect.config_of):
    the same values as ``yaml.safe_load``, for every run of the sweep."""
    from sphere_track.log import read_run
    from sphere_track.report.collect import config_of

    texts = [read_run(m).metadata["run"]["config"] for m in sorted((varied[0] / "varied").glob("*/run.mcap"))]
    assert len(texts) >= 4
    for text in texts:
        assert config_of(text) == yaml.safe_load(text) and "planner" in config_of(text)


def test_add_planner_from_a_user_config_dir_runs_in_the_pool(varied):
    """-cd DIR and --add-planner reach the workers (the search path is rebuilt in each): the
    user's planner ran as the sweep's fifth job, on the pool, and has its row in Table III."""
    out, _ = varied
    m = _metrics(out / "varied" / NAMES[4])
    assert m["complete"] is True and m["planner"] == "my_pursuit"
    assert "| my_pursuit |" in (out / "report" / "tables" / "table3.md").read_text()


def test_resume_skips_the_complete_and_reruns_the_failed(varied):
    """--resume into the sweep of ``varied`` (run on a pool of 2), here on a pool of 1: the one
    job to rerun needs no second worker, whose start (~2.5 s of CPU: a spawned process's imports)
    is all a second one would add; many jobs per worker are test_a_failing_job_...'s."""
    out, _ = varied
    done = out / "varied" / NAMES[0]
    files = [done / n for n in ("metrics.json", "run.mcap", "run.log")]
    before = {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files}
    res = sphere_track("paper", *_user_planner_args(out.parent), "--only", "varied", "--jobs", "1", "--resume",
                       "--out", str(out), SHORT)
    assert res.returncode == 0, res.stderr[-2000:]
    assert {f: (f.stat().st_mtime_ns, f.read_bytes()) for f in files} == before
    assert _metrics(out / "varied" / NAMES[1])["complete"] is True
    assert not (out / "varied" / NAMES[1] / "failed.json").exists()
    s = json.loads((out / "varied" / "sweep.json").read_text())
    assert s["counts"] == {"total": 5, "done": 1, "skipped": 4, "failed": 0}


def test_a_bad_override_exits_2_and_leaves_no_output_dir(tmp_path: Path):
    """The pool starts before the checks (its imports overlap them): a mistake still exits 2 with
    one line, the workers are stopped, and the output dir it made is gone again."""
    out = tmp_path / "p"
    res = sphere_track("paper", "--out", str(out), "planner=nope", timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "unknown planner 'nope'" in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()


# --- Ctrl-C ---------------------------------------------------------------------------------

@pytest.mark.parametrize("sig,jobs", [(signal.SIGINT, 2), (signal.SIGTERM, 1)], ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_stops_the_runs_in_flight_and_exits_130(tmp_path: Path, sig, jobs):
    """Ctrl-C (SIGINT) on a pool of 2: both runs in flight stopped, their logs closed, the rest
    never started, no report. SIGTERM, which `paper` turns into the same interrupt, on a pool of
    1: the same path with one worker's start (~2.5 s of CPU) less."""
    from sphere_track.log import read_run

    out = tmp_path / "p"
    code, stderr = interrupt_once_started(
        # 600 s runs: a job's config now comes from the cache, and a short run could end before the signal
        ["paper", "--only", "varied", "--jobs", str(jobs), "--out", str(out), "trajectory.t_end=600"],
        lambda: bool(list(out.glob("varied/*/run.mcap"))), sig, settle_s=0.5)
    assert code == 130, stderr[-2000:]
    assert "interrupted: partial runs in" in stderr
    stopped = [d for d in (out / "varied").iterdir() if (d / "metrics.json").is_file()]
    assert stopped and all(_metrics(d)["complete"] is False for d in stopped)  # 600 s runs (~8 s each now): none got to the end
    assert all(read_run(d / "run.mcap").complete_file for d in stopped)      # each log closed properly
    assert len([d for d in (out / "varied").iterdir() if (d / ".hydra").is_dir()]) < 4  # the rest never started
    s = json.loads((out / "varied" / "sweep.json").read_text())
    assert s["counts"]["done"] == 0 and s["counts"]["failed"] >= 1
    assert not (out / "report").exists()
