"""Runs under a directory → one record per run, every indicator recomputed from its run.mcap.

A run dir is any directory holding ``run.mcap``.  metrics.json is read only for the one thing
the log cannot say by itself: whether the loop reached the trajectory's end (``complete``); a run
without it (killed with SIGKILL) is incomplete by definition.  The labels, the indicator
parameters and the provenance come from the "run" metadata record (the resolved config).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from sphere_track import metrics
from sphere_track.report.series import RunSeries, indicators_of, run_series
from sphere_track.report.topics import read_report_log

LABELS = ("planner", "terrain", "trajectory", "uncertainty", "seed")


@dataclass
class Run:
    path: Path                          # the run dir
    labels: dict                        # planner, terrain, trajectory, uncertainty, seed
    indicators: dict[str, float | None]
    series: RunSeries
    params: metrics.MetricParams
    complete: bool
    why_incomplete: str = ""
    config_yaml: str = ""
    provenance: dict[str, str] = field(default_factory=dict)  # git commit, versions

    @property
    def condition(self) -> tuple[str, str, str]:
        return (self.labels["terrain"], self.labels["trajectory"], self.labels["uncertainty"])

    @property
    def sim_time_s(self) -> float:
        """Simulated time covered, as metrics.json counts it: the last sample plus its interval."""
        return logged_time_s(self.series.t)


def logged_time_s(t: np.ndarray) -> float:
    """The simulated time pose times ``t`` cover: the last sample plus its interval."""
    if t.size < 2:
        return 0.0
    return float(t[-1] + np.median(np.diff(t)))


@dataclass(frozen=True)
class Failure:
    """A job that raised: its run dir and the error it left in failed.json."""

    path: Path
    error: str
    type: str


@dataclass
class Collection:
    runs: list[Run]
    skipped: list[tuple[Path, str]]     # (run.mcap, one-line reason)
    warnings: list[str]
    failed: list[Failure] = field(default_factory=list)


def _files_named(root: Path, name: str) -> list[Path]:
    """Every file called ``name`` under root, in path order, through symbolic links to
    directories too: a dir of links to the runs one wants to compare is a usual way to gather
    them, and ``Path.rglob`` (Python < 3.13) does not enter a linked dir, so such a dir had "no
    runs".  A directory reached twice (a link to a dir also under root, a link loop) is walked
    once, and a file reached by two paths is kept once, so no run is counted twice."""
    from sphere_track.linked_walk import walk_linked

    found: dict[str, Path] = {}
    for here, real, files in walk_linked(root):
        if name in files and os.path.isfile(os.path.join(here, name)):
            found.setdefault(os.path.join(real, name), Path(here) / name)
    return sorted(found.values())


def find_logs(root: Path) -> list[Path]:
    """Every run.mcap under root (root itself may be a run dir), in a stable order."""
    if (root / "run.mcap").is_file():
        return [root / "run.mcap"]
    return _files_named(root, "run.mcap")


def find_failures(root: Path) -> list[Failure]:
    """Every failed job under root, from the failed.json each leaves (cli.task writes them)."""
    out = []
    for f in _files_named(root, "failed.json"):
        try:
            info = json.loads(f.read_text())
            out.append(Failure(f.parent, str(info.get("error", "")), str(info.get("type", ""))))
        except (OSError, ValueError):
            out.append(Failure(f.parent, "unreadable failed.json", ""))
    return out


def _completion(run_dir: Path, complete_file: bool, sim_time_s: float, tolerance_s: float) -> tuple[bool, str]:
    """Whether the run in this log reached the trajectory's end, by the dir's metrics.json; a
    metrics.json is this log's only if it covers the log's simulated time: a job run again into
    a dir that failed mid-run (an exception, not a stop: no metrics.json of its own) leaves the
    earlier finished run's metrics.json beside its own shorter log.  ``tolerance_s``: half a
    sample (the two times are the same sum of the same sample times, but for a robot's clock,
    whose intervals jitter around the 20 ms metrics.json adds)."""
    mpath = run_dir / "metrics.json"
    if not complete_file:
        return False, "log cut short (process killed?)"
    if not mpath.is_file():
        return False, "no metrics.json (run did not finish)"
    try:
        m = json.loads(mpath.read_text())
        done = m.get("complete") is True
    except (OSError, ValueError, AttributeError):
        return False, "unreadable metrics.json"
    if not done:
        return False, "stopped before the trajectory's end"
    logged = m.get("sim_time_s")
    if isinstance(logged, (int, float)) and abs(float(logged) - sim_time_s) > tolerance_s:
        return False, (f"the log covers {sim_time_s:.2f} s, its dir's metrics.json {float(logged):.2f} s: "
                       "metrics.json is an earlier run's (this one failed?)")
    return True, ""


# The resolved config in a log's metadata is YAML written by OmegaConf; libyaml's parser under
# PyYAML's own safe constructor and resolver reads it to the same values ~8x faster than the
# pure-Python parser (17 -> 2 ms a run: the report reads one per run, twice).
_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def config_of(text: str):
    """A run's resolved config (YAML text) as ``yaml.safe_load`` reads it."""
    return yaml.load(text, Loader=_SAFE_LOADER)


def read_one(mcap: Path) -> tuple[Run, str | None]:
    """One run from its log; the second value is a warning to show (None if clean).
    Raises ValueError (one line) if nothing usable can be read."""
    try:
        log = read_report_log(mcap)  # the report's topics only (report/topics.py)
    except Exception as exc:  # noqa: BLE001 - any failure to read means: skip this file
        raise ValueError(f"unreadable MCAP ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from None
    meta = log.metadata.get("run", {})
    cfg = config_of(meta.get("config", "")) or {}
    if not isinstance(cfg, dict) or "planner" not in cfg:
        raise ValueError("no run metadata (resolved config) in the log")
    try:
        series = run_series(log)
    except (ValueError, KeyError) as exc:
        raise ValueError(str(exc)) from None
    params = metrics.MetricParams.from_config(cfg.get("metrics", {}))
    labels = {
        "planner": str(cfg["planner"]["name"]),
        "terrain": str(cfg["terrain"]["name"]),
        "trajectory": str(cfg["trajectory"]["name"]),
        "uncertainty": str(cfg["uncertainty"]["name"]),
        "seed": int(cfg.get("seed", 0)),
    }
    half_sample = float(np.median(np.diff(series.t))) / 2 if series.t.size >= 2 else 0.0
    complete, why = _completion(mcap.parent, log.complete_file, logged_time_s(series.t), half_sample)
    warning = None
    if not log.complete_file:
        warning = (f"{mcap}: truncated log, recovered {series.t[-1]:.1f} s up to the last whole chunk; "
                   "marked incomplete")
    run = Run(
        path=mcap.parent, labels=labels, indicators=indicators_of(series, params), series=series,
        params=params, complete=complete, why_incomplete=why, config_yaml=meta.get("config", ""),
        provenance={k: v for k, v in meta.items() if k != "config"},
    )
    return run, warning


Mapper = Callable[..., list]
"""``mapper(fn, items, on_each=None)`` → ``[fn(*args) for args in items]``, in order, calling
``on_each(done, total)`` as items finish: ``serial_map`` here, or a process pool's (``cli.pool``),
so the report can spread its reading and rendering over workers without knowing of processes."""


def serial_map(fn: Callable, items: list[tuple], on_each: Callable[[int, int], None] | None = None) -> list:
    out = []
    for i, args in enumerate(items):
        out.append(fn(*args))
        if on_each is not None:
            on_each(i + 1, len(items))
    return out


def read_or_reason(mcap: Path) -> tuple[Run | None, str | None, str | None]:
    """``read_one`` as one picklable task: (run, warning, None), or (None, None, why skipped)."""
    try:
        run, warning = read_one(mcap)
    except ValueError as exc:
        return None, None, str(exc)
    return run, warning, None


Preread = dict[str, tuple[int, int, tuple]]
"""A log already read: its resolved path → (size, mtime in ns, ``read_or_reason``'s result)."""


def _stamp(mcap: Path) -> tuple[int, int]:
    st = mcap.stat()
    return st.st_size, st.st_mtime_ns


def preread_entry(mcap: Path) -> tuple[str, tuple[int, int, tuple]]:
    """One ``Preread`` item: the log read now, keyed so ``collect`` uses it only for this very
    file (same path, size and modification time)."""
    stamp = _stamp(mcap)  # before reading: a file changing meanwhile gets a newer mtime
    return str(mcap.resolve()), (*stamp, read_or_reason(mcap))


def _from_preread(mcap: Path, preread: Preread) -> tuple | None:
    hit = preread.get(str(mcap.resolve()))
    if hit is None or hit[:2] != _stamp(mcap):
        return None
    run, warning, reason = hit[2]
    if run is not None:
        run = dataclasses.replace(run, path=mcap.parent)  # the path as found under root
    return run, warning, reason


def collect(root: Path, on_progress: Callable[[int, int], None] | None = None,
            mapper: Mapper = serial_map, preread: Preread | None = None) -> Collection:
    """Read every run under root, each log once; an unreadable log is skipped with a reason,
    never fatal.  ``mapper`` may read the logs in other processes (the order stays the files').
    ``preread`` holds logs read already (`paper` reads each run's right after the run, in the
    worker that ran it): those are taken as read, unless the file has changed since."""
    logs = find_logs(root)
    known = {m: _from_preread(m, preread) for m in logs} if preread else {}
    todo = [m for m in logs if known.get(m) is None]
    fresh = dict(zip(todo, mapper(read_or_reason, [(m,) for m in todo], on_progress)))
    runs, skipped, warnings = [], [], []
    for mcap, (run, warning, reason) in ((m, known.get(m) or fresh[m]) for m in logs):
        if run is None:
            skipped.append((mcap, reason))
            continue
        runs.append(run)
        if warning:
            warnings.append(warning)
    return Collection(runs=runs, skipped=skipped, warnings=warnings, failed=find_failures(root))


def frame(runs: Iterable[Run]) -> pd.DataFrame:
    """One row per run: labels, the eight indicators, completeness, sim time, path."""
    rows = []
    for r in runs:
        rows.append({**r.labels, **r.indicators, "complete": r.complete, "sim_time_s": r.sim_time_s,
                     "planner_ms_p50": float(np.percentile(r.series.step_ms, 50)) if r.series.step_ms.size else None,
                     "path": str(r.path)})
    cols = [*LABELS, *metrics.INDICATORS, "complete", "sim_time_s", "planner_ms_p50", "path"]
    return pd.DataFrame(rows, columns=cols)
