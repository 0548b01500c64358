"""The Hydra task: one experiment in the run dir Hydra made for it."""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import platform
import sys
import threading
import traceback
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from sphere_track import yaml_dump
from sphere_track.compose import to_plain
from sphere_track.config_digest import DIGEST_KEY, config_digest
from sphere_track.source_commit import this_code

log = logging.getLogger("sphere_track")

# Hydra writes each job's .hydra/*.yaml and the task its run.mcap copy of the config: the same YAML
# from libyaml's emitter, ~3x sooner (sphere_track/yaml_dump.py). Here, where every way a job runs
# (the CLI, the pool, a launcher's worker) imports the task, and not in the library.
yaml_dump.install()

STOP = threading.Event()
CLOSING = threading.Event()  # the run's log is being closed: a second signal waits for it


def request_stop(signum, frame) -> None:
    """SIGINT/SIGTERM handler: ask the loop to stop at the next planner step (a second signal
    stops at once). Raising from the handler would land inside IPOPT, which CasADi turns into a
    failed solve and carries on. Not while the log closes (``CLOSING``: bounded, ~2 s at most
    with a live viewer): raised there, it would leave run.mcap unfinished and no metrics.json."""
    if STOP.is_set() and not CLOSING.is_set():
        raise KeyboardInterrupt
    STOP.set()


# distribution -> the module whose __version__ it is (every one of them is imported by a run)
_VERSION_MODULES = {"sphere-track": "sphere_track", "casadi": "casadi", "numpy": "numpy", "scipy": None,
                    "hydra-core": "hydra", "mcap": "mcap"}


@functools.cache
def _versions() -> dict[str, str]:
    """The versions a run records: the imported modules' own ``__version__`` (looking each
    distribution up in the installed metadata cost ~40 ms a run), SciPy's from its version file
    (a run never imports SciPy itself: plant/dopri5.py), the metadata for anything else."""
    out = {"python": platform.python_version()}
    for dist, module in _VERSION_MODULES.items():
        version = getattr(sys.modules.get(module or ""), "__version__", None) or (
            _scipy_version() if dist == "scipy" else None)
        if not isinstance(version, str):
            from importlib import metadata  # here: its import alone is ~15 ms of every run's start

            try:
                version = metadata.version(dist)
            except metadata.PackageNotFoundError:
                version = "not installed"
        out[dist] = version
    return out


def _scipy_version() -> str | None:
    """``scipy.version.version`` read from SciPy's install without importing the package."""
    import re
    from importlib.util import find_spec

    try:
        spec = find_spec("scipy")
        text = Path(spec.origin).with_name("version.py").read_text() if spec and spec.origin else ""
    except (OSError, ValueError, ImportError):
        return None
    found = re.search(r'^version\s*=\s*["\']([^"\']+)["\']', text, re.M)
    return found.group(1) if found else None


class LinkLostExit(BaseException):
    """Carries a lost robot link out of Hydra's task wrapper (which would turn an Exception into
    exit code 1) to the CLI, which reports it in one line with exit code 3."""


class BadBuildExit(BaseException):
    """Carries a ConfigError that only building a single run finds (a user planner's ``dt_s`` not
    a multiple of the control period, known once it is built) out of Hydra's task wrapper to the
    CLI: one line and exit code 2, as for the ones the schema finds.  In a sweep it stays the
    job's error: the launcher records it and runs the other jobs."""


RESUME_ENV = "SPHERE_TRACK_RESUME"


def _complete_metrics(out_dir: Path, digest: str) -> dict | None:
    """metrics.json of a run dir that already holds a finished run of this config, else None.

    A finished run of another config (the sweep resumed with other overrides, or an edited conf/
    file) is not this job's result: it is run again, and the log says why.  Before, it was kept,
    and the dir's .hydra/config.yaml, which Hydra rewrites for the job, then named a config the
    metrics were not made with.  A metrics.json without a digest (written before sphere-track
    recorded one) is kept, as it was then."""
    path = out_dir / "metrics.json"
    try:
        metrics = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(metrics, dict) and metrics.get("complete") is True):
        return None
    if metrics.get(DIGEST_KEY, digest) != digest:
        log.warning("--resume: the finished run in %s was made with another config; running it again", out_dir)
        return None
    return metrics


def _write_failed(out_dir: Path, exc: BaseException) -> None:
    """failed.json: the error of a job that raised, for the sweep summary and `report`."""
    info = {"error": str(exc).splitlines()[0] if str(exc) else type(exc).__name__,
            "type": type(exc).__name__, "traceback": traceback.format_exc(limit=8)}
    tmp = out_dir / "failed.json.tmp"
    tmp.write_text(json.dumps(info, indent=2) + "\n")
    tmp.replace(out_dir / "failed.json")


class StoppedByCluster(RuntimeError):
    """A submitit job's run stopped by SIGTERM (scancel, the job's time limit): an error of that
    job, as a job that raised is.  Not the KeyboardInterrupt a run on a terminal ends with: submitit
    writes a job's outcome only for an Exception, and the sweep's parent then waited 15 s (its
    ``_results_timeout_s``, for a shared filesystem's lag) for a result file that would never come
    before it called the task cancelled.  Raised, the job's failed.json and its outcome are written
    at once, and the sweep's summary names the stop."""


def _in_cluster_job() -> bool:
    return bool(os.environ.get("SUBMITIT_FOLDER")) and threading.current_thread() is threading.main_thread()


def _stop_on_sigterm_in_cluster_jobs() -> None:
    """In a submitit job (SLURM, or its local mode) SIGTERM is how the cluster says stop: scancel,
    the time limit.  submitit's own handler only logs it, and the job is killed KillWait seconds
    later with run.mcap half-written.  Stop at the next planner step instead, as a run does on a
    terminal: metrics.json with complete: false and a closed log, then ``StoppedByCluster``.
    (submitit sets SUBMITIT_FOLDER in the job; other launchers keep their own signal handling.)"""
    import signal

    if _in_cluster_job():
        signal.signal(signal.SIGTERM, request_stop)


def run_task(cfg: DictConfig) -> dict:
    """Build, run, and write metrics.json (and run.mcap) into Hydra's output dir.

    With SPHERE_TRACK_RESUME=1 (set by `run --resume`), a run dir that already holds a complete
    metrics.json is left as it is and its metrics returned.  A job that raises leaves failed.json
    {error, type, traceback} and re-raises, so Hydra records it; the launcher's other jobs go on."""
    from hydra.core.hydra_config import HydraConfig

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    _stop_on_sigterm_in_cluster_jobs()
    plain = to_plain(cfg)
    digest = config_digest(plain)
    if os.environ.get(RESUME_ENV) == "1":
        done = _complete_metrics(out_dir, digest)
        if done is not None:
            return done  # nothing logged: run.log must stay as the finished run left it
    out_dir.mkdir(parents=True, exist_ok=True)
    # A run dir holds one attempt's outputs: a retry's earlier failure is history, and so is an
    # earlier run's metrics.json, which would otherwise stand beside this attempt's run.mcap if
    # this one fails (an exception leaves no metrics.json), and a later --resume would keep it.
    (out_dir / "failed.json").unlink(missing_ok=True)
    (out_dir / "metrics.json").unlink(missing_ok=True)
    try:
        return _run(cfg, plain, digest, out_dir)
    except LinkLostExit as exc:
        _write_failed(out_dir, exc)
        raise
    except Exception as exc:
        _write_failed(out_dir, exc)
        if _is_config_error(exc) and _single_run():
            # run.log keeps it (INFO: the console shows warnings up); the CLI prints the one line
            log.info("job refused: %s: %s", type(exc).__name__, exc)
            raise BadBuildExit(str(exc)) from None
        log.error("job failed: %s: %s", type(exc).__name__, exc)
        raise


def _is_config_error(exc: BaseException) -> bool:
    from sphere_track.schema.errors import ConfigError

    return isinstance(exc, ConfigError)


def _single_run() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.get().mode == RunMode.RUN


def _run(cfg: DictConfig, plain: dict, digest: str, out_dir: Path) -> dict:
    from sphere_track.experiment import build, run, write_metrics
    from sphere_track.interfaces import LinkLost

    digest = {DIGEST_KEY: digest}
    components = build(plain)
    from sphere_track.experiment import open_log

    writer = open_log(plain, out_dir / "run.mcap" if plain.get("log_mcap", True) else None)
    if writer is not None and writer.live_urls:
        print(f"live: Foxglove WebSocket at {', '.join(writer.live_urls)} (Open connection → Foxglove WebSocket)",
              file=sys.stderr, flush=True)
    if writer is not None:
        writer.metadata("run", {
            "config": OmegaConf.to_yaml(cfg, resolve=True),
            "git_commit": this_code(),
            **{f"version.{k}": v for k, v in _versions().items()},
        })
    show = shows_progress(plain)
    label = " ".join(str(components.labels[k]) for k in ("planner", "terrain", "trajectory", "uncertainty"))
    with _progress_bar(show, label, components.trajectory.t_end) as progress:
        try:
            result = run(components, log=writer, should_stop=STOP.is_set, progress=progress)
        except (KeyboardInterrupt, LinkLost) as exc:
            partial = getattr(exc, "result", None)
            if partial is not None:
                write_metrics(out_dir / "metrics.json", {**partial.metrics, **digest})
            if isinstance(exc, LinkLost):
                raise LinkLostExit(str(exc)) from None
            if STOP.is_set() and _in_cluster_job():
                at = f" at t = {partial.metrics['sim_time_s']:.1f} s" if partial is not None else ""
                raise StoppedByCluster(f"stopped{at} by SIGTERM (scancel, or the job's time limit)") from None
            raise
        finally:
            if writer is not None:
                CLOSING.set()
                try:
                    writer.close()
                finally:
                    CLOSING.clear()
    write_metrics(out_dir / "metrics.json", {**result.metrics, **digest})
    log.info("metrics: %s", result.metrics)
    return result.metrics


def shows_progress(plain: dict) -> bool:
    """Whether a run draws its progress bar: ``progress: true``, not switched off by
    ``SPHERE_TRACK_NO_PROGRESS=1``, and a terminal to draw on (piped or captured, rich would only
    leave an empty line where the transient bar was)."""
    return (bool(plain.get("progress", True)) and os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1"
            and sys.stdout.isatty())


@contextlib.contextmanager
def _progress_bar(show: bool, label: str, t_end: float):
    """The run's progress bar (rich, transient) as a ``progress(t_s)`` callable; None when it is
    not shown (rich's progress module is not even imported then: ~20 ms of a run's start)."""
    if not show:
        yield None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(
        TextColumn("[bold]{task.description}"), BarColumn(),
        TextColumn("{task.completed:5.1f}/{task.total:.1f} s sim"), TimeRemainingColumn(),
        transient=True,
    ) as bar:
        task = bar.add_task(label, total=t_end)
        yield lambda t: bar.update(task, completed=min(t, t_end))
