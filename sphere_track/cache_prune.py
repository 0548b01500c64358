"""What ``sphere-track cache --prune`` removes from the on-disk cache, and what it keeps.

Besides the command, a process that compiles a library (a new key: code edited, a package
upgraded) runs the default policy once a day (:func:`daily`, as Go's build cache trims itself),
so a cache whose code changes does not grow without bound unattended. Nothing else deletes an old
entry: a compiled library (sphere_track.compiled) is keyed by the code
and settings it derives from, so every edit of a planner's or the plant's source and every upgrade
makes new keys and leaves the old libraries unused for good; font subsets and derived values
likewise. (The config cache's kinds are bounded already, 512 entries each: config_cache.)

The policy, over every file of the cache (``sphere_track.cache.cache_dir``):

1. an entry not used for ``older_than_s`` goes (the command's default: ``DEFAULT_DAYS``);
2. then, with ``max_bytes``, the least recently used of the rest go until the cache fits.

*Used* is the later of its modification time (when it was written) and its access time. A process
that loads a compiled library, or reads an entry (``cache.cached_json``, the config cache's
composed configs, passed checks and YAML parses, the report's font subsets), sets that access
time itself (``cache.hold``, ``cache.mark_used``, once per process): real use whatever the mount's
atime option, which can only add reads to it, never take a use away.

Kept whatever the policy says:

* a library a living process holds (``cache.hold``, for as long as it lives): each library is
  taken exclusively and without waiting for the moment of its removal, so a loader waits at most
  that moment and then finds it gone (and builds it again) or kept;
* a build in progress: its ``.building`` marker younger than ``compiled.STALE_BUILD_S``, its
  ``.lock`` held by a builder, and their work folders; a temporary file of that age;
* a symbolic link: never followed, never removed (the cache's own folder may be a link: that one
  is resolved, once). Nothing outside the cache's folder is touched.

A library's ``.lock`` goes with it; what a dead process left (a stale marker, an unheld lock of no
library, a work folder of no build, an old temporary file) goes whatever its age.
Libraries used only by an install older than this module look unused: it did not mark them.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

DEFAULT_DAYS = 14.0  # a library unused for two weeks is an old key's: rebuilding one costs ~15 s
DAY_S = 86400.0

_KEYED = re.compile(r"(.+)-[0-9a-f]{16,}")  # <kind>-<key>, as sphere_track.cache.key_of names entries
_WORK = re.compile(r"\.(.+-[0-9a-f]{16,})-[^-]+")  # a build's work folder: .<name>-<key>-<random>
LINKS = "symbolic links (not followed)"


@dataclass
class Tally:
    files: int = 0
    bytes: int = 0

    def add(self, item: _Item) -> None:
        self.files += item.files
        self.bytes += item.size


@dataclass
class Pruned:
    """What a prune removed (or, dry, would remove) and kept, per kind of entry."""

    root: Path
    dry_run: bool
    removed: dict[str, Tally] = field(default_factory=dict)
    kept: dict[str, Tally] = field(default_factory=dict)
    in_use: int = 0  # libraries the policy would remove, kept because a living process holds them
    building: int = 0  # builds in progress (markers, held locks, their work folders)
    links: int = 0
    refused: int = 0  # entries the policy would remove that could not be (a read-only cache, another user's)
    refusal: str = ""  # the first such error, as the system said it
    leftovers: Tally = field(default_factory=Tally)  # of ``removed``: what a dead build left, gone whatever its age
    entries: list[_Item] = field(default_factory=list)  # everything the prune found (`cache` lists them)

    def total(self, which: dict[str, Tally]) -> Tally:
        t = Tally()
        for v in which.values():
            t.files += v.files
            t.bytes += v.bytes
        return t


@dataclass
class _Item:
    path: str
    folder: str  # relative to the cache's folder: "" (its top), "compiled", "fonts", ...
    name: str
    kind: str
    role: str  # library | lock | marker | tmp | work | entry | folder | link
    size: int
    used: float
    files: int = 1


def _kind(folder: str, name: str, role: str) -> str:
    if role == "link":
        return LINKS
    if folder == "compiled":
        if role == "library":
            return f"compiled/{name[:-3].rsplit('-', 1)[0]}"
        if name.endswith(".failed"):
            return "compiled (failed builds)"
        if role in ("lock", "marker", "tmp", "work"):
            return "compiled (build files)"
    if role == "tmp":
        label = "temporary files"
    else:
        stem = name.split(".", 1)[0] if not name.startswith(".") else name
        m = _KEYED.fullmatch(stem)
        label = m.group(1) if m else stem
    return f"{folder}/{label}" if folder else label


def last_used(st: os.stat_result) -> float:
    """When a cache entry was last used: written (mtime) or read (atime, which readers set:
    ``cache.mark_used``). The one rule for the prune and the config cache's bound."""
    return max(st.st_mtime, st.st_atime)


def _recent(now: float, t: float, window: float) -> bool:
    """``t`` within ``window`` of ``now``, either side: a time far in the future (a node of a shared
    cache whose clock is ahead, ``touch -d tomorrow``) is not taken for "just now" for as long."""
    return abs(now - t) < window


def _scan(folder: str) -> Iterator[tuple[os.DirEntry, os.stat_result]]:
    """Each entry of ``folder`` with its own stat (a link's, never followed); an entry a build or
    a prune removes meanwhile, or a folder gone, is left out, not an error."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        try:
            yield e, e.stat(follow_symlinks=False)
        except OSError:
            continue


def _tree(path: Path) -> tuple[int, int, float]:
    """(files, bytes, last change) of a build's work folder, no link followed. Modification times
    only: listing a folder or reading a link (even to stat through it) sets their access times."""
    files, size, used = 0, 0, os.lstat(path).st_mtime
    stack = [str(path)]
    while stack:
        for e, st in _scan(stack.pop()):
            if stat.S_ISDIR(st.st_mode):
                stack.append(e.path)
            files, size, used = files + 1, size + st.st_size, max(used, st.st_mtime)
    return files, size, used


def _items(root: Path) -> list[_Item]:
    """Every entry of the cache: the files of its top folder and of each folder in it, and each
    folder below those as one unit (a build's work folder). Links are items, never followed."""
    out: list[_Item] = []

    def visit(folder: str, rel: str) -> None:
        for e, st in _scan(folder):
            name = e.name
            if not rel and name == DAILY_STAMP:
                continue  # the prune's own bookkeeping, not an entry
            if stat.S_ISLNK(st.st_mode):
                out.append(_Item(e.path, rel, name, _kind(rel, name, "link"), "link", st.st_size, st.st_mtime))
            elif stat.S_ISDIR(st.st_mode):
                if not rel:
                    visit(e.path, name)
                else:  # in compiled/, a build's work folder; elsewhere a folder of entries, as one
                    role = "work" if rel == "compiled" else "folder"
                    try:
                        files, size, used = _tree(Path(e.path))
                    except FileNotFoundError:
                        continue  # a build that finished meanwhile removed its folder (rm -rf)
                    out.append(_Item(e.path, rel, name, _kind(rel, name, role), role, size, used, max(files, 1)))
            elif stat.S_ISREG(st.st_mode):
                role = ("library" if rel == "compiled" and name.endswith(".so")
                        else "lock" if name.endswith(".lock")
                        else "marker" if name.endswith(".building")
                        else "tmp" if name.endswith(".tmp") else "entry")
                # a marker's write time is its build's (compiled.build_under_way): a read of it is no use
                used = st.st_mtime if role == "marker" else last_used(st)
                out.append(_Item(e.path, rel, name, _kind(rel, name, role), role, st.st_size, used))

    visit(str(root), "")
    return out


def _try_exclusive(path: str, dry_run: bool, remove: bool) -> bool | None:
    """Take ``path`` exclusively without waiting; with ``remove`` (and not ``dry_run``) unlink it
    while holding it. None when another process holds it (a loader, a builder), or it is gone or
    no longer the file that was taken; True when removed (or removable, dry). The unlink's
    OSError (a read-only cache, a folder of another user's) is the caller's."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return None
        try:
            now, mine = os.lstat(path), os.fstat(fd)
        except OSError:
            return None
        if (now.st_dev, now.st_ino) != (mine.st_dev, mine.st_ino):
            return None  # replaced meanwhile (rebuilt): a new library, not this one
        if remove and not dry_run:
            os.unlink(path)
        return True
    finally:
        os.close(fd)  # releases the lock


def _in_use_now(path: str) -> None:
    """A library the prune found held: it is in use now, whenever its holder loaded it (a process
    that has run for weeks). Marked so (access time now, build time kept): otherwise the first
    prune after that process ends removes what it used until a moment ago."""
    try:
        st = os.lstat(path)
        if stat.S_ISREG(st.st_mode):
            os.utime(path, ns=(time.time_ns(), st.st_mtime_ns), follow_symlinks=False)
    except OSError:
        pass


def _remove(item: _Item, dry_run: bool) -> bool | OSError:
    """True when ``item`` was removed (or, dry, would be); False when a library or lock is held
    (or gone meanwhile); the OSError when the system refused."""
    try:
        if item.role in ("library", "lock"):  # taken exclusively for its unlink: never one in use
            return bool(_try_exclusive(item.path, dry_run, remove=True))
        if dry_run:
            return True
        if item.role in ("work", "folder"):
            shutil.rmtree(item.path)  # unlinks links inside, never follows them
        else:
            os.unlink(item.path)
        return True
    except FileNotFoundError:
        return True
    except OSError as exc:
        return exc


def prune(older_than_s: float, max_bytes: int | None = None, dry_run: bool = False,
          root: Path | None = None, now: float | None = None) -> Pruned:
    """Apply the policy (module docstring) to the cache at ``root`` (default: ``cache_dir()``)."""
    from sphere_track.cache import cache_dir
    from sphere_track.compiled import STALE_BUILD_S, build_under_way

    root = Path(root if root is not None else cache_dir())
    if os.path.islink(root):
        root = root.resolve()  # the cache's own folder may be a link; links inside it are not followed
    result = Pruned(root, dry_run)
    if not root.is_dir():
        return result
    now = time.time() if now is None else now
    items = result.entries = _items(root)
    removed: list[_Item] = []
    kept: list[_Item] = []
    refused: set[str] = set()

    def remove(item: _Item, leftover: bool = False) -> bool:
        done = _remove(item, dry_run)
        if done is True:
            removed.append(item)
            if leftover:
                result.leftovers.add(item)
            return True
        if isinstance(done, OSError):
            refused.add(item.path)
            result.refused += 1
            result.refusal = result.refusal or f"{done.strerror or done}: {item.path}"
        return False

    live_markers = {i.name[: -len(".building")] for i in items
                    if i.role == "marker" and i.folder == "compiled" and build_under_way(i.used, now)}
    libraries = {i.name[:-3] for i in items if i.role == "library"}
    # a builder holds a lock while its library is not there yet (build_library): only those are probed
    held_locks = {i.name[: -len(".lock")] for i in items
                  if i.role == "lock" and i.folder == "compiled" and i.name[: -len(".lock")] not in libraries
                  and _try_exclusive(i.path, True, False) is None}
    building = live_markers | held_locks

    candidates: list[_Item] = []
    for item in items:
        if item.role == "link":
            kept.append(item)
            result.links += 1
        elif item.role == "marker":
            if build_under_way(item.used, now) or not remove(item, leftover=True):  # its compiler died
                kept.append(item)
        elif item.role in ("tmp", "work"):
            m = _WORK.fullmatch(item.name) if item.role == "work" else None
            active = (m is not None and m.group(1) in building) or _recent(now, item.used, STALE_BUILD_S)
            if active:
                kept.append(item)
            elif not remove(item, leftover=True):
                kept.append(item)
        elif item.role == "lock":
            continue  # decided after the libraries
        else:
            candidates.append(item)
    result.building = len(building)

    in_use: list[_Item] = []
    rest: list[_Item] = []
    cutoff = now - older_than_s
    for item in candidates:
        if item.used < cutoff:
            if remove(item):
                continue
            if item.role == "library" and item.path not in refused:
                in_use.append(item)
                if not dry_run:
                    _in_use_now(item.path)
            else:
                kept.append(item)
        else:
            rest.append(item)
    if max_bytes is not None:
        size = sum(i.size for i in rest + kept + in_use)
        over: list[_Item] = []
        for item in sorted(rest, key=lambda i: i.used):  # least recently used first
            if size > max_bytes and remove(item):
                size -= item.size
            elif size > max_bytes and item.role == "library" and item.path not in refused:
                in_use.append(item)  # the bound would take it, but a living process holds it
                if not dry_run:
                    _in_use_now(item.path)
            else:
                over.append(item)
        rest = over
    kept += rest
    result.in_use = sum(1 for i in in_use if i.role == "library")  # that would have gone, but for a holder
    kept += in_use

    gone = {i.name[:-3] for i in removed if i.role == "library"}
    present = {i.name[:-3] for i in kept if i.role == "library"}
    for item in (i for i in items if i.role == "lock"):
        stem = item.name[: -len(".lock")]
        if item.folder == "compiled" and (stem in present or stem in held_locks):
            kept.append(item)  # its library's, or a builder's now
        elif stem in gone or not _recent(now, item.used, STALE_BUILD_S):
            # a lock is taken to be removed (a builder that opened it meanwhile builds once more at worst)
            if not remove(item, leftover=stem not in gone):
                kept.append(item)
        else:
            kept.append(item)

    for which, tally in ((removed, result.removed), (kept, result.kept)):
        for item in which:
            tally.setdefault(item.kind, Tally()).add(item)
    return result


DAILY_STAMP = ".last-prune"  # in the cache's folder: when the daily prune last ran


def daily(now: float | None = None) -> Pruned | None:
    """The default policy (entries unused for ``DEFAULT_DAYS``), at most once a day per cache,
    from a process that is about to compile: None when it ran within the day, another process is
    running it now, or the cache's folder cannot be written. The stamp is taken exclusively (a
    ``flock``, not waited for) while it is read, set and the prune runs, and is set before the
    prune: of the pool workers, SLURM tasks or joblib workers that compile at once, one prunes and
    the others go on compiling. A stamp more than a day in the future (a clock that was ahead) is
    as good as none."""
    from sphere_track.cache import cache_dir

    root = cache_dir()
    stamp = root / DAILY_STAMP
    now = time.time() if now is None else now
    made = False
    try:
        # read-write: over NFS an exclusive flock is a POSIX write lock, refused on a read-only descriptor
        fd = os.open(stamp, os.O_RDWR | os.O_CLOEXEC | os.O_NOFOLLOW)
    except FileNotFoundError:
        try:
            root.mkdir(parents=True, exist_ok=True)
            fd = os.open(stamp, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC | os.O_NOFOLLOW, 0o666)
        except OSError:  # a read-only cache; or another process made the stamp just now, and prunes
            return None
        made = True
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return None  # another process is pruning now
        if not made and _recent(now, os.fstat(fd).st_mtime, DAY_S):
            return None
        try:
            os.utime(fd, (now, now))
        except OSError:  # a read-only mount, another user's stamp
            return None
        return prune(DEFAULT_DAYS * DAY_S, now=now)
    finally:
        os.close(fd)  # lets the stamp go
