"""The review of `cache --prune`, the daily prune and the library holds: each test is a bug found
(reproduced first, then fixed), in a cache of its own (``root``, checked before any prune), with
real files, real locks and real processes."""

from __future__ import annotations

import fcntl
import os
import shutil
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import casadi as ca
import pytest
from test_cache_prune import DAY_S, backdate, built, entry, root, tiny  # noqa: F401 - root is a fixture

from sphere_track import cache, cache_prune, compiled

KEY = "0123456789abcdef0123"


def test_a_build_that_finishes_while_the_prune_scans_it_is_no_error(root, cli, monkeypatch):
    """A background build ends with ``rm -rf`` of its work folder: between the prune's listing
    of compiled/ and its look into that folder, the folder went (FileNotFoundError, a traceback
    and exit 1, in 224 of 3,000 prunes beside a build loop)."""
    work = root / "compiled" / f".tracking_nlp-{KEY}-k2j3h4"
    entry(work, "tracking_nlp.c")
    old = entry(root, "fonts/subset-fedcba9876543210fedc.bin", days=30)
    real_tree = cache_prune._tree

    def build_finishes_first(path):
        shutil.rmtree(path)  # the compiler's script, at that moment
        return real_tree(path)

    monkeypatch.setattr(cache_prune, "_tree", build_finishes_first)
    code, out, err = cli("cache", "--prune")
    assert code == 0, err
    assert not old.exists() and "removed 1 file " in out


@pytest.mark.timeout(120)
def test_the_listing_is_no_error_while_builds_come_and_go(root, cli):
    """``sphere-track cache`` stat'ed each file it had listed: a build's files gone meanwhile (its
    marker, ``.failed.tmp``, work folder) were a FileNotFoundError traceback, in 10 of 15 listings
    beside a build loop."""
    folder = root / "compiled"
    folder.mkdir(parents=True)
    stop = threading.Event()

    def builds():
        i = 0
        while not stop.is_set():
            work, tmp = folder / f".tracking_nlp-{KEY[:16]}{i % 10:04d}-w{i}", folder / f"x{i % 10}.failed.tmp"
            work.mkdir()
            for n in range(3):
                (work / f"f{n}.c").touch()
            tmp.touch()
            shutil.rmtree(work)
            tmp.unlink()
            i += 1

    churn = threading.Thread(target=builds)
    churn.start()
    try:
        deadline, runs = time.monotonic() + 4, 0
        while time.monotonic() < deadline:
            code, out, err = cli("cache")
            assert code == 0, err
            runs += 1
    finally:
        stop.set()
        churn.join(10)
    assert runs >= 5


def test_the_listing_follows_no_link_out_of_the_cache(root, cli, tmp_path):
    """The listing counted what a link points to (a 4.8 MB file outside the cache, as "1 compiled
    library" of the cache's); the prune, its dry run and the docs never follow a link."""
    outside = tmp_path / "outside"
    big = entry(outside, "deep/big.bin", size=5_000_000, days=0)
    (root / "compiled").mkdir(parents=True)
    (root / "compiled" / f"evil-{KEY}.so").symlink_to(big)
    (root / "fonts").symlink_to(outside, target_is_directory=True)
    mine = entry(root, f"roll-gain-ratio-{KEY}.json", size=10, days=0)
    code, out, _ = cli("cache")
    assert code == 0
    assert f"cache: {root} (1 files, 10 B;" in " ".join(out.split()), out
    assert "compiled librar" not in out and mine.is_file() and big.is_file()


@pytest.mark.parametrize("args", [[], ["--prune"], ["--prune", "--dry-run"], ["--clear"]])
def test_a_cache_path_that_is_a_file_is_one_line_and_exit_2(tmp_path, monkeypatch, cli, args):
    """``$SPHERE_TRACK_CACHE`` naming a file: the listing said "0 files", the prune "removed 0
    files" and ``--clear`` printed a listing and cleared nothing, each with exit 0."""
    path = tmp_path / "notadir"
    path.write_text("a user's file\n")
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(path))
    code, out, err = cli("cache", *args)
    assert code == 2 and out == ""
    assert err.strip() == f"error: the cache {path} is not a folder ($SPHERE_TRACK_CACHE names the cache's folder)"
    assert path.read_text() == "a user's file\n"


def test_a_stamp_in_the_future_does_not_stop_the_daily_prune(root):
    """A ``.last-prune`` dated ahead (a node of a shared cache whose clock was ahead, ``touch -d``)
    read as "pruned within the day" until that date: no daily prune for as long."""
    old = entry(root, f"compiled/old_lib-{KEY}.so", size=1000, days=40)
    stamp = root / cache_prune.DAILY_STAMP
    stamp.touch()
    backdate(stamp, -365)  # next year
    done = cache_prune.daily()
    assert done is not None and not old.exists()
    assert abs(time.time() - stamp.stat().st_mtime) < 60
    assert cache_prune.daily() is None  # and within the day, once more, not


def test_a_daily_prune_running_elsewhere_is_not_run_again_at_once(root):
    """Two processes that compile at once (pool workers, SLURM tasks) both read a stale stamp
    and both pruned (each then counted the other's removals as its own)."""
    old = entry(root, f"fonts/subset-{KEY}.bin", days=40)
    stamp = root / cache_prune.DAILY_STAMP
    stamp.touch()
    backdate(stamp, 3)
    with open(stamp) as other:  # another process's daily prune, midway
        fcntl.flock(other, fcntl.LOCK_EX)
        assert cache_prune.daily() is None
        assert old.is_file()
    assert cache_prune.daily() is not None and not old.exists()


@pytest.mark.timeout(120)
def test_of_processes_that_compile_at_once_one_prunes(root):
    fonts = root / "fonts"
    for i in range(300):
        entry(fonts, f"subset-{i:020x}.bin", days=40)
    script = textwrap.dedent("""
        import sys, time
        from sphere_track import cache_prune
        start = float(sys.argv[1])
        while time.time() < start:
            pass
        done = cache_prune.daily()
        print("skipped" if done is None else done.total(done.removed).files)
    """)
    start = time.time() + 2.0  # both past their imports, then at the same moment
    procs = [subprocess.Popen([sys.executable, "-c", script, repr(start)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "SPHERE_TRACK_CACHE": str(root)}) for _ in range(2)]
    said = sorted(p.communicate(timeout=90)[0].strip() for p in procs)
    assert said == ["300", "skipped"], said
    assert not any(fonts.iterdir())


@pytest.mark.timeout(120)
def test_a_build_marker_from_the_future_does_not_block_the_build(root, cli):
    """A ``.building`` marker dated ahead read as "someone is compiling this" until then: the
    library was never built (every run interpreted) and the prune kept the marker as a build in
    progress."""
    key = cache.key_of("prune_future")
    so = compiled.library_path("prune_future", key)
    so.parent.mkdir(parents=True)
    marker = so.with_suffix(".building")
    marker.touch()
    backdate(marker, -1)  # tomorrow
    code, out, _ = cli("cache", "--prune", "--older-than", "0", "--dry-run")
    assert code == 0 and "build in progress" not in out and "compiled (build files)" in out
    assert compiled.compile_in_background("prune_future", key, lambda: tiny("prune_future")) is True
    deadline = time.monotonic() + 90
    while not so.is_file() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert so.is_file()


FD_LIMIT_SCRIPT = textwrap.dedent("""
    import os, resource, shutil, sys, warnings
    import casadi as ca
    from sphere_track import cache, compiled
    resource.setrlimit(resource.RLIMIT_NOFILE, (64, resource.getrlimit(resource.RLIMIT_NOFILE)[1]))
    x = ca.SX.sym("x", 2)
    gen = lambda: ca.Function("prune_fds", [x], [ca.sin(x)])
    n = int(sys.argv[1])
    first = compiled.load("prune_fds", {"trial": 0}, [], gen)[1]
    paths = [first]
    for i in range(1, n):  # the same function under the keys of n trials: copied, not compiled n times
        key = cache.key_of("prune_fds", {"trial": i}, compiled.source_hash([compiled.__name__]), ca.__version__,
                           compiled.FLAGS, compiled.machine())
        paths.append(compiled.library_path("prune_fds", key))
        shutil.copy(first, paths[-1])
    if sys.argv[2] == "many":
        got = [compiled.load("prune_fds", {"trial": i}, [], lambda: sys.exit("compiled again")) for i in range(n)]
        files = [open(os.devnull) for _ in range(30)]  # a run's logs, sockets, ...
        print(sum(g is not None for g in got), len(cache._held), sum(p.is_file() for p in paths))
    else:  # one descriptor left: the hold takes it, the loader's open finds none
        spare = []
        try:
            while True:
                spare.append(os.open(os.devnull, os.O_RDONLY))
        except OSError:
            os.close(spare.pop())
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            got = compiled.load("prune_fds", {"trial": 1}, [], lambda: sys.exit("compiled again"))
        print(got is None, paths[1].is_file(), [str(w.message).split(";")[0] for w in caught])
""")


def _fd_limited(root: Path, *args: str) -> str:
    proc = subprocess.run([sys.executable, "-c", FD_LIMIT_SCRIPT, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "SPHERE_TRACK_CACHE": str(root), compiled.POLICY_ENV: "wait"})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


@pytest.mark.timeout(150)
def test_a_process_that_loads_more_libraries_than_its_fd_limit_allows_holds_stay_bounded(root):
    """One held descriptor per library, without bound: at ``ulimit -n`` 64, of 80 trials' libraries
    59 loaded, the next found no descriptor to be loaded with and was deleted from the cache as
    "could not be loaded", the other 20 ran interpreted without a word, and the process was at its
    limit. Past ``cache.max_holds()`` a library is marked used, not held."""
    loaded, held, present = map(int, _fd_limited(root, "80", "many").split())
    assert (loaded, present) == (80, 80) and held == 64 // 4


@pytest.mark.timeout(150)
def test_a_library_that_finds_no_descriptor_to_load_with_stays_in_the_cache(root):
    out = _fd_limited(root, "2", "one-left")
    assert out.startswith("True True "), out  # interpreted this time, and the library kept for the next run
    assert "too many open files" in out, out


def test_a_held_library_the_size_bound_would_take_is_said_to_be_held(root, cli):
    """``--max-size 0`` kept a library a living process holds, as it must, but said nothing of it:
    only the age policy's kept libraries were counted as held."""
    fn, so = compiled.load("prune_lru_held", {"test": "prune"}, [], lambda: tiny("prune_lru_held"))
    try:
        code, out, _ = cli("cache", "--prune", "--max-size", "0")
        assert code == 0 and so.is_file()
        assert "1 library held by a running process" in out
    finally:
        cache.release(so)
    code, out, _ = cli("cache", "--prune", "--max-size", "0")
    assert code == 0 and not so.exists() and "held by" not in out


def _in_read_only_cache(root: Path, *args: str) -> subprocess.CompletedProcess:
    """``sphere-track <args>`` on the cache at ``root`` made read-only for the command: a read-only
    bind mount of it (root, whom permissions do not stop), or folders without write permission."""
    exe = str(Path(sys.executable).with_name("sphere-track"))
    env = {**os.environ, "SPHERE_TRACK_CACHE": str(root)}
    if os.geteuid() == 0:
        import shlex

        q = shlex.quote(str(root))
        script = f"mount --bind {q} {q} && mount -o remount,bind,ro {q} && exec {shlex.join([exe, *args])}"
        return subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=120,
                              env=env)
    folders = [root, *(p for p in root.rglob("*") if p.is_dir())]
    for p in folders:
        p.chmod(0o555)
    try:
        return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120, env=env)
    finally:
        for p in folders:
            p.chmod(0o755)


@pytest.mark.timeout(150)
def test_a_cache_the_prune_may_not_change_is_one_line_and_exit_1(root):
    """A read-only cache (a site's, mounted read-only on the nodes; another user's): the first
    unlink's OSError was a traceback, exit 1. Now each entry is tried, the table says what was
    kept, and one line says what could not be removed, exit 1 (the prune did not do what was
    asked); the dry run and the listing, which remove nothing, are exit 0."""
    lib = entry(root, f"compiled/old_lib-{KEY}.so", size=1000, days=40)
    font = entry(root, f"fonts/subset-{KEY}.bin", size=100, days=40)
    proc = _in_read_only_cache(root, "cache", "--prune")
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert proc.stderr.startswith("error: could not remove 2 files the prune would have (")
    assert "kept 2 files (1.1 KB)" in proc.stdout and lib.is_file() and font.is_file()
    for args in (["cache", "--prune", "--dry-run"], ["cache"]):
        proc = _in_read_only_cache(root, *args)
        assert proc.returncode == 0 and "2 files (1.1 KB)" in proc.stdout, proc.stderr


@pytest.mark.timeout(150)
def test_clear_on_a_cache_it_may_not_change_says_so_and_exit_1(root):
    """``cache --clear`` on a read-only cache printed "cleared" and exit 0, every file still there."""
    lib = entry(root, f"compiled/old_lib-{KEY}.so", size=1000, days=0)
    proc = _in_read_only_cache(root, "cache", "--clear")
    assert proc.returncode == 1 and "cleared" not in proc.stdout and lib.is_file()
    assert proc.stderr.startswith(f"error: could not clear {root}: ") and len(proc.stderr.splitlines()) == 1, proc.stderr


def test_a_size_bound_past_what_a_float_holds_is_no_bound_not_a_traceback(root, cli):
    """``--max-size 1e308`` (finite, but not in bytes): an OverflowError traceback."""
    kept = entry(root, f"fonts/subset-{KEY}.bin", days=1)
    code, out, err = cli("cache", "--prune", "--max-size", "1e308")
    assert code == 0 and kept.is_file() and "kept 1 file " in out, err


def test_the_listing_counts_no_build_in_progress_as_a_library(root, cli):
    """The library a build writes into its work folder, before it moves it into place, was listed
    as one more compiled library of that kind."""
    entry(root, f"compiled/tracking_nlp-{KEY}.so", days=0)
    entry(root, f"compiled/.tracking_nlp-fedcba9876543210fedc-k2j3h4/tracking_nlp-fedcba9876543210fedc.so", days=0)
    entry(root, "compiled/tracking_nlp-fedcba9876543210fedc.building", size=0, days=0)
    code, out, _ = cli("cache")
    assert code == 0 and "tracking_nlp: 1 compiled library" in out and "1 being compiled now" in out, out


def test_a_library_found_held_counts_as_used_now(root, cli):
    """A process that loaded a library 30 days ago and still runs (a long training run) holds it:
    the prune kept it, but left its last use at 30 days ago, and the first prune after that
    process ended removed what it had used until a moment before."""
    fn, so = compiled.load("prune_long_run", {"test": "prune"}, [], lambda: tiny("prune_long_run"))
    backdate(so, 30)
    built_ns = so.stat().st_mtime_ns
    try:
        code, out, _ = cli("cache", "--prune")
        assert code == 0 and "1 library held by a running process" in out
    finally:
        cache.release(so)  # that process ends
    st = so.stat()
    assert time.time() - st.st_atime < 60 and st.st_mtime_ns == built_ns  # used now, build time kept
    code, out, _ = cli("cache", "--prune")
    assert code == 0 and so.is_file()


def test_listing_the_cache_is_no_use_of_a_failed_builds_record(root, cli):
    """The listing reads each ``.failed`` to show its first line: on a relatime mount that read set
    the record's access time, so a month-old record was "used now": the listing kept it from every
    prune, and its own "not used in 14 days" line left it out."""
    failed = entry(root, f"compiled/sphere_rhs-{KEY}.failed", days=30)
    failed.write_text("gcc: error: boom\n")
    backdate(failed, 30)
    atime = failed.stat().st_atime_ns
    code, out, _ = cli("cache")
    assert code == 0 and "failed: " in out and "gcc: error: boom" in out
    assert "not used in 14 days: 1 file (17 B)" in out and failed.stat().st_atime_ns == atime
    code, out, _ = cli("cache", "--prune")
    assert code == 0 and not failed.exists()


def test_the_listing_takes_a_dead_builds_leftovers_for_neither_a_build_nor_two_weeks_unused(root, cli):
    """A build whose compiler died two hours ago left its marker, and a failed foreground build
    its lock: the listing said "1 being compiled now" (any marker) and "not used in 14 days: 2
    files" (the prune's leftovers, which go whatever their age), and `--prune` "removed 2 files
    not used in 14 days": three wrong statements about files two and three hours old."""
    entry(root, f"compiled/tracking_nlp-{KEY}.building", size=0, days=2 / 24)
    entry(root, f"compiled/sphere_rhs-{KEY}.lock", size=0, days=3 / 24)
    entry(root, f"compiled/pendulum_smc-{KEY}.so", days=0)
    code, out, _ = cli("cache")
    assert code == 0 and "being compiled" not in out, out
    assert "not used in 14 days or left by builds that died (2 files): 2 files (0 B)" in out, out
    entry(root, "fonts/subset-fedcba9876543210fedc.bin", size=10, days=30)
    code, out, _ = cli("cache", "--prune")
    assert code == 0, out
    assert "removed 3 files (10 B) not used in 14 days or left by builds that died (2 files)" in out, out
    assert [p.name for p in (root / "compiled").iterdir()] == [f"pendulum_smc-{KEY}.so"]
    entry(root, f"compiled/tracking_nlp-{KEY}.building", size=0, days=0)  # a build in progress: said so
    code, out, _ = cli("cache")
    assert code == 0 and "1 being compiled now" in out and "not used" not in out, out


def test_a_dead_builds_marker_that_was_read_is_no_build_in_progress(root, cli):
    """Two rules for "this build is under way": compiled.py took a marker's write time, the prune
    the later of its write and access times. A dead build's marker that something read (``cat``, a
    backup; relatime sets the access time) was stale to the builder, which built again, and live
    to the prune, which kept it and its work folder and had the listing say "1 being compiled now"."""
    marker = entry(root, f"compiled/tracking_nlp-{KEY}.building", size=0, days=1 / 24)
    work = root / "compiled" / f".tracking_nlp-{KEY}-k2j3h4"
    entry(work, "tracking_nlp.c", days=1 / 24)
    backdate(work, 1 / 24)
    os.utime(marker, (time.time(), marker.stat().st_mtime))  # read just now
    assert not compiled.build_under_way(marker.stat().st_mtime, time.time())  # the builder's view
    code, out, _ = cli("cache")
    assert code == 0 and "being compiled" not in out, out
    code, out, _ = cli("cache", "--prune")
    assert code == 0 and not marker.exists() and not work.exists(), out
