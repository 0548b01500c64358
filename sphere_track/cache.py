"""The on-disk cache of derived artefacts, keyed by a hash of everything they derive from.

Lives under ``$SPHERE_TRACK_CACHE`` or the user's cache dir (``$XDG_CACHE_HOME/sphere-track``,
default ``~/.cache/sphere-track``). A cache that cannot be read or written is simply recomputed:
nothing depends on it but speed.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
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
        return json.loads(path.read_text())
    except (OSError, ValueError):
        pass
    value = compute()
    write_atomic(path, json.dumps(value).encode())
    return value
