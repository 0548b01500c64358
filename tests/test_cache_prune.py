"""`sphere-track cache --prune`: what no run has used for a while goes, what is in use stays.

Every test works in a cache of its own (``$SPHERE_TRACK_CACHE`` under tmp_path, checked before any
prune), with real files: libraries compiled by sphere_track.compiled from a tiny CasADi function,
a run that loads one in a process of its own, builds in progress in the foreground (a thread held
inside its compile lock) and in the background (a detached compiler made slow)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import casadi as ca
import pytest

from sphere_track import cache, compiled

DAY_S = 86400.0


@pytest.fixture
def root(tmp_path, monkeypatch) -> Path:
    """An empty cache of this test's own: nothing here may reach the machine's real cache."""
    path = tmp_path / "cache"
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(path))
    monkeypatch.setenv(compiled.POLICY_ENV, "wait")
    monkeypatch.setattr(compiled, "_warned", set())
    assert cache.cache_dir() == path and tmp_path in path.parents
    return path


def tiny(name: str) -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function(name, [x], [ca.sin(x) * ca.sumsqr(x)])


def backdate(path: Path, days: float) -> None:
    """As if ``path`` had been written, and last used, ``days`` ago."""
    t = time.time() - days * DAY_S
    os.utime(path, (t, t), follow_symlinks=False)


def backdate_tree(folder: Path, days: float) -> None:
    """A build's work folder and all in it as if written ``days`` ago (a compile that long)."""
    for p in folder.rglob("*"):
        backdate(p, days)
    backdate(folder, days)


def built(name: str) -> Path:
    """A library compiled into the cache by a process that is gone: built and not held (this
    process lets go of what ``load`` holds), last used 30 days ago."""
    got = compiled.load(name, {"test": "prune"}, [], lambda: tiny(name))
    assert got is not None
    so = got[1]
    cache.release(so)
    backdate(so, 30)
    return so


def entry(root: Path, rel: str, size: int = 100, days: float = 30) -> Path:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"x" * size)
    backdate(path, days)
    return path


def tree(root: Path) -> list[tuple]:
    """Every path under ``root`` (links not followed); a file's with its size and times (a folder's
    access time is set by any listing of it)."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        out += [(os.path.relpath(os.path.join(dirpath, name), root),) for name in dirnames]
        for name in filenames:
            st = os.lstat(os.path.join(dirpath, name))
            out.append((os.path.relpath(os.path.join(dirpath, name), root), st.st_size, st.st_mtime_ns, st.st_atime_ns))
    return sorted(out)


@pytest.mark.timeout(120)
def test_an_old_unused_library_goes_with_its_lock_and_a_fresh_one_stays(root, cli):
    old = built("prune_old")
    fresh = entry(root, "compiled/prune_new-0123456789abcdef0123.so", size=1000, days=1)
    assert old.with_suffix(".lock").is_file()  # compiled.build_library's
    code, out, err = cli("cache", "--prune")
    assert code == 0, err
    assert not old.exists() and not old.with_suffix(".lock").exists() and fresh.is_file()
    assert "removed 2 files" in out and "not used in 14 days" in out and "kept 1 file " in out
    row = next(line for line in out.splitlines() if "compiled/prune_old" in line)
    assert row.split()[1] == "1", out  # one library of that kind removed


@pytest.mark.timeout(180)
def test_a_library_a_run_loaded_marks_itself_used_and_is_kept(root, cli):
    used, unused = built("prune_used"), built("prune_unused")
    build_time = used.stat().st_mtime_ns
    # a run, in a process of its own that has ended (its hold on the library went with it)
    script = ("import sys\nfrom sphere_track import cache, compiled\n"
              "got = compiled.load('prune_used', {'test': 'prune'}, [], lambda: sys.exit('built again'))\n"
              "print(got[1], sorted(cache._held))\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "SPHERE_TRACK_CACHE": str(root), compiled.POLICY_ENV: "wait"})
    assert proc.returncode == 0 and proc.stdout.split(None, 1) == [str(used), f"{[str(used)]}\n"], proc.stderr
    st = used.stat()  # loaded, not rebuilt, and held (hold marks: test_holding_or_marking_...)
    assert st.st_mtime_ns == build_time and time.time() - st.st_atime < 60  # used now, build time kept
    code, out, err = cli("cache", "--prune", "--older-than", "7")
    assert code == 0, err
    assert used.is_file() and not unused.exists()


@pytest.mark.timeout(120)
def test_a_library_a_living_process_holds_is_kept_at_any_age(root, cli):
    fn, so = compiled.load("prune_held", {"test": "prune"}, [], lambda: tiny("prune_held"))
    backdate(so, 30)  # loaded a month ago by a process still running
    code, out, _ = cli("cache", "--prune", "--older-than", "0")
    assert code == 0 and so.is_file() and "1 library held by a running process" in out
    assert float(fn(ca.DM([1.0, 2.0]))[0]) == pytest.approx(float(tiny("x")(ca.DM([1.0, 2.0]))[0]))
    cache.release(so)  # that process has ended
    code, out, _ = cli("cache", "--prune", "--older-than", "0")
    assert code == 0 and not so.exists()


@pytest.mark.timeout(120)
def test_a_foreground_build_in_progress_is_kept(root, cli):
    go, inside = threading.Event(), threading.Event()

    def generate():
        inside.set()  # within the compile lock and the build's work folder
        assert go.wait(60)
        return tiny("prune_fg")

    worker = threading.Thread(target=lambda: compiled.build_library("prune_fg", "00112233445566778899", generate))
    worker.start()
    try:
        assert inside.wait(60)
        work = [p for p in (root / "compiled").iterdir() if p.is_dir()]
        assert len(work) == 1
        backdate_tree(work[0], 1)
        backdate(root / "compiled" / "prune_fg-00112233445566778899.lock", 1)
        code, out, _ = cli("cache", "--prune", "--older-than", "0")
        assert code == 0 and work[0].is_dir() and "1 build in progress" in out
        assert (root / "compiled" / "prune_fg-00112233445566778899.lock").is_file()
    finally:
        go.set()
        worker.join(60)
    assert (root / "compiled" / "prune_fg-00112233445566778899.so").is_file()


@pytest.mark.timeout(120)
def test_a_background_build_in_progress_is_kept_and_a_dead_ones_leftovers_go(root, cli, tmp_path, monkeypatch):
    slow = tmp_path / "slowcc"
    slow.write_text(f"#!/bin/sh\nsleep 3\nexec {compiled.compiler()} \"$@\"\n")
    slow.chmod(0o755)
    monkeypatch.setenv("CC", str(slow))
    monkeypatch.setenv(compiled.POLICY_ENV, "background")
    assert compiled.load("prune_bg", {"test": "prune"}, [], lambda: tiny("prune_bg")) is None
    folder = root / "compiled"
    marker, = folder.glob("prune_bg-*.building")
    work, = (p for p in folder.iterdir() if p.is_dir())
    backdate_tree(work, 1)
    # a build whose compiler died an hour ago: its marker and work folder are leftovers
    dead = entry(root, "compiled/prune_dead-0123456789abcdef0123.building", size=0, days=1 / 24)
    dead_work = folder / ".prune_dead-0123456789abcdef0123-k2j3h4"
    dead_work.mkdir()
    entry(root, f"compiled/{dead_work.name}/prune_dead.c", days=1 / 24)
    backdate(dead_work, 1 / 24)
    code, out, _ = cli("cache", "--prune", "--older-than", "0")
    assert code == 0 and marker.is_file() and work.is_dir()
    assert not dead.exists() and not dead_work.exists()
    deadline = time.monotonic() + 90
    while (marker.exists() or not list(folder.glob("prune_bg-*.so"))) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert list(folder.glob("prune_bg-*.so")) and not work.exists()  # the build landed undisturbed


def test_no_link_is_followed_out_of_the_cache(root, cli, tmp_path):
    outside = tmp_path / "outside"
    lib = entry(outside, "lib.so", days=30)
    font = entry(outside, "fonts/subset-0123456789abcdef0123.bin", days=30)
    secret = entry(outside, "secret.txt", days=30)
    (root / "compiled").mkdir(parents=True)
    (root / "compiled" / "evil-0123456789abcdef0123.so").symlink_to(lib)
    (root / "fonts").symlink_to(outside / "fonts", target_is_directory=True)
    work = root / "compiled" / ".gone-0123456789abcdef0123-abcd"  # a dead build's folder holding a link
    work.mkdir()
    (work / "link").symlink_to(secret)
    backdate(work / "link", 1)
    backdate(work, 1)
    mine = entry(root, "config/composed-0123456789abcdef0123", days=30)
    for link in (root / "compiled" / "evil-0123456789abcdef0123.so", root / "fonts"):
        backdate(link, 30)
    code, out, _ = cli("cache", "--prune", "--older-than", "0")
    assert code == 0
    assert lib.is_file() and font.is_file() and secret.is_file()  # outside: untouched
    assert (root / "compiled" / "evil-0123456789abcdef0123.so").is_symlink() and (root / "fonts").is_symlink()
    assert not work.exists() and not mine.exists()  # the cache's own entries go
    assert "2 symbolic links, not followed" in out


def test_a_cache_folder_that_is_a_link_is_pruned_where_it_points(tmp_path, monkeypatch, cli):
    real = tmp_path / "real"
    old = entry(real, "fonts/subset-0123456789abcdef0123.bin", days=30)
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "link"))
    code, out, _ = cli("cache", "--prune")
    assert code == 0 and not old.exists() and (tmp_path / "link").is_symlink()


def test_clear_empties_a_cache_folder_that_is_a_link_and_keeps_the_link(tmp_path, monkeypatch, cli):
    real = tmp_path / "real"
    entry(real, "fonts/subset-0123456789abcdef0123.bin", days=0)
    entry(real, "roll-gain-ratio-0123456789abcdef0123.json", days=0)
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    monkeypatch.setenv("SPHERE_TRACK_CACHE", str(tmp_path / "link"))
    code, out, _ = cli("cache", "--clear")
    assert code == 0 and "cleared" in out
    assert (tmp_path / "link").is_symlink() and real.is_dir() and list(real.iterdir()) == []


def test_dry_run_removes_nothing_and_says_what_prune_then_removes(root, cli):
    entry(root, "compiled/tracking_nlp-0123456789abcdef0123.so", size=5000)
    entry(root, "compiled/tracking_nlp-0123456789abcdef0123.lock", size=0)
    entry(root, "fonts/subset-0123456789abcdef0123.bin", size=3000)
    entry(root, "config/composed-0123456789abcdef0123", size=2000)
    entry(root, "roll-gain-ratio-0123456789abcdef0123.json", size=10)
    entry(root, "fonts/subset-fedcba9876543210fedc.bin", size=3000, days=1)
    before = tree(root)
    code, out, _ = cli("cache", "--prune", "--dry-run")
    assert code == 0 and tree(root) == before
    assert "would remove 5 files (9.8 KB)" in out and "kept 1 file (2.9 KB)" in out
    code, out, _ = cli("cache")  # the listing says so too
    assert code == 0 and tree(root) == before
    assert "not used in 14 days: 5 files (9.8 KB); `sphere-track cache --prune` removes them" in out
    code, out, _ = cli("cache", "--prune")
    assert code == 0 and "removed 5 files (9.8 KB)" in out
    assert [p[0] for p in tree(root) if len(p) > 1] == ["fonts/subset-fedcba9876543210fedc.bin"]


def test_max_size_removes_the_least_recently_used_first(root, cli):
    mb = 1024 * 1024
    oldest = entry(root, "fonts/subset-0000000000000000aaaa.bin", size=mb, days=3)
    older = entry(root, "fonts/subset-0000000000000000bbbb.bin", size=mb, days=2)
    newest = entry(root, "fonts/subset-0000000000000000cccc.bin", size=mb, days=1)
    code, out, _ = cli("cache", "--prune", "--max-size", "1.5")
    assert code == 0 and not oldest.exists() and not older.exists() and newest.is_file()
    assert "beyond 1.5 MB" in out


def test_holding_or_marking_sets_the_access_time_only_once_per_process(root):
    """Without reading the file: what a read adds depends on the mount (relatime adds one a day,
    noatime none), the mark does not."""
    lib, value = entry(root, "compiled/prune_mark-0123456789abcdef0123.so"), entry(root, "prune-probe-0123456789abcdef0123.json")
    built_ns = {p: p.stat().st_mtime_ns for p in (lib, value)}
    assert cache.hold(lib)
    cache.mark_used(value)
    for p in (lib, value):
        st = p.stat()
        assert time.time() - st.st_atime < 60 and st.st_mtime_ns == built_ns[p]
    backdate(lib, 30)
    backdate(value, 30)
    assert cache.hold(lib)
    cache.mark_used(value)
    assert all(time.time() - p.stat().st_atime > 29 * DAY_S for p in (lib, value))  # once per process
    cache.release(lib)


def test_a_value_read_from_the_cache_is_marked_used(root, cli):
    key = cache.key_of("prune-test")
    assert cache.cached_json("prune-probe", key, lambda: 1.5) == 1.5
    path = root / f"prune-probe-{key}.json"
    backdate(path, 30)
    assert cache.cached_json("prune-probe", key, lambda: pytest.fail("recomputed")) == 1.5
    assert str(path) in cache._marked  # the mark of the test above
    code, _, _ = cli("cache", "--prune")
    assert code == 0 and path.is_file()


def test_the_config_caches_entries_read_are_marked_used(root, cli, monkeypatch):
    """A composed config, its passed check and the YAML parses a new compose reads, read back by a
    later command, count as used: left unmarked, a noatime mount would prune what every command
    reads."""
    from sphere_track import yaml_memo
    from sphere_track.compose import compose, validate_composed

    monkeypatch.setattr(cache, "_marked", set())
    monkeypatch.setattr(yaml_memo, "_YAML", {})  # this process's parses: none yet, so each is written
    validate_composed(compose(["planner=mpc", "seed=3"], cached=True), cached=True)  # written now
    entries = {p: p.name.split("-")[0] for p in (root / "config").iterdir()}
    assert {"composed", "checked", "yaml"} <= set(entries.values()), entries
    for p in entries:
        backdate(p, 30)
    monkeypatch.setattr(cache, "_marked", set())  # as a later process: nothing marked, no parse in memory
    monkeypatch.setattr(yaml_memo, "_YAML", {})
    validate_composed(compose(["planner=mpc", "seed=3"], cached=True), cached=True)  # its compose and check
    compose(["planner=mpc", "terrain=flat"], cached=True)  # a new combination: the parses of its files
    used = {p for p in entries if str(p) in cache._marked}  # marked by this code, whatever the mount adds
    assert {entries[p] for p in used} == {"composed", "checked", "yaml"}, used
    assert len(used) < len(entries)  # terrain=grass's parse was not read again
    assert all(time.time() - p.stat().st_atime < 60 for p in used)
    code, _, _ = cli("cache", "--prune")
    assert code == 0 and all(p.is_file() for p in used)


@pytest.mark.parametrize("args, message", [
    (["--prune", "--older-than", "-1"], "--older-than must be a number of days >= 0 (got -1)"),
    (["--prune", "--older-than", "nan"], "--older-than must be a number of days >= 0 (got nan)"),
    (["--prune", "--max-size", "-5"], "--max-size must be a number of MB >= 0 (got -5)"),
    (["--older-than", "3"], "--older-than is an option of --prune"),
    (["--dry-run"], "--dry-run is an option of --prune"),
    (["--prune", "--clear"], "--clear and --prune: one at a time"),
])
def test_bad_input_is_one_line_and_exit_2_and_removes_nothing(root, cli, args, message):
    old = entry(root, "fonts/subset-0123456789abcdef0123.bin")
    code, out, err = cli("cache", *args)
    assert code == 2 and out == "" and err.strip() == f"error: {message}"
    assert old.is_file()


@pytest.mark.timeout(120)
def test_a_loader_that_meets_a_prune_removing_its_library_builds_it_again(root):
    """The prune's moment on a library (taken exclusively, unlinked, let go) while a run loads it:
    the run waits that moment, sees the library gone, and compiles it again (policy ``wait``)."""
    import fcntl

    so = built("prune_race")  # written "30 days ago"
    fd = os.open(so, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)  # the prune, midway

    def finish():
        time.sleep(0.3)
        os.unlink(so)
        os.close(fd)

    pruner = threading.Thread(target=finish)
    pruner.start()
    got = compiled.load("prune_race", {"test": "prune"}, [], lambda: tiny("prune_race"))
    pruner.join(10)
    # built again (its mtime now: the inode number of the one unlinked may be handed out again)
    assert got is not None and got[1] == so and time.time() - so.stat().st_mtime < 60
    assert float(got[0](ca.DM([1.0, 2.0]))[0]) == pytest.approx(float(tiny("x")(ca.DM([1.0, 2.0]))[0]))
    cache.release(so)


def test_a_prune_stopped_midway_holds_a_loader_up_for_a_bounded_time(root, monkeypatch):
    import fcntl

    lib = entry(root, "compiled/prune_stuck-0123456789abcdef0123.so")
    fd = os.open(lib, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX)  # a prune stopped (SIGSTOP) with the library taken
    monkeypatch.setattr(cache, "HOLD_WAIT_S", 0.2)
    t0 = time.monotonic()
    try:
        assert cache.hold(lib) is False  # not held: the caller looks it up again, or interprets
    finally:
        os.close(fd)
    assert 0.2 <= time.monotonic() - t0 < 5
    assert cache.hold(lib) is True
    cache.release(lib)


def test_a_folder_outside_compiled_is_an_entry_of_its_age_not_a_build_leftover(root, cli):
    recent, old = root / "fonts" / "recent", root / "fonts" / "old"
    entry(recent, "a.bin", days=1)
    entry(old, "a.bin", days=30)
    backdate(recent, 1)
    backdate(old, 30)
    code, _, _ = cli("cache", "--prune")
    assert code == 0 and (recent / "a.bin").is_file() and not old.exists()


@pytest.mark.timeout(120)
def test_a_compile_prunes_what_no_run_used_for_two_weeks_once_a_day(root):
    """Nothing pruned unless a user ran `cache --prune`: every code edit's new keys left the old
    libraries for good (2,518 files, 115 MB here). A process about to compile runs the default
    prune, at most once a day."""
    from sphere_track import cache_prune

    old = entry(root, "compiled/prune_gone-0123456789abcdef0123.so", size=1000, days=30)
    recent = entry(root, "compiled/prune_kept-0123456789abcdef0123.so", size=1000, days=3)
    first = compiled.load("prune_daily", {"test": "prune"}, [], lambda: tiny("prune_daily"))
    assert first is not None and not old.exists() and recent.is_file()
    stamp = root / cache_prune.DAILY_STAMP
    assert time.time() - stamp.stat().st_mtime < 60
    later = entry(root, "compiled/prune_later-0123456789abcdef0123.so", size=1000, days=30)
    again = compiled.load("prune_daily2", {"test": "prune"}, [], lambda: tiny("prune_daily2"))
    assert again is not None and later.is_file()  # within the day: no second prune
    backdate(stamp, 1.5)
    assert cache_prune.daily() is not None and not later.exists() and recent.is_file()
    for got in (first, again):
        cache.release(got[1])
