"""The on-disk cache of derived artefacts, keyed by a hash of everything they derive from.

Lives under ``$SPHERE_TRACK_CACHE`` or the user's cache dir (``$XDG_CACHE_HOME/sphere-track``,
default ``~/.cache/sphere-track``). A cache that cannot be read or written is simply recomputed:
nothing depends on it but speed.

What a process uses it marks used, once per process per file: the access time is set to now and
the modification time, the build time, is left as it is (``mark_used``; a compiled library also
stays locked shared for as long as the process lives, ``hold``, up to ``max_holds()`` of them).
The mount's atime option (relatime, noatime) only changes what plain reads add to that, never
what the mark sets, so ``sphere-track cache --prune`` (sphere_track.cache_prune) can tell what
was used recently.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created, with its folder) across processes, held for the
    ``with`` block: parallel builders of one artefact wait for the first."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def write_atomic(path: Path, data: bytes) -> bool:
    """``data`` into ``path`` (its folder made) so that a parallel reader sees the old file or
    the new one, never half of one; False when it cannot be written (a cache skips it)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        tmp.replace(path)
        return True
    except OSError:
        return False


_marked: set[str] = set()  # per process: the cache files marked used (mark_used)
_held: dict[str, tuple[int, int, int]] = {}  # per process: library path -> (fd, device, inode) held shared (hold)


def _mark(target: int | str, mtime_ns: int) -> None:
    """Access time now, modification time as it was: a cache file marked used. Quietly nothing on
    a cache this process may not change (another user's, a read-only mount)."""
    try:
        os.utime(target, ns=(time.time_ns(), mtime_ns))
    except OSError:
        pass


def mark_used(path: Path) -> None:
    """Record that ``path``, an entry of the cache this process just read, is in use: at most one
    ``utime`` per process per file (a few microseconds)."""
    key = str(path)
    if key in _marked:
        return
    _marked.add(key)
    try:
        _mark(key, os.stat(key).st_mtime_ns)
    except OSError:
        pass


def max_holds() -> int:
    """How many libraries one process holds at most (``hold``): a quarter of its open-files limit
    (``ulimit -n``), so that holds never take the descriptors the process needs for its logs,
    sockets and the loader's own ``open`` of the next library."""
    import resource

    soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    if soft == resource.RLIM_INFINITY:
        return 4096
    return max(soft // 4, 1)


def hold(path: Path) -> bool:
    """Mark the compiled library ``path`` used and hold it shared (``flock``) for the rest of this
    process (and of its forked children), before it is loaded: a prune takes each library
    exclusively and without waiting, so it never removes one that a living process loaded, or
    may open again by its path (``ctypes``, ``compiled.sibling``). Once per process per file
    (after, a ``stat``). False when ``path`` is gone, or was removed or replaced while this
    waited for a prune's moment on it (then it is to be looked up again), or a prune held it
    past HOLD_WAIT_S. Past ``max_holds()`` libraries (a process that loads one per calibration
    trial or user terrain) a library is only marked used: a prune may then remove it while this
    process lives, which the process survives (a loaded library stays mapped, and loading its
    path again finds the loaded one)."""
    key = str(path)
    try:
        st = os.stat(key)
    except OSError:
        return False
    held = _held.get(key)
    if held is not None and held[1:] == (st.st_dev, st.st_ino):
        return True
    if held is None and len(_held) >= max_holds():
        mark_used(path)
        return True
    try:
        fd = os.open(key, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        _lock_shared(fd)
        fst, now = os.fstat(fd), os.stat(key)
    except OSError:
        os.close(fd)
        return False
    if (fst.st_dev, fst.st_ino) != (now.st_dev, now.st_ino):  # removed or replaced meanwhile
        os.close(fd)
        return False
    _mark(fd, fst.st_mtime_ns)
    if held is not None:  # the file was rebuilt since this process held the old one
        os.close(held[0])
    _held[key] = (fd, fst.st_dev, fst.st_ino)
    return True


HOLD_WAIT_S = 2.0  # a prune holds a library for one unlink; one stopped midway is not waited for longer


def _lock_shared(fd: int) -> None:
    """A shared ``flock`` on ``fd``, waited for at most HOLD_WAIT_S; OSError past it."""
    deadline = time.monotonic() + HOLD_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.005)


def release(path: Path) -> None:
    """Stop holding ``path`` (``hold``): a library this process could not load after all."""
    held = _held.pop(str(path), None)
    if held is not None:
        os.close(held[0])


def cache_dir() -> Path:
    env = os.environ.get("SPHERE_TRACK_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "sphere-track"


def key_of(*parts: object) -> str:
    """A stable hash of JSON-able parts (bytes are hashed as they are)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()[:20]


def cached_json(kind: str, key: str, compute: Callable[[], object]):
    """``compute()``'s JSON value, from ``<cache>/<kind>-<key>.json`` when it is there."""
    path = cache_dir() / f"{kind}-{key}.json"
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    else:
        mark_used(path)
        return value
    value = compute()
    write_atomic(path, json.dumps(value).encode())
    return value
