"""Sweep bookkeeping, seen from the parent process: which jobs are done, running, failed or skipped.

Every launcher (basic, joblib, submitit) runs a job in a process of its own, so the parent cannot
be told anything in memory; it reads the run dirs instead.  A job's state follows from the files
``sphere_track.cli.task.run_task`` leaves there (``metrics.json`` with ``complete: true`` → done, ``failed.json``
→ failed) and from their modification times relative to the sweep's start, so that run dirs left by
an earlier invocation into the same sweep dir are told apart from this one's work (with
``--resume`` those are the skipped jobs).

The pure part (``classify``, ``time_left_s``, ``Counts``) is separate from the file scanning and
from the Rich display, so the estimate can be tested without a sweep.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.text import Text

SWEEP_FILE = "sweep.json"
FAILED_FILE = "failed.json"
METRICS_FILE = "metrics.json"


@dataclass(frozen=True)
class JobFiles:
    """What a run dir holds, as far as bookkeeping cares (mtimes in seconds since the epoch)."""

    name: str
    started_at: float | None      # .hydra/ written by Hydra when it launches the job
    complete_at: float | None     # metrics.json with complete: true
    incomplete_at: float | None   # metrics.json with complete: false (stopped or link lost)
    failed_at: float | None       # failed.json
    error: str = ""
    error_type: str = ""


@dataclass
class Counts:
    total: int
    done: int = 0
    skipped: int = 0
    failed: int = 0
    running: int = 0

    @property
    def finished(self) -> int:
        return self.done + self.skipped + self.failed

    @property
    def pending(self) -> int:
        return max(self.total - self.finished - self.running, 0)


def classify(job: JobFiles, since: float, resume: bool) -> str:
    """done | skipped | failed | running | stale for one run dir of a sweep started at `since`.

    "stale" is a leftover of an earlier invocation that this one has not (yet) touched."""
    if job.complete_at is not None:
        if job.complete_at >= since:
            return "done"
        return "skipped" if resume else "stale"
    if job.failed_at is not None and job.failed_at >= since:
        return "failed"
    if job.incomplete_at is not None and job.incomplete_at >= since:
        return "failed"  # stopped before the end inside this sweep: it did not produce a result
    if job.started_at is not None and job.started_at >= since:
        return "running"
    return "stale"


def count(jobs: list[JobFiles], total: int, since: float, resume: bool) -> Counts:
    c = Counts(total=total)
    for j in jobs:
        state = classify(j, since, resume)
        if state != "stale":
            setattr(c, state, getattr(c, state) + 1)
    return c


def time_left_s(c: Counts, elapsed_s: float) -> float | None:
    """Remaining wall time at the rate jobs have finished so far in this sweep (skipped jobs cost
    nothing and are left out of the rate); None before the first job finishes."""
    worked = c.done + c.failed
    if worked == 0:
        return None
    return elapsed_s / worked * (c.total - c.finished)


# --- reading run dirs -----------------------------------------------------------------------


def _mtime(path: Path) -> float | None:
    try:
        return path.stat().st_mtime
    except OSError:
        return None


def read_job(run_dir: Path) -> JobFiles:
    complete_at = incomplete_at = failed_at = None
    error = error_type = ""
    m = run_dir / METRICS_FILE
    t = _mtime(m)
    if t is not None:
        try:
            ok = json.loads(m.read_text()).get("complete") is True
        except (OSError, ValueError):
            ok = False  # half-written by a foreign tool: treat as not a result
        complete_at, incomplete_at = (t, None) if ok else (None, t)
    f = run_dir / FAILED_FILE
    failed_at = _mtime(f)
    if failed_at is not None:
        try:
            info = json.loads(f.read_text())
            error, error_type = str(info.get("error", "")), str(info.get("type", ""))
        except (OSError, ValueError):
            error = "unreadable failed.json"
    return JobFiles(run_dir.name, _mtime(run_dir / ".hydra" / "config.yaml"), complete_at,
                    incomplete_at, failed_at, error, error_type)


def run_dirs(sweep_dir: Path) -> list[Path]:
    """The job dirs of a sweep: its subdirs Hydra wrote a config into (skips .submitit, report)."""
    if not sweep_dir.is_dir():
        return []
    return sorted(p for p in sweep_dir.iterdir() if (p / ".hydra").is_dir())


def scan(sweep_dir: Path) -> list[JobFiles]:
    return [read_job(p) for p in run_dirs(sweep_dir)]


# --- the summary ----------------------------------------------------------------------------


@dataclass
class Summary:
    sweep_dir: str
    total: int
    done: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)   # {job, error, type}
    wall_s: float = 0.0
    launcher: str = ""
    overrides: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed and len(self.done) + len(self.skipped) >= self.total


def summarize(sweep_dir: Path, total: int, since: float, resume: bool, wall_s: float,
              launcher: str = "", overrides: list[str] | None = None) -> Summary:
    """The sweep's outcome once the launcher has returned.  A job that started but left neither
    metrics.json nor failed.json died without a word (killed, out of memory, a cluster time
    limit): it counts as failed.  So do jobs that never started at all."""
    s = Summary(str(sweep_dir), total, wall_s=round(wall_s, 1), launcher=launcher,
                overrides=list(overrides or []))
    for j in scan(sweep_dir):
        state = classify(j, since, resume)
        if state == "done":
            s.done.append(j.name)
        elif state == "skipped":
            s.skipped.append(j.name)
        elif state == "failed":
            s.failed.append({"job": j.name, "error": j.error or "stopped before the trajectory's end",
                             "type": j.error_type or "Incomplete"})
        elif state == "running":
            s.failed.append({"job": j.name, "error": "no metrics.json: the process died or timed out",
                             "type": "Lost"})
    accounted = len(s.done) + len(s.skipped) + len(s.failed)
    if accounted < total:
        s.failed.append({"job": f"{total - accounted} job(s)", "error": "never started (launcher error?)",
                         "type": "NotStarted"})
    return s


def write_summary(sweep_dir: Path, s: Summary) -> Path:
    sweep_dir.mkdir(parents=True, exist_ok=True)
    path = sweep_dir / SWEEP_FILE
    data = {**asdict(s), "counts": {"total": s.total, "done": len(s.done), "skipped": len(s.skipped),
                                    "failed": len(s.failed)}}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)
    return path


# --- the live display -----------------------------------------------------------------------


def _duration(s: float | None) -> str:
    if s is None:
        return "?"
    s = int(round(s))
    return f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"


def status_line(c: Counts, elapsed_s: float, label: str = "sweep") -> str:
    parts = [f"{label}: {c.done + c.skipped}/{c.total} done"]
    if c.skipped:
        parts.append(f"{c.skipped} skipped")
    parts += [f"{c.running} running", f"{c.failed} failed",
              f"{_duration(elapsed_s)} elapsed", f"~{_duration(time_left_s(c, elapsed_s))} left"]
    return ", ".join(parts)


class SweepMonitor:
    """A background thread that re-reads the sweep dirs every `period_s` and shows the counts: a
    Rich live line on a terminal, else one plain line whenever a count changes (for logs)."""

    def __init__(self, sweep_dirs: list[Path], total: int, resume: bool, console: Console,
                 label: str = "sweep", period_s: float = 0.5, enabled: bool = True) -> None:
        self.sweep_dirs, self.total, self.resume = sweep_dirs, total, resume
        self.console, self.label, self.period_s, self.enabled = console, label, period_s, enabled
        self.since = time.time()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def counts(self) -> Counts:
        jobs = [j for d in self.sweep_dirs for j in scan(d)]
        return count(jobs, self.total, self.since, self.resume)

    def _loop(self) -> None:
        last = ""
        live = Live(Text(""), console=self.console, transient=True) if self.console.is_terminal else None
        if live is not None:
            live.start()
        try:
            while not self._stop.wait(self.period_s):
                c = self.counts()
                line = status_line(c, time.time() - self.since, self.label)
                if live is not None:
                    live.update(Text(line))
                elif (c.done, c.skipped, c.failed, c.running) != last:
                    self.console.print(line, highlight=False, soft_wrap=True)
                    last = (c.done, c.skipped, c.failed, c.running)
        finally:
            if live is not None:
                live.stop()

    def __enter__(self) -> "SweepMonitor":
        # File mtimes come from the kernel's coarse clock, a few ms behind time.time(): without
        # the margin a job's first file could look older than the sweep.
        self.since = time.time() - 0.05
        if self.enabled:
            self._thread = threading.Thread(target=self._loop, name="sweep-monitor", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)


# --- the plan: what a multirun will launch, before anything is launched ----------------------


@dataclass
class Plan:
    jobs: list[list[str]]     # each job's overrides (config sweeps and command line, as Hydra merges them)
    sweep_dir: Path           # resolved now, so the parent can watch it while the jobs write into it
    launcher: str             # the chosen hydra/launcher option (basic, joblib, submitit_local, ...)


def plan(overrides: list[str], hydra_args=None) -> Plan:
    """The jobs of `run -m OVERRIDES`: the config's ``hydra.sweeper.params`` (an experiment file's
    sweep) extended by the command line, a later key replacing an earlier one as in Hydra's basic
    sweeper; and the sweep dir with ``${now:...}`` resolved once, here."""
    import datetime as dt

    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from sphere_track.compose import compose, sweep_jobs

    # A sweep value (a,b / range()) cannot be composed; its first job's value composes the same
    # config tree, which is all that is read here (sweeper params, sweep dir, launcher).
    first = [str(j) for j in sweep_jobs(overrides)[0]] if overrides else []
    parsed = OverridesParser.create().parse_overrides(overrides)
    fixed = [o for o, p in zip(overrides, parsed) if not p.is_sweep_override()]
    fixed += [j for j in first if j not in fixed]
    cfg = compose(fixed, hydra_args, with_hydra=True)
    params = OmegaConf.select(cfg, "hydra.sweeper.params") or {}
    swept = [f"{k}={v}" for k, v in params.items()]
    jobs = sweep_jobs(swept + overrides)
    try:
        sweep_dir = Path(str(OmegaConf.select(cfg, "hydra.sweep.dir")))
    except Exception:  # noqa: BLE001 - an interpolation only the job can resolve: use the default's shape
        sweep_dir = Path("runs") / f"{dt.datetime.now():%Y-%m-%d/%H-%M-%S}_sweep"
    launcher = str(OmegaConf.select(cfg, "hydra.runtime.choices")["hydra/launcher"])
    return Plan(jobs, sweep_dir, launcher)


def covering(jobs: list[list[str]]) -> list[list[str]]:
    """The jobs that between them hold every override value of the sweep at least once.

    Validating a job composes and builds its components (≈0.5 s); a 36-job experiment sweep
    would spend half a minute before starting.  A bad value (unknown option, wrong type) is bad in
    any job that holds it, so one job per value is enough to catch it before anything is written."""
    seen: set[str] = set()
    out = []
    for job in jobs:
        new = set(job) - seen
        if new:
            out.append(job)
            seen |= new
    return out


# --- a multirun, watched ----------------------------------------------------------------------

EXIT_FAILED = 1
EXIT_INTERRUPTED = 130


def run_sweep(entry, p: Plan, overrides: list[str], resume: bool, console: Console) -> int:
    """Call Hydra's multirun `entry` with a live count of its jobs, then write sweep.json and one
    line per failed job; returns the exit code (0, 1 if any job failed, 130 if interrupted).

    Hydra launches every job of the batch and raises only afterwards (SystemExit(1) from its
    error reporting), so a failing job is recorded here, not fatal to the others."""
    import os

    from sphere_track.cli.task import RESUME_ENV

    show = os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1"
    os.environ["SPHERE_TRACK_NO_PROGRESS"] = "1"  # workers: one sweep display, not N run bars
    if resume:
        os.environ[RESUME_ENV] = "1"  # inherited by the launchers' worker processes
    t0 = time.time()
    code = 0
    with SweepMonitor([p.sweep_dir], len(p.jobs), resume, console, enabled=show) as monitor:
        try:
            entry()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else EXIT_FAILED
        except KeyboardInterrupt:
            code = EXIT_INTERRUPTED
    s = summarize(p.sweep_dir, len(p.jobs), monitor.since, resume, time.time() - t0, p.launcher, overrides)
    path = write_summary(p.sweep_dir, s)
    console.print(f"sweep: {len(s.done)} done, {len(s.skipped)} skipped, {len(s.failed)} failed of {s.total} "
                  f"in {s.wall_s:.0f} s ({p.launcher}); summary: {path}", highlight=False, soft_wrap=True)
    for f in s.failed:
        console.print(f"[bold red]failed:[/] {f['job']}: {f['type']}: {f['error']}", highlight=False, soft_wrap=True)
    print_results(p.sweep_dir, console)
    if code == EXIT_INTERRUPTED:
        return code
    return EXIT_FAILED if (s.failed or code) else 0



# --- the results, one row per job, and what to run next ---------------------------------------

RESULT_COLUMNS = (("t_r", "t_r (s)", ".2f"), ("d_m", "d_m (m)", ".4f"), ("d_mr", "d_mr (m)", ".4f"),
                  ("d_fp", "d_fp (m)", ".4f"), ("planner_ms_p50", "step p50 (ms)", ".1f"))


def _natural(text: str) -> list:
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text)]


def _cell(value, spec: str) -> str:
    if value is None:
        return "None"  # the indicator does not exist for the run (e.g. t_r never reached)
    return format(value, spec) if isinstance(value, (int, float)) and not isinstance(value, bool) else str(value)


def print_results(sweep_dir: Path, console: Console) -> None:
    """A table of every job's labels and headline indicators (from its metrics.json), then the
    command that builds the report of the sweep."""
    from rich.table import Table

    table = Table(title=f"results: {sweep_dir}", title_justify="left")
    for col in ("job", "planner", "terrain", "trajectory", "Δu", "seed"):
        table.add_column(col, overflow="fold")
    for _, head, spec in RESULT_COLUMNS:  # numbers never squeezed to "…": labels fold first
        table.add_column(head, justify="right", no_wrap=True, min_width=6)
    table.add_column("status", overflow="fold")
    rows = 0
    for d in sorted(run_dirs(sweep_dir), key=lambda d: _natural(d.name)):
        try:
            m = json.loads((d / METRICS_FILE).read_text())
        except (OSError, ValueError):
            m = None
        if not isinstance(m, dict):
            status = "failed" if (d / FAILED_FILE).is_file() else "no result"
            table.add_row(d.name.split("_", 1)[0], *[""] * (5 + len(RESULT_COLUMNS)), status)
            rows += 1
            continue
        labels = [str(m.get(k, "")) for k in ("planner", "terrain", "trajectory", "uncertainty", "seed")]
        cells = [_cell(m.get(k), f) for k, _, f in RESULT_COLUMNS]
        table.add_row(d.name.split("_", 1)[0], *labels, *cells, "complete" if m.get("complete") else "incomplete")
        rows += 1
    if rows:
        # a log file has no width: do not squeeze the table to the 80 columns of a non-terminal
        wide = console if console.is_terminal else Console(file=console.file, width=max(console.width, 140),
                                                           highlight=False)
        wide.print(table)
    console.print(f"next: sphere-track report {sweep_dir}", highlight=False, soft_wrap=True)
