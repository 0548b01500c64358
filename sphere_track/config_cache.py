"""Composed configs and their schema check, remembered across processes (issue #13's cheap start).

Composing with Hydra costs ~0.3 s a time (importing Hydra, reading and merging ~20 YAML files in
pure Python) and checking against the pydantic schema ~0.2 s (importing pydantic, building the
models), while the result is a pure function of what went in. So the CLI keeps both on disk
(:mod:`sphere_track.cache`'s directory), keyed by everything they derive from:

- a composed config: the overrides, the primary config's name, the stamp (path, size, mtime, ctime) of
  every YAML file in each config dir searched, the cwd (the ``hydra`` node records it), and the
  installed Hydra, OmegaConf and Hydra plugins and this package's code that composes (``_CODE``),
  and the value of each environment variable a config file names in ``${oc.env:...}`` (a
  defaults list's is resolved while composing). A file edited, added or removed is a new key.
  Not cached where an installed Hydra plugin adds config dirs of its own (a SearchPathPlugin).
  Stored pickled: a ``DictConfig`` pickles with its flags and the typed ``hydra`` node, exactly as
  launchers ship configs to their workers. Only configs that composed are stored; a mistake is
  composed (and reported) afresh every time.
- a passed schema check: the plain config itself and the stamp of this package's source (the
  validators call into the model and terrain code). Only for configs whose check reads nothing but
  the config: no ``_target_`` (it imports the user's code), sim backend (the robot's checks read a
  key file), no live view (it probes a port).

A cache that cannot be read or written is skipped: nothing depends on it but speed. Each kind
keeps at most MAX_ENTRIES files (the oldest go first).
``SPHERE_TRACK_CONFIG_CACHE=0`` switches it off.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import sys
from importlib.util import find_spec
from pathlib import Path

_FORMAT = 2  # bump when what is stored changes (2: a passed check keeps the schema's dump)


def enabled() -> bool:
    return os.environ.get("SPHERE_TRACK_CONFIG_CACHE", "1") != "0"


def _stat_stamp(st: os.stat_result) -> tuple[int, int, int]:
    """A file's stamp: size, mtime and ctime.  The ctime too because tools that copy or unpack a
    file keep its mtime (``cp -p``, ``rsync -t``, ``tar x``, ``touch -r``): a same-size edit made
    that way keeps size and mtime, while every write of the content sets the ctime, which no
    user call can set back."""
    return st.st_size, st.st_mtime_ns, st.st_ctime_ns


def _stamps(root: Path, suffixes: tuple[str, ...]) -> list:
    """(relative path, size, mtime, ctime) of every file under ``root`` whose name ends in ``suffixes``."""
    from sphere_track.linked_walk import walk_linked

    out = []
    # symlinked folders followed, as Hydra reads through them (a group folder linked from a shared
    # one); each real folder once, so a link cycle ends
    for dirpath, _, filenames in walk_linked(root, skip=frozenset({"__pycache__"})):
        for f in filenames:
            if f.endswith(suffixes):
                p = os.path.join(dirpath, f)
                st = os.stat(p)
                out.append((os.path.relpath(p, root), *_stat_stamp(st)))
    return out


def _installed(module: str) -> list:
    """Where ``module`` is installed and when it was (its files are rewritten on any reinstall);
    for a namespace package (hydra_plugins) each of its portions, so an added plugin is seen."""
    try:
        spec = find_spec(module)
    except (ImportError, ValueError):
        return [module, None]
    if spec is None:
        return [module, None]
    out: list = [module, spec.origin]
    if spec.origin and os.path.exists(spec.origin):
        out.append(_stat_stamp(os.stat(spec.origin)))
    for loc in spec.submodule_search_locations or []:
        if spec.origin is None:  # namespace package: its portions are the plugins
            for name in sorted(os.listdir(loc)):
                p = os.path.join(loc, name)
                out.append((p, _stat_stamp(os.stat(p))))
    return out


# The code that makes a cached compose out of Hydra's (values applied on a groups' compose, run
# and sweep dirs applied, the YAML parses): an entry it made is not read back by other code (a
# `git pull` of an editable install rewrites these and no conf/ file).
_CODE = ("sphere_track.compose", "sphere_track.config_cache", "sphere_track.yaml_memo",
         "sphere_track.cli.sweep_configs")


def _code() -> list:
    out: list = []
    for name in _CODE:
        try:
            origin = getattr(find_spec(name), "origin", None)
        except (ImportError, ValueError):
            origin = None
        st = os.stat(origin) if origin and os.path.exists(origin) else None
        out.append([name, origin, *_stat_stamp(st)] if st else [name, None])
    return out


_PLUGIN_SCAN: dict[str, bool] = {}  # per process: the installed plugins -> whether one is a SearchPathPlugin


def _plugin_search_path(plugins: list) -> bool:
    """Whether an installed Hydra plugin (``plugins``: ``_installed("hydra_plugins")``) is a
    SearchPathPlugin: it puts config dirs of its own on every search path (a lab's config
    package), which no key stamps; then nothing is cached. Its source is read once per process."""
    memo = repr(plugins)
    if memo not in _PLUGIN_SCAN:
        sources = []
        for entry in plugins[2:]:
            path = entry[0] if isinstance(entry, (list, tuple)) else None
            if path and os.path.isdir(path):
                sources += [os.path.join(d, f) for d, _, fs in os.walk(path) for f in fs if f.endswith(".py")]
            elif path and path.endswith(".py"):
                sources.append(path)
        _PLUGIN_SCAN[memo] = any("SearchPathPlugin" in Path(f).read_text(encoding="utf-8", errors="replace")
                                 for f in sources)
    return _PLUGIN_SCAN[memo]


def _search_dirs(conf_root: Path, overrides: list[str]) -> list[Path] | None:
    """Every config dir the compose reads: the packaged conf/ and each ``file://`` and ``pkg://``
    entry of ``hydra.searchpath=[...]`` (-cd DIR arrives as one). None when one cannot be told
    (then nothing is cached)."""
    dirs = [conf_root]
    for o in overrides:
        key, _, value = o.lstrip("+~").partition("=")
        if key != "hydra.searchpath":
            continue
        value = value.strip()
        if not (value.startswith("[") and value.endswith("]")):
            return None
        for entry in filter(None, (e.strip().strip("'\"") for e in value[1:-1].split(","))):
            if entry.startswith("file://"):
                dirs.append(Path(entry[len("file://"):]).absolute())  # a relative one is the cwd's
            elif entry.startswith("pkg://"):
                spec = find_spec(entry[len("pkg://"):].split(".")[0])
                if spec is None or not spec.submodule_search_locations:
                    return None
                d = Path(list(spec.submodule_search_locations)[0]).parent.joinpath(*entry[len("pkg://"):].split("."))
                if not d.is_dir():  # a package mapped elsewhere (package-dir): not the dir Hydra reads
                    return None
                dirs.append(d)
            else:
                return None
    return dirs


def compose_key(conf_root, config_name: str, overrides: list[str], with_hydra: bool) -> str | None:
    """The key of one compose, or None when this compose is not to be cached."""
    if not enabled():
        return None
    root = Path(str(conf_root))
    if not root.is_dir():
        return None
    dirs = _search_dirs(root, overrides)
    if dirs is None:
        return None
    from sphere_track.cache import key_of

    try:
        stamps = [(str(d), _stamps(d, (".yaml", ".yml"))) for d in dirs]
        software = [_installed(m) for m in ("hydra", "omegaconf", "yaml", "hydra_plugins")] + _code()
        env = _env_named(stamps)
        plugin_path = _plugin_search_path(software[3])
    except OSError:
        return None
    if env is None or plugin_path:
        return None
    return key_of(_FORMAT, sys.version, config_name, overrides, with_hydra,
                  os.getcwd() if with_hydra else None, stamps, software, env)


_OC_ENV = re.compile(r"oc\.env\s*:\s*([^,}\s]*)")
_ENV_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NAMED: dict[tuple, list[str]] = {}  # per process: a config file's stamp -> the variables it names


def _env_named(stamps: list) -> list | None:
    """(name, value) of every environment variable a config file names in ``${oc.env:NAME}``:
    Hydra resolves a defaults list's interpolations while composing (``override /backend:
    ${oc.env:MY_BACKEND,sim}``), so the environment chooses files. None when a name is not a
    plain one (an interpolation, quoted): then nothing is cached."""
    out: dict[str, str | None] = {}
    for root, files in stamps:
        for stamp in files:
            names = _NAMED.get((root, *stamp))
            if names is None:
                text = Path(root, stamp[0]).read_text(encoding="utf-8", errors="replace")
                names = _NAMED[(root, *stamp)] = _OC_ENV.findall(text) if "oc.env" in text else []
            for name in names:
                if not _ENV_NAME.fullmatch(name):
                    return None
                out[name] = os.environ.get(name)
    return sorted(out.items(), key=lambda kv: kv[0])


def _path(kind: str, key: str) -> Path:
    from sphere_track.cache import cache_dir

    return cache_dir() / "config" / f"{kind}-{key}"


def load_composed(key: str | None):
    """The composed config stored under ``key``, or None; its ``${now:...}`` values are those of
    this call, as a compose now leaves them (``_now_again``: a stored config holds the time it
    was first composed, and a run's default dir ``runs/${now:...}`` would be that first run's)."""
    if key is None:
        return None
    path = _path("composed", key)
    try:
        cfg = pickle.loads(path.read_bytes())
    except Exception:  # missing, truncated, or from a version that no longer unpickles
        return None
    _used(path)
    return cfg if _now_again(cfg) else None


def _used(path: Path) -> None:
    """An entry read is in use: `cache --prune` keeps it (sphere_track/cache_prune.py)."""
    from sphere_track.cache import mark_used

    mark_used(path)


def _now_again(cfg) -> bool:
    """A stored config's resolver cache as composing it now leaves it: Hydra's merges resolve
    some ``${now:FORMAT}`` values while composing (OmegaConf caches ``now``), so a config read
    back holds the time it was first composed; each is resolved again now, through OmegaConf
    (the same resolver and argument parsing), or left to be resolved when first read where no
    Hydra has registered the resolver yet.  False (compose it afresh) when the cache holds any
    other resolver's values, or an argument that does not read back as itself."""
    from collections import defaultdict

    from omegaconf import OmegaConf

    cache = OmegaConf.get_cache(cfg)
    if set(cache) - {"now"}:
        return False
    if not OmegaConf.has_resolver("now"):
        # a process that has made no Hydra yet (Hydra registers ``now``): the values go, and are
        # resolved when first read, at that time (`config` then imports no Hydra)
        OmegaConf.clear_cache(cfg)
        return True
    fresh: dict = defaultdict(dict)
    for args in cache.get("now", {}):
        if len(args) != 1 or not isinstance(args[0], str) or "}" in args[0]:
            return False
        probe = OmegaConf.create({"v": "${now:" + args[0] + "}"})
        value = probe.v
        if set(OmegaConf.get_cache(probe)["now"]) != {args}:
            return False
        fresh["now"][args] = value
    OmegaConf.set_cache(cfg, fresh)
    return True


def store_composed(key: str | None, cfg) -> None:
    """Keep ``cfg`` under ``key``; a config that does not pickle is not kept (a miss next time),
    never an error of the compose.  Seen in a SLURM task: Hydra's plugin scan executes each
    plugin's module again, so a structured config node made before it (the launcher's
    ``SlurmQueueConf``) names a class its module no longer holds, and pickle refuses it; the job
    failed in ``store_composed``."""
    if key is None:
        return
    try:
        data = pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, TypeError, AttributeError):
        return
    _write(_path("composed", key), data)


MAX_ENTRIES = 512  # per kind; past it the least recently written half goes (runs with a run dir each are keys each)


def _write(path: Path, data: bytes) -> None:
    from sphere_track.cache import write_atomic

    if write_atomic(path, data):
        try:
            _prune(path.parent, path.name.split("-", 1)[0])
        except OSError:
            pass


def _prune(folder: Path, kind: str) -> None:
    entries = [e for e in os.scandir(folder) if e.name.startswith(kind + "-") and not e.name.endswith(".tmp")]
    if len(entries) <= MAX_ENTRIES:
        return
    from sphere_track.cache_prune import last_used

    entries.sort(key=lambda e: last_used(e.stat()))  # the least recently used go, not the oldest written
    for e in entries[: len(entries) - MAX_ENTRIES // 2]:
        try:
            os.unlink(e.path)
        except OSError:
            pass


def _self_contained(plain: dict) -> bool:
    """Whether the schema check of ``plain`` reads nothing but ``plain`` (see the module doc)."""
    text = json.dumps(plain, sort_keys=True, default=str)
    backend = plain.get("backend") or {}
    return ('"_target_"' not in text and not plain.get("live")
            and isinstance(backend, dict) and backend.get("name") == "sim")


def _typed(value):
    """``value`` in a form JSON keeps apart what the schema tells apart: each dict as ``["d",
    [repr(key), value]...]`` sorted by key, each list as ``["l", ...]`` (JSON writes the keys 1
    and "1" alike, and a surface named 1 fails the schema where "1" passes)."""
    if isinstance(value, dict):
        return ["d", *sorted(([repr(k), _typed(v)] for k, v in value.items()), key=lambda kv: kv[0])]
    if isinstance(value, (list, tuple)):
        return ["l", *(_typed(v) for v in value)]
    return value


def check_key(plain: dict) -> str | None:
    """The key of a schema check of ``plain``, or None when it is not to be remembered."""
    if not enabled():
        return None
    from sphere_track.cache import key_of

    try:
        if not _self_contained(plain):
            return None
        return key_of(_FORMAT, sys.version, _typed(plain), _stamps(Path(__file__).resolve().parent, (".py",)),
                      _installed("pydantic"),
                      _installed("pydantic_core"))
    except (OSError, TypeError):  # TypeError: keys JSON cannot sort (1 beside "name"): the schema's to report
        return None


def passed_before(key: str | None) -> bool:
    return key is not None and _path("checked", key).is_file()


def mark_passed(key: str | None, dump: dict | None = None) -> None:
    """Remember that the config of ``key`` passed, with what the schema made of it (``dump``:
    ``RunConfig.model_dump(by_alias=True)``, the form ``experiment.build`` reads)."""
    if key is not None:
        _write(_path("checked", key), pickle.dumps(dump, protocol=pickle.HIGHEST_PROTOCOL) if dump is not None else b"")


def checked_dump(key: str | None) -> dict | None:
    """The schema's dump of a config that passed before (None: not remembered, or no dump)."""
    if key is None:
        return None
    try:
        data = _path("checked", key).read_bytes()
        dump = pickle.loads(data) if data else None
    except Exception:  # noqa: BLE001 - missing, damaged, or from code that no longer unpickles it
        return None
    if isinstance(dump, dict):
        _used(_path("checked", key))
        return dump
    return None


def checked(plain: dict) -> dict:
    """``sphere_track.schema.check(plain)``'s dump (by alias), remembered: a config that passed
    before with the same code is not validated again, and its run needs no pydantic model (the
    schema's ~60 ms of model building at a run's start). Raises ``ConfigError`` as ``check`` does."""
    key = check_key(plain)
    dump = checked_dump(key)
    if dump is None:
        from sphere_track.schema import check

        dump = check(plain).model_dump(by_alias=True)
        mark_passed(key, dump)
    return dump
