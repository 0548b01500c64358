"""A sweep's configs, Hydra's own, from the on-disk cache of composed configs.

A multirun composes many configs that are pure functions of what went in: its master (Hydra's
MULTIRUN compose, done twice by ``hydra.main``: its mode, then the sweep), the first and the last
job's again (the basic sweeper's batch check) and every job's (``load_sweep_config``, in the
parent for the basic launcher, in the job's process for joblib and submitit: on a SLURM node,
~0.3 s of a job's ~1.1 s of CPU).  Each is ~0.15-0.3 s of CPU (Hydra's defaults tree and merges)
and read back from the cache in ~5 ms.

- ``master_config`` and ``sweep_config``: the two composes `paper`'s pool makes itself
  (cli/pool_jobs.py).
- ``CachedConfigLoader``: Hydra's config loader with ``load_configuration`` served from the cache,
  which every compose of a multirun goes through (``Hydra.compose_config``, ``load_sweep_config``,
  the launchers' jobs); ``cached_loader()`` puts it under a ``hydra.main`` call.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from omegaconf import DictConfig, OmegaConf

from sphere_track.yaml_memo import yaml_memo

# --- composed configs from the on-disk cache ------------------------------------------------
#
# A job's compose is ~0.27 s of CPU (Hydra reads and merges ~20 YAML files in pure Python) and a
# job's config is a pure function of what went in, so it is kept on disk (sphere_track.config_cache,
# the store `run` uses) and a sweep composed before is read back (~5 ms).  The one input that
# differs between two `paper` runs of the same set is the sweep dir, so the config is cached
# without it and the ``hydra.sweep.dir=`` line applied as Hydra applies it
# (``compose.with_hydra_value``).  What the stored config's resolver cache holds does not matter:
# ``load_sweep_config`` replaces it by the master's (``${now:...}`` values resolved when the
# master was composed), and so does ``sweep_config``.  A master read back has its ``${now:...}``
# values resolved again (``config_cache.load_composed``): the time of this `paper`, as a compose
# gives.  ``SPHERE_TRACK_CONFIG_CACHE=0``
# composes every job afresh (Hydra's own ``load_sweep_config``); tests/test_paper_pool.py checks
# the two agree for every job of the paper's sweeps, the ``hydra`` node included.

_SWEEP_DIR = "hydra.sweep.dir="


def _without_sweep_dir(lines: list[str]) -> tuple[list[str], str | None]:
    """``lines`` less its one ``hydra.sweep.dir=`` line, and that line (None: not exactly one)."""
    found = [o for o in lines if o.startswith(_SWEEP_DIR)]
    if len(found) != 1:
        return lines, None
    return [o for o in lines if o is not found[0]], found[0]


def _key(kind: str, config_dirs: tuple[str, ...], config_name: str, lines: list[str],
         job_name: str | None = None) -> str | None:
    """The cache key of one compose in a Hydra whose search path is the packaged configs behind
    ``config_dirs`` (``-cd`` dirs): the dirs enter as the search-path entries they are (their
    files are stamped like conf/'s), and the job name this process's Hydra gives (``job_name``,
    default the CLI's)."""
    import os

    from sphere_track import config_cache
    from sphere_track.compose import RUN_TASK_NAME, conf_root

    search = ([f"hydra.searchpath=[{','.join('file://' + os.path.abspath(d) for d in config_dirs)}]"]
              if config_dirs else [])
    return config_cache.compose_key(conf_root(), f"{kind}:{config_name}",
                                    [*search, f"<job name {job_name or RUN_TASK_NAME}>",
                                     "<hydra.sweep.dir applied>", *lines], True)


def _cached_compose(kind: str, config_dirs: tuple[str, ...], config_name: str, lines: list[str], compose,
                    job_name: str | None = None) -> DictConfig:
    """``compose(lines)`` (Hydra's compose of these overrides), through the cache: composed and
    stored without the sweep-dir line, which is then applied.  Not cached: no single sweep-dir
    line, or values copied from the environment (``hydra.job.env_copy``).  A config read back has
    the resolver cache a compose now would leave (``config_cache.load_composed``)."""
    from sphere_track import config_cache
    from sphere_track.compose import with_hydra_value

    base, line = _without_sweep_dir(lines)
    key = _key(kind, config_dirs, config_name, base, job_name) if line is not None else None
    if key is None:
        return compose(lines)
    cfg = config_cache.load_composed(key)
    if cfg is None:
        cfg = compose(base)
        if cfg.hydra.job.env_copy:
            return compose(lines)
        config_cache.store_composed(key, cfg)
    return with_hydra_value(cfg, lines, line, lambda: compose(lines))


def master_config(h, config_dirs: tuple[str, ...], config_name: str, overrides: list[str]) -> DictConfig:
    """Hydra's multirun compose of a sweep's master config (``Hydra.compose_config`` in MULTIRUN
    mode, logging left alone), from the on-disk cache when composed before, its ``${now:...}``
    values resolved at this call (``config_cache.load_composed``)."""
    from hydra.types import RunMode

    def compose(lines: list[str]) -> DictConfig:
        with yaml_memo():
            return h.compose_config(config_name=config_name, overrides=lines, run_mode=RunMode.MULTIRUN,
                                    with_log_configuration=False)

    return _cached_compose("multirun", config_dirs, config_name, overrides, compose)


def sweep_config(h, master: DictConfig, config_dirs: tuple[str, ...], overrides: list[str]) -> DictConfig:
    """Hydra's ``load_sweep_config(master, overrides)``: the job's config as the joblib launcher
    composes it, from the on-disk cache when composed before.  What that method does, and this
    mirrors on a miss: ``load_configuration`` of the master's config name with the master's
    hydra overrides then the job's, in RUN mode, then the master's resolver cache copied in."""
    from hydra.types import RunMode

    from sphere_track import config_cache

    if not config_cache.enabled():
        return h.config_loader.load_sweep_config(master, list(overrides))
    name = master.hydra.job.config_name
    lines = [*OmegaConf.to_container(master.hydra.overrides.hydra), *overrides]

    def compose(lines: list[str]) -> DictConfig:
        with yaml_memo():
            return h.config_loader.load_configuration(config_name=name, overrides=lines, run_mode=RunMode.RUN)

    cfg = _cached_compose("sweep-job", config_dirs, name, lines, compose)
    OmegaConf.copy_cache(from_config=master, to_config=cfg)
    return cfg




# --- Hydra's config loader, cached -----------------------------------------------------------

def _command_line_dirs(search_path) -> tuple[str, ...] | None:
    """The ``-cd`` dirs of a Hydra search path made by ``hydra.main`` (its ``command-line``
    entries); None when it holds any other file:// entry or a scheme the cache key does not
    cover (then nothing is cached)."""
    dirs = []
    for entry in search_path.get_path():
        path = str(entry.path)
        if path.startswith("file://"):
            if entry.provider != "command-line":
                return None
            dirs.append(path[len("file://"):])
        elif not path.startswith(("pkg://", "structured://")):
            return None
    return tuple(dirs)


def _loader_class():
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra.core.utils import JobRuntime

    from sphere_track import config_cache

    class CachedConfigLoader(ConfigLoaderImpl):
        """Hydra's ``ConfigLoaderImpl`` whose ``load_configuration`` is read from the on-disk cache
        when the same compose was made before (``_cached_compose``: stored without the one
        ``hydra.sweep.dir=`` line, which is applied as Hydra applies it; a master's ``${now:...}``
        values resolved again).  The key holds the mode and the two flags, which decide what
        Hydra checks (a cached compose passed those checks), the search path's ``-cd`` dirs and
        the job name.  Anything it cannot key (a compose without exactly one sweep-dir line, a
        search path it does not know, the cache switched off) is Hydra's own compose."""

        def load_configuration(self, config_name, overrides, run_mode, from_shell=True,
                               validate_sweep_overrides=True):
            def compose(lines: list[str]) -> DictConfig:
                with yaml_memo():
                    return ConfigLoaderImpl.load_configuration(
                        self, config_name=config_name, overrides=lines, run_mode=run_mode,
                        from_shell=from_shell, validate_sweep_overrides=validate_sweep_overrides)

            dirs = _command_line_dirs(self.config_search_path)
            if dirs is None or config_name is None or not config_cache.enabled():
                return compose(list(overrides))
            kind = f"loader-{run_mode.name.lower()}-{int(bool(from_shell))}{int(bool(validate_sweep_overrides))}"
            return _cached_compose(kind, dirs, config_name, list(overrides), compose, job_name=JobRuntime().get("name"))

    CachedConfigLoader.__module__ = __name__
    CachedConfigLoader.__qualname__ = "CachedConfigLoader"
    return CachedConfigLoader


def __getattr__(name: str):
    # the class is made on first use (it subclasses Hydra's loader: no Hydra import at this
    # module's import), and found here by name when a launcher's pickled job is unpickled
    if name == "CachedConfigLoader":
        cls = _loader_class()
        globals()[name] = cls
        return cls
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@contextlib.contextmanager
def cached_loader() -> Iterator[None]:
    """Inside the context, a Hydra made by ``hydra.main`` loads its configs through
    ``CachedConfigLoader`` (restored on leaving). Its launchers pickle the loader with their jobs,
    so a joblib worker or a SLURM task reads its job's config from the cache too."""
    import hydra._internal.hydra as hydra_module

    from sphere_track.cli import sweep_configs

    original = hydra_module.ConfigLoaderImpl
    hydra_module.ConfigLoaderImpl = sweep_configs.CachedConfigLoader
    try:
        yield
    finally:
        hydra_module.ConfigLoaderImpl = original
