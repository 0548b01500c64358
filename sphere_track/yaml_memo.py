"""Each YAML config file parsed once per process, however many composes read it.

A third of a compose is PyYAML parsing the ~20 files it reads, the same files for every job of
a sweep.  Hydra's config sources read every file with ``OmegaConf.load(f)`` on the open file, and
what that returns is a function of the file's text alone; so inside ``yaml_memo`` the result
for a text seen before in this process is a copy (a pickle round trip, ~50 us for a config:
every node, flag and parent link as OmegaConf's own pickling keeps them) instead of a parse.
Hydra then goes on with it as with its own (it mutates it: the ``defaults`` list is popped, the
nodes merged into the composed config), which is why each load gets a fresh copy.  A file whose
text does not parse is passed to OmegaConf as it is (its error unchanged); nothing else is
changed.  Off with the config cache (``SPHERE_TRACK_CONFIG_CACHE=0``).

The same copies are kept on disk too (``yaml-<key>`` in the config cache's folder, keyed by the
text and the installed OmegaConf, PyYAML and Python): a fresh process that composes a group
combination never composed before (``sphere-track config planner=anmpc_large terrain=rubber``
on a new machine's second day, a sweep's new job) still parses no file it parsed once, which is
~0.2 s of its ~0.4 s compose (PyYAML in pure Python, then OmegaConf wrapping every node).

Used by every compose that misses the on-disk cache (sphere_track.compose) and by the pool's
job composes (cli/pool_jobs.py): in a process that composes many configs (a test session, the
Gymnasium environment, `calibrate`, `paper`'s parent) the second compose reads no YAML again.
"""

from __future__ import annotations

import contextlib
import pickle
import sys
from collections.abc import Iterator
from pathlib import Path

from omegaconf import OmegaConf

_YAML: dict[tuple[type, object], bytes] = {}  # per process: a config file's text → its OmegaConf.load, pickled
_SOFTWARE: list = []  # per process: what a parse depends on besides the text (config_cache._installed)


def _disk_key(text) -> str | None:
    """The on-disk key of one file's parse: its text, the installed OmegaConf and PyYAML, Python."""
    from sphere_track import config_cache
    from sphere_track.cache import key_of

    if not _SOFTWARE:
        try:
            _SOFTWARE.append([config_cache._installed(m) for m in ("omegaconf", "yaml")])
        except OSError:
            return None
    raw = text.encode() if isinstance(text, str) else bytes(text)
    return key_of("yaml", sys.version, _SOFTWARE[0], type(text).__name__, raw)


def _from_disk(key: str | None):
    """(the pickled parse, its copy) stored under ``key``, or None: a missing, truncated or stale
    file is a miss, never an error of the compose."""
    from sphere_track import config_cache

    if key is None:
        return None
    try:
        data = config_cache._path("yaml", key).read_bytes()
        parsed = data, pickle.loads(data)
    except Exception:  # noqa: BLE001 - missing, truncated, from a version that no longer unpickles
        return None
    config_cache._used(config_cache._path("yaml", key))  # kept by `cache --prune`
    return parsed


@contextlib.contextmanager
def yaml_memo() -> Iterator[None]:
    """``OmegaConf.load`` of an open file, as described above, inside the context (restored on
    leaving; nested contexts are one)."""
    from sphere_track import config_cache

    desc = OmegaConf.__dict__["load"]
    original = desc.__func__ if isinstance(desc, staticmethod) else desc
    if getattr(original, "_sphere_track", False) or not config_cache.enabled():
        yield
        return

    def load(file_):
        read = getattr(file_, "read", None)
        if read is None or isinstance(file_, (str, Path)):
            return original(file_)
        text = read()
        file_.seek(0)  # on a miss OmegaConf reads the very file (its name in any error)
        key = (type(text), text)
        hit = _YAML.get(key)
        if hit is not None:
            return pickle.loads(hit)
        disk = _disk_key(text)
        stored = _from_disk(disk)
        if stored is not None:
            _YAML[key], cfg = stored
            return cfg
        cfg = original(file_)
        _YAML[key] = pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL)
        if disk is not None:
            config_cache._write(config_cache._path("yaml", disk), _YAML[key])
        return cfg

    load._sphere_track = True  # type: ignore[attr-defined]
    OmegaConf.load = staticmethod(load)  # type: ignore[method-assign]
    try:
        yield
    finally:
        OmegaConf.load = desc  # type: ignore[method-assign]
