"""Hydra jobs in `cli.pool` workers: the job function `paper` hands its pool, and its parent side.

A job runs exactly as under Hydra's joblib launcher, whose ``execute_job`` this mirrors: the
job's config is Hydra's ``load_sweep_config`` of the sweep's master config with the job's
overrides, ``hydra.job.num``/``id`` are its index in the sweep, and Hydra's own ``run_job``
makes the run dir, writes ``.hydra/{config,hydra,overrides}.yaml``, points ``run.log`` at it and
calls ``cli.task.run_task``, which writes metrics.json, run.mcap and, for a job that raises,
failed.json.  So a run dir from the pool is the one the launcher made, and ``report``,
``--resume`` and the sweep bookkeeping (``cli.sweep``) read it unchanged.

What is not repeated per job: the worker's interpreter and imports, its Hydra instance (the
config search path and the plugin scan, built once per worker), and whatever the run's libraries
cache in the process.  What the parent no longer does: Hydra's basic sweeper composes every job
of a batch before launching it (``validate_batch_is_legal``); `paper` has already validated one
job per override value (``cli.sweep.covering``), which catches the same mistakes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

# each YAML file parsed once per process (every compose of the library uses it too)
from sphere_track.cli.sweep_configs import master_config, sweep_config  # noqa: F401 - pool_jobs' API


@dataclass
class SweepSpec:
    """One sweep, ready for the pool: its master config (as Hydra's multirun composes it) and the
    override list of each job, in the basic sweeper's order (so job numbers and run-dir names are
    the launcher's)."""

    name: str
    sweep_dir: Path
    master: DictConfig
    jobs: list[list[str]]
    config_dirs: tuple[str, ...] = ()
    config_name: str = "config"


_HYDRA: dict[tuple[str, ...], object] = {}  # per process: one Hydra instance per search path


def hydra_instance(config_dirs: tuple[str, ...] = ()):
    """This process's Hydra for these config dirs, made once (GlobalHydra points at it)."""
    from hydra.core.global_hydra import GlobalHydra

    from sphere_track.compose import run_hydra

    h = _HYDRA.get(config_dirs)
    if h is None or not GlobalHydra.instance().is_initialized() or GlobalHydra.instance().hydra is not h:
        GlobalHydra.instance().clear()
        h = run_hydra(config_dirs)
        _HYDRA[config_dirs] = h
    return h


def prepare_sweep(name: str, overrides: list[str], sweep_dir: Path, config_dirs: tuple[str, ...] = (),
                  config_name: str = "config") -> SweepSpec:
    """The master config of ``run -m OVERRIDES hydra.sweep.dir=SWEEP_DIR`` and its jobs: Hydra's
    multirun compose (``master_config``), then the basic sweeper's product of the experiment's
    ``hydra.sweeper.params`` and the command line;
    ``multirun.yaml`` written into the sweep dir as the sweeper does."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    h = hydra_instance(config_dirs)
    master = master_config(h, config_dirs, config_name, [*overrides, f"hydra.sweep.dir={sweep_dir}",
                                                         "hydra.mode=MULTIRUN"])
    params = OmegaConf.select(master, "hydra.sweeper.params") or {}
    swept = [f"{k}={v}" for k, v in params.items()]
    task = list(OmegaConf.to_container(master.hydra.overrides.task, resolve=False))
    parsed = OverridesParser.create(config_loader=h.config_loader).parse_overrides(swept + task)
    jobs = [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
    sweep_dir.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(master, sweep_dir / "multirun.yaml")
    return SweepSpec(name, sweep_dir, master, jobs, tuple(config_dirs), config_name)


# A job's config, and the master's, from the on-disk cache: cli/sweep_configs.py.

def run_hydra_job(master: DictConfig, config_dirs: tuple[str, ...], idx: int, overrides: list[str]) -> dict:
    """Job ``idx`` of a sweep, in this (worker) process; returns where it ran and how it ended
    (``status``: COMPLETED or FAILED, ``error``: "Type: message" of a failed job)."""
    from hydra._internal.callbacks import Callbacks
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.utils import JobStatus, run_job, setup_globals
    from hydra.types import HydraContext
    from omegaconf import open_dict

    from sphere_track.cli.task import run_task

    h = hydra_instance(tuple(config_dirs))
    setup_globals()
    cfg = sweep_config(h, master, tuple(config_dirs), list(overrides))
    with open_dict(cfg):
        cfg.hydra.job.id = f"{cfg.hydra.job.name}_{idx}"
        cfg.hydra.job.num = idx
    HydraConfig.instance().set_config(cfg)
    try:
        ret = run_job(hydra_context=HydraContext(config_loader=h.config_loader, callbacks=Callbacks(cfg)),
                      task_function=run_task, config=cfg, job_dir_key="hydra.sweep.dir",
                      job_subdir_key="hydra.sweep.subdir")
    finally:
        _close_job_logs()
    run_dir = str(ret.hydra_cfg.hydra.runtime.output_dir) if ret.hydra_cfg is not None else ""
    error = ""
    if ret.status == JobStatus.FAILED:
        exc = ret._return_value
        error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    return {"run_dir": run_dir, "status": ret.status.name, "error": error}


def _close_job_logs() -> None:
    """Take the file handlers that Hydra's ``run_job`` gave the loggers (the job's run.log) off
    them again and close them. A launcher's job process ends with its job; a pool worker goes on
    to other tasks, and everything they logged went into the last job's run.log: the report's
    figure rendering put ~300 fontTools lines into a finished run's log, and appended them to a run
    that ``--resume`` had skipped, whose run.log is to stay as the run left it."""
    import logging

    for logger in [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]:
        if not isinstance(logger, logging.Logger):
            continue  # a placeholder of the logging tree
        for handler in [h for h in logger.handlers if isinstance(h, logging.FileHandler)]:
            logger.removeHandler(handler)
            handler.close()


def run_hydra_job_and_read(master: DictConfig, config_dirs: tuple[str, ...], idx: int, overrides: list[str]) -> dict:
    """``run_hydra_job``, then, for a job that completed, its log read as the report reads it
    (``report.collect.read_or_reason``) while its pages are still in the cache: the report of a
    `paper` set then finds each run already read (``collect(..., preread=)``) and the reading is
    spread over the runs instead of being a phase of its own after the last one.  ``read``
    holds the mcap's path, size and mtime (the report uses the reading only for that very file)
    and the reading; a reading that fails for any reason is left to the report."""
    out = run_hydra_job(master, config_dirs, idx, overrides)
    if out["status"] != "COMPLETED" or not out["run_dir"]:
        return out
    try:
        from sphere_track.report.collect import preread_entry

        out["read"] = preread_entry(Path(out["run_dir"]) / "run.mcap")
    except Exception:  # noqa: BLE001 - the run is done; the report reads the log again
        pass
    return out


# --- the order a set's jobs are handed out in -----------------------------------------------
#
# Two workers finish together when the longest jobs go first and the short ones fill the end.
# A job's length is not its simulated time alone: a 37.7 s sine run on grass or hollow tiles
# (terrain noise in every right-hand side, more SQP iterations) takes up to twice a flat one of
# the same length, and by run length alone the rough-terrain sweep (table2) went last.  So each job's wall time is kept (the cache dir's
# ``pool/paper-durations.json``, keyed by sweep, config dirs and overrides: never by output
# dir) and the next set with the same jobs is ordered by it, longest first; a job never timed
# is estimated from its run length at the rate of the timed ones.  The order changes nothing
# but the order: job numbers, run dirs and results are the sweep's own.

_DURATIONS = "paper-durations.json"
_MAX_DURATIONS = 4096


def duration_key(sweep: str, config_dirs: tuple[str, ...], overrides: list[str]) -> str:
    import json

    return json.dumps([sweep, list(config_dirs), sorted(overrides)])


def _durations_path() -> Path:
    from sphere_track.cache import cache_dir

    return cache_dir() / "pool" / _DURATIONS


def known_durations() -> dict[str, float]:
    """The wall time of each job timed before (seconds), or nothing: only speed depends on it."""
    import json

    try:
        data = json.loads(_durations_path().read_text())
        return {str(k): float(v) for k, v in data.items()} if isinstance(data, dict) else {}
    except (OSError, ValueError, TypeError):
        return {}


def remember_durations(timed: dict[str, float]) -> None:
    """Add these jobs' wall times to the store (the newest kept; a failed write is skipped)."""
    import json

    from sphere_track.cache import write_atomic

    if not timed:
        return
    merged = known_durations()
    for k in timed:
        merged.pop(k, None)  # re-inserted last: the dict's order is the age
    merged.update(timed)
    merged = dict(list(merged.items())[-_MAX_DURATIONS:])
    write_atomic(_durations_path(), json.dumps(merged).encode())


def longest_first(keys: list[str], run_lengths: list[float], known: dict[str, float]) -> list[int]:
    """Indices of the jobs, the longest expected first; ties (and a store that knows nothing)
    keep the given order.  Expected: the job's last wall time, else its run length times the
    median wall time per simulated second of the jobs that have one."""
    import statistics

    rates = [known[k] / t for k, t in zip(keys, run_lengths) if k in known and t > 0]
    rate = statistics.median(rates) if rates else 1.0
    expected = [known.get(k, t * rate) for k, t in zip(keys, run_lengths)]
    return sorted(range(len(keys)), key=lambda i: -expected[i])


def worker_init() -> None:
    """A `paper` worker's set-up, once, before its first task: SIGTERM asks the run in progress
    to stop at its next planner step (``cli.task.request_stop``: metrics.json says complete:
    false, run.mcap is closed), which is how the pool passes a Ctrl-C on; then the imports of the
    run's stack and the report's, so no task pays them."""
    import signal

    from sphere_track.cli.task import request_stop

    signal.signal(signal.SIGTERM, request_stop)
    warm_up()


# What the pool's fork server imports once for all workers (cli/pool.py): this module's
# warm_up, as a module to import (cli/pool_preload.py).
PRELOAD = ("sphere_track.cli.pool_preload",)


def warm_up() -> None:
    """The imports a worker's tasks need: the run's stack and the report's."""
    import hydra.core.utils  # noqa: F401
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - the figures import it on first use
    import sphere_track.cli.task  # noqa: F401
    import sphere_track.experiment  # noqa: F401
    import sphere_track.report.collect  # noqa: F401
    import sphere_track.report.figures  # noqa: F401
