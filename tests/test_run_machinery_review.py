"""Bugs found reviewing the machinery that runs many runs (the pool, the compiled-solver cache,
the bench), each reproduced first; every test here failed on the code before its fix.

Small problems only: a horizon of 3 and 1 s runs, so a compile takes a second or two."""

from __future__ import annotations

import os
import signal
import textwrap
import struct
import time
import warnings
from pathlib import Path

import pytest

from sphere_track import compiled
from sphere_track.compose import compose, to_plain

from test_compiled import fresh_cache  # noqa: F401 - an empty cache of the test's own (the fixture alone)

SMALL = ["planner.horizon=3", "trajectory.t_end=1", "progress=false", "log_mcap=false"]


def small_compose(overrides: list[str]) -> dict:
    return to_plain(compose([*overrides, *SMALL]))


def _wait_for_background_builds(cache: Path, timeout_s: float = 120.0) -> None:
    """A test that started background compiles lets them finish before its tmp dir goes."""
    t0 = time.monotonic()
    while any((cache / "compiled").glob("*.building")) and time.monotonic() - t0 < timeout_s:
        time.sleep(0.2)


# --- the bench timed the interpreter on a cold cache and called it the compiled default ---------
#
# Reproduced: `SPHERE_TRACK_CACHE=<empty> sphere-track bench --quick` printed VAN-MPC at p50 12.7 ms
# (cpu 2.57 ms), do-mpc speedup 5.6x; the same command again, cache warm: 0.554 ms (cpu 0.549 ms),
# 25.3x. bench.json said nothing of it: under the default policy every planner it built on a miss
# ran interpreted while its library compiled in the background (on the other core).


@pytest.mark.timeout(300)
def test_a_bench_measurement_on_a_cold_cache_times_the_compiled_solver(fresh_cache, monkeypatch):
    from sphere_track.bench import runner

    monkeypatch.setenv(compiled.POLICY_ENV, "background")  # the user's default
    try:
        r = runner.planner_steps(small_compose, "mpc", [])
        assert not list((fresh_cache / "compiled").glob("*.building"))     # not left to the background
    finally:
        _wait_for_background_builds(fresh_cache)
    assert list((fresh_cache / "compiled").glob("tracking_nlp-*.so"))  # compiled before the timing
    assert r["compiled_missing"] == []                      # nothing ran interpreted
    assert os.environ[compiled.POLICY_ENV] == "background"  # the user's policy is back afterwards


@pytest.mark.timeout(120)
def test_a_bench_measurement_that_ran_interpreted_says_so(fresh_cache, monkeypatch):
    from sphere_track.bench import runner

    monkeypatch.setenv(compiled.POLICY_ENV, "off")  # the user's choice: kept, and reported
    r = runner.planner_steps(small_compose, "mpc", [])
    assert {"tracking_nlp", "bottom_controllers", "sphere_rhs"} <= set(r["compiled_missing"])
    assert not (fresh_cache / "compiled").exists() or not list((fresh_cache / "compiled").glob("*.so"))


def test_the_warm_command_line_run_compiles_first_or_says_it_ran_interpreted(fresh_cache, monkeypatch):
    """bench's warm `sphere-track run` was labelled warm whatever the cache held: under
    $SPHERE_TRACK_COMPILE=off on a cache without the run's libraries every timed run was the
    interpreter's, and bench.json and its summary said nothing of it (found reviewing, session 9)."""
    from sphere_track.bench import runner

    timed = []
    monkeypatch.setattr(runner, "one_run_cli", lambda extra, cold, repeats: timed.append(extra) or {"wall_s": 1.0})
    monkeypatch.setenv(compiled.POLICY_ENV, "off")
    r = runner.one_run_warm(small_compose, [])
    assert timed == [[]] and {"tracking_nlp", "bottom_controllers", "sphere_rhs"} <= set(r["compiled_missing"])
    assert not list((fresh_cache / "compiled").glob("*.so"))  # off: nothing compiled behind the user's back


# --- a Ctrl-C between two of the pool's waits left the runs in flight to be killed ----------------
#
# Reproduced (a script: a pool of 2, a quick task and one that stops on SIGTERM, SIGINT sent while
# the parent ran its on_done callback): "KeyboardInterrupt escaped pool.run after 0.7 s", then
# "close took 10.02 s" and the stoppable task was killed, never told to stop. In `paper` that
# task is a run: killed mid-run, run.mcap unfinished and no metrics.json, where a Ctrl-C that
# lands in the wait stops it cleanly. Only the wait was guarded; receiving a result, on_done and
# a replacement worker's start were not.

_STOP: list[int] = []


def _stop_on_term() -> None:
    signal.signal(signal.SIGTERM, lambda *_: _STOP.append(1))


def _quick(x: int) -> int:
    time.sleep(0.3)
    return x


def _until_stopped(limit_s: float) -> str:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        if _STOP:
            return "stopped"
        time.sleep(0.05)
    return "ran to its end"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_an_interrupt_during_the_pools_bookkeeping_stops_the_tasks_in_flight(sig):
    from sphere_track.cli import pool as P

    # `paper` makes SIGTERM (a batch system's stop) mean what Ctrl-C does
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)
    try:
        def on_done(i: int, o) -> None:
            if i == 0:  # the signal arrives while the parent is in the caller's callback
                os.kill(os.getpid(), sig)
                time.sleep(0.2)

        t0 = time.monotonic()
        with P.WorkerPool(2, init=_stop_on_term) as pool:
            try:
                out = pool.run([(_quick, (0,)), (_until_stopped, (30.0,))], on_done=on_done)
            except KeyboardInterrupt:
                pytest.fail("the interrupt escaped pool.run without stopping the task in flight")
            assert pool.interrupted
            assert [(o.status, o.value) for o in out] == [(P.OK, 0), (P.OK, "stopped")]
        assert time.monotonic() - t0 < 15  # close did not wait for a worker to be killed
        # the handlers are the caller's again
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.getsignal(signal.SIGTERM) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGTERM, previous)


# --- two processor types sharing one cache removed each other's libraries -------------------------
#
# Reproduced (a script, two processes on one cache dir: the first installs a library for a key
# and rewrites its ELF machine field to aarch64, as an aarch64 node's build of the same key is;
# the second is this x86_64 node): "this node: interpreted | ... could not be loaded and was
# removed; the next run rebuilds it", "the other node's library: DELETED"; the next run here
# built an x86_64 one at that key, which the other node then removes in turn. The key held no
# machine type, so a cluster whose partitions of two processor types share $HOME/.cache ran
# interpreted every other run on both.

_TOY = """
import casadi as ca
from sphere_track import compiled
x = ca.SX.sym("x", 2)
def toy():
    return ca.Function("review_toy", [x], [ca.sin(x) * 2])
"""


def _toy():
    import casadi as ca

    x = ca.SX.sym("x", 2)
    return ca.Function("review_toy", [x], [ca.sin(x) * 2])


@pytest.mark.timeout(120)
def test_a_library_built_for_another_processor_in_a_shared_cache_is_left_alone(fresh_cache, monkeypatch):
    import subprocess
    import sys

    monkeypatch.setenv(compiled.POLICY_ENV, "wait")
    # the other node, in a process of its own (a library once loaded here would be found again by path)
    other = _TOY + textwrap.dedent("""
        import os, platform, struct
        platform.machine = lambda: "aarch64"
        fn, so = compiled.load("review_toy", {"k": 1}, [], toy)
        b = bytearray(so.read_bytes())
        struct.pack_into("<H", b, 18, 183)  # e_machine: EM_AARCH64, what that node's gcc makes
        tmp = so.with_name("other.tmp")
        tmp.write_bytes(bytes(b))
        os.replace(tmp, so)
        print(so)
    """)
    proc = subprocess.run([sys.executable, "-c", other], capture_output=True, text=True, timeout=100, env=os.environ)
    assert proc.returncode == 0, proc.stderr
    theirs = Path(proc.stdout.strip().splitlines()[-1])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no "could not be loaded and was removed"
        got = compiled.load("review_toy", {"k": 1}, [], _toy)
    assert got is not None and got[1] != theirs  # this node's own library, compiled
    assert theirs.is_file() and struct.unpack_from("<H", theirs.read_bytes(), 18)[0] == 183  # theirs kept


def _ignoring_stop(limit_s: float) -> str:
    time.sleep(limit_s)  # a task that does not stop when told (SIGTERM is ignored below)
    return "ran to its end"


def _ignore_term() -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


@pytest.mark.timeout(60)
def test_a_second_interrupt_during_the_bookkeeping_kills_the_tasks_in_flight_at_once():
    from sphere_track.cli import pool as P

    def on_done(i: int, o) -> None:
        if i == 0:  # two Ctrl-Cs while the parent is in the caller's callback
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)

    t0 = time.monotonic()
    with P.WorkerPool(2, init=_ignore_term) as pool:
        try:
            out = pool.run([(_quick, (0,)), (_ignoring_stop, (30.0,)), (_quick, (2,))], on_done=on_done)
        except KeyboardInterrupt:
            pytest.fail("the interrupt escaped pool.run")
        assert pool.interrupted
        assert [o.status for o in out] == [P.OK, P.LOST, P.CANCELLED]
        assert "second interrupt" in out[1].value
    assert time.monotonic() - t0 < 15


# --- a pool worker's later tasks logged into the last job's run.log ------------------------------
#
# Reproduced: `paper --only varied --jobs 2 trajectory.t_end=2`, then
# varied/2_anmpc_large_varied_gerono_none_s0/run.log: its metrics line at 10:02:26, then 318 lines of
# "[fontTools.subset][INFO] - ... pruned" from 10:02:28 on, the report's figures rendered by the
# same worker (1_anmpc_small: 162 such lines). Hydra's run_job gives the root logger a file
# handler on the job's run.log and leaves it there; a launcher's job process ends, a pool worker
# runs on. The same handler appended to the run.log of a job that --resume skipped.


def _log_info(message: str) -> None:
    import logging

    logging.getLogger("sphere_track.review").info(message)


@pytest.mark.timeout(120)
def test_what_a_pool_worker_logs_after_a_job_stays_out_of_the_jobs_run_log(tmp_path, monkeypatch):
    from hydra.core.global_hydra import GlobalHydra

    from sphere_track.cli import pool as P
    from sphere_track.cli import pool_jobs as PJ

    GlobalHydra.instance().clear()
    PJ._HYDRA.clear()
    try:
        spec = PJ.prepare_sweep("varied", ["experiment=varied", "seed=0", "trajectory.t_end=1"], tmp_path / "varied")
    finally:
        GlobalHydra.instance().clear()  # as `paper` leaves it: the workers compose for themselves
        PJ._HYDRA.clear()
    with P.WorkerPool(1, env={"SPHERE_TRACK_NO_PROGRESS": "1"}) as pool:
        out = pool.run([(PJ.run_hydra_job, (spec.master, (), 0, spec.jobs[0])),
                        (_log_info, ("a record of the worker's next task",))])
    assert [o.status for o in out] == [P.OK, P.OK], out
    assert out[0].value["status"] == "COMPLETED", out[0].value
    text = (Path(out[0].value["run_dir"]) / "run.log").read_text()
    assert "metrics:" in text                                   # the job's own records are there
    assert "a record of the worker's next task" not in text      # and nothing after it


# --- a background compile killed by a signal was recorded as failed, for good ----------------------
#
# Reproduced (a script, a toy function, $CC a compiler that is SIGKILLed as by the OOM killer):
# run 1 interpreted, leaving toy_fail-<key>.failed; runs 2 and 3, memory back and gcc the compiler:
# "an earlier compile of toy_fail failed (...failed): Killed", interpreted, never compiled again
# until the user clears the cache.


def _toy_fail():
    import casadi as ca

    x = ca.SX.sym("x", 2)
    return ca.Function("review_killed", [x], [ca.cos(x)])


def _background_build_with(compiler_script: str, key: int, tmp_path: Path, monkeypatch) -> None:
    """A background build of the toy with ``$CC`` a shell script of this body; returns once it is over."""
    cc = tmp_path / f"cc-{key}"
    cc.write_text("#!/bin/sh\n" + compiler_script)
    cc.chmod(0o755)
    monkeypatch.setenv(compiled.POLICY_ENV, "background")
    monkeypatch.setenv("CC", str(cc))
    assert compiled.load("review_killed", {"k": key}, [], _toy_fail) is None  # interpreted, compiling meanwhile
    _wait_for_background_builds(Path(os.environ["SPHERE_TRACK_CACHE"]))


@pytest.mark.timeout(120)
def test_a_background_compile_killed_by_a_signal_is_tried_again(fresh_cache, tmp_path, monkeypatch):
    _background_build_with("kill -9 $$\n", 1, tmp_path, monkeypatch)  # as the OOM killer does it
    assert not list((fresh_cache / "compiled").glob("*.failed"))  # a killed compiler is no verdict on the code
    monkeypatch.delenv("CC")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no "an earlier compile ... failed"
        assert compiled.load("review_killed", {"k": 1}, [], _toy_fail) is None  # a new build started
    _wait_for_background_builds(fresh_cache)
    got = compiled.load("review_killed", {"k": 1}, [], _toy_fail)
    assert got is not None and got[1].is_file()


@pytest.mark.timeout(60)
def test_a_background_compile_on_a_full_disk_is_tried_again(fresh_cache, tmp_path, monkeypatch):
    # gcc exits 1 on a full disk: no verdict on the code either (it was recorded, never retried)
    _background_build_with("echo 'cc1: fatal error: out.o: No space left on device' >&2\nexit 1\n", 3,
                           tmp_path, monkeypatch)
    assert not list((fresh_cache / "compiled").glob("*.failed"))


@pytest.mark.timeout(60)
def test_a_background_compile_that_fails_on_the_code_is_still_recorded(fresh_cache, tmp_path, monkeypatch):
    _background_build_with("echo 'error: the code does not compile' >&2\nexit 1\n", 2, tmp_path, monkeypatch)
    (failed,) = (fresh_cache / "compiled").glob("*.failed")
    assert "the code does not compile" in failed.read_text()
