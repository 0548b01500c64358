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

Used by every compose that misses the on-disk cache (sphere_track.compose) and by the pool's
job composes (cli/pool_jobs.py): in a process that composes many configs (a test session, the
Gymnasium environment, `calibrate`, `paper`'s parent) the second compose reads no YAML again.
"""

from __future__ import annotations

import contextlib
import pickle
from collections.abc import Iterator
from pathlib import Path

from omegaconf import OmegaConf

_YAML: dict[tuple[type, object], bytes] = {}  # per process: a config file's text → its OmegaConf.load, pickled


@contextlib.contextmanager
def yaml_memo() -> Iterator[None]:
    """``OmegaConf.load`` of an open file, as described above, inside the context (this process
    only; restored on leaving; nested contexts are one)."""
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
        cfg = original(file_)
        _YAML[key] = pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL)
        return cfg

    load._sphere_track = True  # type: ignore[attr-defined]
    OmegaConf.load = staticmethod(load)  # type: ignore[method-assign]
    try:
        yield
    finally:
        OmegaConf.load = desc  # type: ignore[method-assign]
