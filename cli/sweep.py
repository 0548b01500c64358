"""Sweep bookkeeping, seen from the parent process: which jobs are done, running, failed or skipped.

Every launcher (basic, joblib, submitit) runs a job in a process of its own, so the parent cannot
be told anything in memory; it reads the run dirs instead.  A job's state follows from the files
``sphere_track.cli.task.run_task`` leaves there (``metrics.json`` with ``complete: true`` → done, ``failed.json``
→ failed) and from their modification times relative to the sweep's start, so that run dirs left by
an earlier invocation into the same sweep dir are told apart from this one's work (with
``--resume`` those are the skipped jobs).

On a SLURM cluster (``hydra/launcher=slurm``) the files alone cannot tell a job waiting in the
queue from one not yet submitted, nor see a job the cluster cancelled or killed: there the counts of
pending, running and finished jobs come from the cluster itself (``squeue`` and ``sacct`` over the
array jobs submitit recorded under the sweep's ``.submitit/``), and the files add which finished
jobs failed or were skipped.

The pure parts (``classify``, ``time_left_s``, ``Counts``, ``expand_task_ids``, ``parse_states``,
``fill_vanished``, ``tally``, ``merge``) are separate from the file scanning, the cluster commands and the Rich
display, so they can be tested without a sweep or a cluster.
"""

from __future__ import annotations

import json
import re
import subprocess
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.text import Text

from sphere_track.numbers import is_number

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
    job_id: str = ""              # hydra.job.id: on SLURM the array task ("12_3") that ran this dir
    log_at: float | None = None   # run.mcap

    @property
    def failed_after_metrics(self) -> bool:
        """failed.json as new as the dir's metrics.json or newer: those metrics are an earlier
        run's, and the dir's last job failed (a dir older versions left: ``run_task`` now removes
        both files before a job runs)."""
        metrics_at = self.complete_at if self.complete_at is not None else self.incomplete_at
        return self.failed_at is not None and metrics_at is not None and self.failed_at >= metrics_at


@dataclass
class Counts:
    total: int
    done: int = 0
    skipped: int = 0
    failed: int = 0
    running: int = 0
    queued: int | None = None   # pending as the cluster counts them (queued or not yet submitted); None = not known

    @property
    def finished(self) -> int:
        return self.done + self.skipped + self.failed

    @property
    def pending(self) -> int:
        if self.queued is not None:
            return self.queued
        return max(self.total - self.finished - self.running, 0)


def classify(job: JobFiles, since: float, resume: bool) -> str:
    """done | skipped | failed | running | stale for one run dir of a sweep started at `since`.

    "stale" is a leftover of an earlier invocation that this one has not (yet) touched.  A job
    run again into a dir that holds an earlier finished run, and failing, left that run's
    metrics.json beside its own failed.json (``run_task`` now removes both before it runs; a dir
    an earlier sphere-track left may still hold the pair): the newer file is this invocation's
    word; killed, beside the log it rewrote."""
    if (job.failed_at is not None and job.failed_at >= since
            and (job.complete_at is None or job.failed_after_metrics)):
        return "failed"
    if (job.complete_at is not None and job.complete_at < since and job.log_at is not None
            and job.log_at >= since and job.log_at > job.complete_at):
        # an earlier run's metrics.json beside a log this invocation wrote after it: the job ran
        # again and has left no result (yet, or ever: a worker killed)
        return "running"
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


# --- the cluster's view: SLURM array jobs --------------------------------------------------

# Job states as squeue/sacct print them (sbatch(1), "JOB STATE CODES"), by what they mean for a sweep.
PENDING_STATES = frozenset({"PENDING", "CONFIGURING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED",
                            "RESV_DEL_HOLD", "RESIZING", "SPECIAL_EXIT"})
RUNNING_STATES = frozenset({"RUNNING", "COMPLETING", "SIGNALING", "STAGE_OUT", "SUSPENDED", "STOPPED"})
# Every other state is final; all but COMPLETED mean the cluster ended the job before it returned
# (CANCELLED, TIMEOUT, FAILED, OUT_OF_MEMORY, NODE_FAIL, PREEMPTED, BOOT_FAIL, DEADLINE, ...).

_TASK_RANGE = re.compile(r"^(\d+)_\[([^\]]+)\]$")


def expand_task_ids(job_id: str) -> list[str]:
    """One id per array task: ``"12_[0-2,5%2]"`` (sacct's way of printing tasks still pending,
    ``%2`` the array's throttle) → ``["12_0", "12_1", "12_2", "12_5"]``; other ids as they are."""
    m = _TASK_RANGE.match(job_id.strip())
    if not m:
        return [job_id.strip()]
    base, spec = m.group(1), m.group(2).split("%", 1)[0]
    out = []
    for part in spec.split(","):
        lo, _, hi = part.partition("-")
        out += [f"{base}_{i}" for i in range(int(lo), int(hi or lo) + 1)]
    return out


def parse_states(text: str) -> dict[str, str]:
    """``ID|STATE`` lines (``sacct -P -o JobID,State``, ``squeue -o %i|%T``) → task id → state.
    sacct writes a cancel as ``CANCELLED by 0``: the first word is the state."""
    out: dict[str, str] = {}
    for line in text.splitlines():
        job_id, sep, state = line.partition("|")
        if not sep or not state.strip():
            continue
        for task in expand_task_ids(job_id):
            out[task] = state.split()[0].rstrip("+").upper()
    return out


@dataclass(frozen=True)
class ClusterCounts:
    pending: int = 0
    running: int = 0
    completed: int = 0
    ended: int = 0                 # final, but not COMPLETED: the cluster stopped the job
    states: tuple = ()             # (state, n) pairs, for the summary

    @property
    def known(self) -> int:
        return self.pending + self.running + self.completed + self.ended


def tally(states: dict[str, str]) -> ClusterCounts:
    """The array tasks' states summed up (array parents without a task index are left out when
    their tasks are listed: sacct may print both)."""
    arrays = {k.split("_", 1)[0] for k in states if "_" in k}
    tasks = {k: v for k, v in states.items() if "_" in k or k not in arrays}
    by_state = Counter(tasks.values())
    pending = sum(n for s, n in by_state.items() if s in PENDING_STATES)
    running = sum(n for s, n in by_state.items() if s in RUNNING_STATES)
    completed = by_state.get("COMPLETED", 0)
    ended = sum(by_state.values()) - pending - running - completed
    return ClusterCounts(pending, running, completed, ended, tuple(sorted(by_state.items())))


def merge(states: dict[str, str], files: dict[str, str], total: int) -> Counts:
    """The progress counts with the cluster's word on pending, running and finished.

    `states`: task id → the cluster's state; `files`: task id → what its run dir says
    (``classify``).  A job that raised is COMPLETED for SLURM (Hydra catches the error inside the
    job), so for a completed task the run dir tells done, skipped (``--resume``: complete before)
    or failed (failed.json, or stopped early); a task the cluster ended (cancelled, timed out,
    killed) is failed whatever it left.  Jobs not yet submitted count as pending."""
    c = Counts(total=total, queued=0)
    arrays = {k.split("_", 1)[0] for k in states if "_" in k}
    known = 0
    for task, state in states.items():
        if "_" not in task and task in arrays:
            continue  # an array's own record, its tasks listed
        known += 1
        if state in PENDING_STATES:
            c.queued += 1
        elif state in RUNNING_STATES:
            c.running += 1
        elif state != "COMPLETED" or files.get(task) == "failed":
            c.failed += 1
        elif files.get(task) == "skipped":
            c.skipped += 1
        else:
            c.done += 1  # done, or its files not yet visible here (a shared filesystem's lag)
    c.queued += max(total - known, 0)
    return c


_JOB_DIR = re.compile(r"^(\d+)(?:_(\d+))?$")


def submitted_jobs(roots: list[Path], since: float) -> tuple[list[str], list[str]]:
    """The SLURM jobs submitit recorded in these folders (its ``%j`` subdirs: ``12`` for an
    array, ``12_3`` for its task 3) that were made at or after `since` — this invocation's, not
    an earlier one's that ``--resume`` follows: (job ids, task ids)."""
    ids: set[str] = set()
    tasks: set[str] = set()
    for root in roots:
        try:
            entries = list(root.iterdir())
        except OSError:
            continue
        for e in entries:
            m = _JOB_DIR.match(e.name)
            t = _mtime(e)
            if m and e.is_dir() and t is not None and t >= since:
                ids.add(m.group(1))
                if m.group(2) is not None:
                    tasks.add(e.name)
    return sorted(ids, key=int), sorted(tasks, key=lambda k: tuple(int(x) for x in k.split("_")))


def fill_vanished(states: dict[str, str], tasks: list[str] | set[str]) -> dict[str, str]:
    """States for the array tasks that neither ``squeue -t all`` nor sacct lists.

    SLURM (22.05) keeps an array's pending tasks in one record until each starts.  A task
    cancelled before it started leaves no trace of its own: while other tasks of the array still
    run, it is in neither the controller's job list nor the accounting database (once the rest of
    the array is cancelled too, the array's own record says CANCELLED for them).  A submitted task
    that neither lists is therefore one the cluster dropped before it ran: CANCELLED, or the
    state of its array's own record when that is final and not COMPLETED.  That record may be a
    task that ran: sacct lists a task under the bare array id for a moment before it writes the
    task's index (seen: ``12|CANCELLED by 0`` for task 1, then ``12_0|RUNNING 12_1|CANCELLED``),
    and a task that never ran did not complete.  Call this only with a ``squeue -t all`` answer in
    `states`: without it, a task the controller still holds would look dropped."""
    out = dict(states)
    for task in tasks:
        if task in out:
            continue
        parent = out.get(task.split("_", 1)[0], "")
        named = parent and parent != "COMPLETED" and parent not in PENDING_STATES | RUNNING_STATES
        out[task] = parent if named else "CANCELLED"
    return out


def _query(cmd: list[str]) -> str | None:
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout if res.returncode == 0 else None


def queue_states(job_ids: list[str] | set[str]) -> dict[str, str] | None:
    """Task id → state from the controller (``squeue -t all``: queued, running, and finished
    within the last MinJobAge, 300 s by default); None if it does not answer."""
    out = _query(["squeue", "-h", "-r", "-t", "all", "-j", ",".join(sorted(job_ids)), "-o", "%i|%T"])
    return None if out is None else parse_states(out)


def cluster_states(job_ids: list[str], tasks: list[str] = ()) -> dict[str, str] | None:
    """Task id → state for these jobs: sacct for every task the accounting has recorded, then the
    controller's view on top (fresher), then `tasks` neither lists (``fill_vanished``); None if
    neither command answers (no SLURM client here, or the controller is down)."""
    if not job_ids:
        return {}
    acct = _query(["sacct", "-n", "-X", "-P", "-j", ",".join(job_ids), "-o", "JobID,State"])
    queue = queue_states(job_ids)
    if acct is None and queue is None:
        return None
    states = parse_states(acct or "")
    states.update(queue or {})
    return fill_vanished(states, tasks) if queue is not None else states


def cluster_view(roots: list[Path], since: float) -> tuple[list[str], dict[str, str]] | None:
    """This invocation's SLURM jobs under `roots` and their tasks' states; None when the cluster
    does not answer."""
    ids, tasks = submitted_jobs(roots, since)
    states = cluster_states(ids, tasks)
    return None if states is None else (ids, states)


def install_array_aware_watcher() -> None:
    """Make submitit see the array tasks SLURM dropped before they ran (``fill_vanished``).

    submitit learns a job's end from sacct alone; for such a task sacct has no line, so submitit
    calls it UNKNOWN and waits for it forever (a sweep with a task cancelled while queued would
    never return).  Its SLURM jobs share one watcher object (``SlurmJob.watcher``): this swaps in
    a subclass that, after submitit's own reading of sacct, asks ``squeue -t all`` about the
    tasks sacct did not list.  A task it marks done that did produce a result still returns that
    result: submitit reads the result file before it believes a state.

    Such a task never ran, so it will never write a result: submitit's wait for the result file
    of a job that ended without one (``_results_timeout_s``, 15 s, for a shared filesystem's lag)
    is skipped for it, and the sweep reports it 15 s sooner (per task, in order); a job that ran
    keeps the wait."""
    from submitit.slurm import slurm

    class ArrayAwareWatcher(slurm.SlurmInfoWatcher):
        def read_info(self, string):  # noqa: ANN001 - submitit's signature
            info = super().read_info(string)
            missing = {j for j in self._registered - self._finished if "_" in j and j not in info}
            queue = queue_states({j.split("_", 1)[0] for j in missing}) if missing else None
            if queue is None:
                return info
            states = {k: v["State"].split()[0] for k, v in info.items() if v.get("State")}
            states.update(queue)
            filled = fill_vanished(states, missing)
            _NEVER_STARTED.update(j for j in missing if j not in states)  # neither lists it: dropped
            for j in missing:
                info[j] = {"JobID": j, "State": filled[j], "NodeList": ""}
            return info

    if type(slurm.SlurmJob.watcher).__name__ != ArrayAwareWatcher.__name__:
        slurm.SlurmJob.watcher = ArrayAwareWatcher(delay_s=slurm.SlurmJob.watcher._delay_s)
    if not isinstance(slurm.SlurmJob.__dict__.get("_results_timeout_s"), property):
        wait_s = slurm.SlurmJob._results_timeout_s
        slurm.SlurmJob._results_timeout_s = property(lambda job: 0 if job.job_id in _NEVER_STARTED else wait_s)


_NEVER_STARTED: set[str] = set()  # array tasks SLURM dropped before they ran (install_array_aware_watcher)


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
                    incomplete_at, failed_at, error, error_type, _job_id(run_dir / ".hydra" / "hydra.yaml"),
                    _mtime(run_dir / "run.mcap"))


_HYDRA_JOB_ID = re.compile(r"^  job:\n(?:    .*\n)*?    id: '?([^'\n]*)'?$", re.M)
_job_ids: dict[tuple[Path, int], str] = {}


def _job_id(hydra_yaml: Path) -> str:
    """hydra.job.id from a run dir's .hydra/hydra.yaml (searched, not parsed: the monitor reads
    every run dir once a second), cached while the file is unchanged."""
    try:
        key = (hydra_yaml, hydra_yaml.stat().st_mtime_ns)
    except OSError:
        return ""
    if key not in _job_ids:
        try:
            m = _HYDRA_JOB_ID.search(hydra_yaml.read_text())
        except OSError:
            return ""
        _job_ids[key] = m.group(1) if m else ""
    return _job_ids[key]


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
    cluster: dict | None = None   # SLURM: {"jobs": [array job ids], "states": {state: n tasks}}

    @property
    def ok(self) -> bool:
        return not self.failed and len(self.done) + len(self.skipped) >= self.total


def _ended_note(cluster: ClusterCounts | None) -> str:
    """What the cluster says about jobs it ended, e.g. " (cluster: 2 CANCELLED)"."""
    if cluster is None:
        return ""
    ended = [f"{n} {state}" for state, n in cluster.states
             if state not in PENDING_STATES | RUNNING_STATES and state != "COMPLETED"]
    return f" (cluster: {', '.join(ended)})" if ended else ""


def summarize(sweep_dir: Path, total: int, since: float, resume: bool, wall_s: float,
              launcher: str = "", overrides: list[str] | None = None,
              cluster: tuple[list[str], ClusterCounts] | None = None) -> Summary:
    """The sweep's outcome once the launcher has returned.  A job that started but left neither
    metrics.json nor failed.json died without a word (killed, out of memory, a cluster time
    limit): it counts as failed.  So do jobs that never started at all.  `cluster` (SLURM: the
    array jobs and their tasks' states) is recorded, and names what the cluster did to such jobs."""
    ids, cl = cluster if cluster is not None else ([], None)
    s = Summary(str(sweep_dir), total, wall_s=round(wall_s, 1), launcher=launcher,
                overrides=list(overrides or []),
                cluster=None if cl is None else {"jobs": ids, "states": dict(cl.states)})
    note = _ended_note(cl)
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
            s.failed.append({"job": j.name, "error": "no metrics.json: the process died or timed out" + note,
                             "type": "Lost"})
    accounted = len(s.done) + len(s.skipped) + len(s.failed)
    if accounted < total:
        s.failed.append({"job": f"{total - accounted} job(s)", "error": "never started" + (note or " (launcher error?)"),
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
    """One line of counts; with the cluster's view (``c.queued`` known) it names the pending jobs."""
    parts = [f"{label}: {c.done + c.skipped}/{c.total} done"]
    if c.skipped:
        parts.append(f"{c.skipped} skipped")
    parts.append(f"{c.running} running")
    if c.queued is not None:
        parts.append(f"{c.queued} pending")
    parts += [f"{c.failed} failed",
              f"{_duration(elapsed_s)} elapsed", f"~{_duration(time_left_s(c, elapsed_s))} left"]
    return ", ".join(parts)


class SweepMonitor:
    """A background thread that re-reads the sweep dirs every `period_s` and shows the counts: a
    Rich live line on a terminal, else one plain line whenever a count changes (for logs).

    With `cluster_roots` (the submitit folders of a SLURM sweep) the counts of pending, running
    and finished jobs are the cluster's (``merge``), polled once a second as submitit itself does."""

    def __init__(self, sweep_dirs: list[Path], total: int, resume: bool, console: Console,
                 label: str = "sweep", period_s: float = 0.5, enabled: bool = True,
                 cluster_roots: list[Path] | None = None) -> None:
        self.sweep_dirs, self.total, self.resume = sweep_dirs, total, resume
        self.console, self.label, self.enabled = console, label, enabled
        self.cluster_roots = cluster_roots
        self.period_s = max(period_s, 1.0) if cluster_roots else period_s
        self.since = time.time()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def cluster(self) -> tuple[list[str], ClusterCounts] | None:
        """This sweep's SLURM jobs and their tasks' states summed up (None: not a cluster sweep,
        or the cluster does not answer)."""
        view = cluster_view(self.cluster_roots, self.since) if self.cluster_roots else None
        return None if view is None else (view[0], tally(view[1]))

    def counts(self) -> Counts:
        jobs = [j for d in self.sweep_dirs for j in scan(d)]
        view = cluster_view(self.cluster_roots, self.since) if self.cluster_roots else None
        if view is None:
            return count(jobs, self.total, self.since, self.resume)
        files = {j.job_id: classify(j, self.since, self.resume) for j in jobs if j.job_id}
        return merge(view[1], files, self.total)

    def wait_for_cluster(self, poll_s: float = 1.0, settle_s: float = 10.0) -> None:
        """Until none of this sweep's tasks is pending or running.  Hydra's submitit launcher
        collects results in order and raises at the first job the cluster ended (a cancel, a
        time limit), leaving the later ones unwatched: they still finish, and are counted.

        A task stopped by the cluster (its run dir's failed.json: ``StoppedByCluster``) ends
        normally, at once, and SLURM may still call it COMPLETED for a moment before its
        accounting says CANCELLED (seen under load): for those, the cluster's final word is
        waited for too, up to ``settle_s``."""
        deadline = None
        while True:
            view = cluster_view(self.cluster_roots, self.since) if self.cluster_roots else None
            if view is None:
                return
            c = tally(view[1])
            if c.pending + c.running == 0:
                stopped = {j.job_id for d in self.sweep_dirs for j in scan(d) if j.error_type == "StoppedByCluster"}
                if not any(view[1].get(t) == "COMPLETED" for t in stopped):
                    return
                deadline = deadline if deadline is not None else time.monotonic() + settle_s
                if time.monotonic() >= deadline:
                    return
            time.sleep(poll_s)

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
                elif (c.done, c.skipped, c.failed, c.running, c.queued) != last:
                    self.console.print(line, highlight=False, soft_wrap=True)
                    last = (c.done, c.skipped, c.failed, c.running, c.queued)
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
    cluster_root: Path | None = None  # SLURM launchers: the folder submitit makes a subdir per job id in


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
    cfg = compose(fixed, hydra_args, with_hydra=True, cached=True)  # the disk cache of composed configs
    params = OmegaConf.select(cfg, "hydra.sweeper.params") or {}
    swept = [f"{k}={v}" for k, v in params.items()]
    jobs = sweep_jobs(swept + overrides)
    try:
        sweep_dir = Path(str(OmegaConf.select(cfg, "hydra.sweep.dir")))
    except Exception:  # noqa: BLE001 - an interpolation only the job can resolve: use the default's shape
        sweep_dir = Path("runs") / f"{dt.datetime.now():%Y-%m-%d/%H-%M-%S}_sweep"
    launcher = str(OmegaConf.select(cfg, "hydra.runtime.choices")["hydra/launcher"])
    target = str(OmegaConf.select(cfg, "hydra.launcher._target_", default="") or "")
    root = _submitit_root(cfg, sweep_dir) if target.endswith("SlurmLauncher") else None
    return Plan(jobs, sweep_dir, launcher, root)


def _submitit_root(cfg, sweep_dir: Path) -> Path | None:
    """The folder submitit makes one ``<job id>`` subdir per job in (``submitit_folder`` is
    ``.../%j``), with the sweep dir as resolved by `plan`; None for another shape of folder,
    which leaves the progress to the run dirs alone."""
    from omegaconf import OmegaConf

    node = cfg.hydra.launcher._get_node("submitit_folder")
    raw = str(node._value()) if node is not None else ""
    raw = raw.replace("${hydra.sweep.dir}", str(sweep_dir))
    if "${" in raw:
        try:
            raw = str(OmegaConf.select(cfg, "hydra.launcher.submitit_folder"))
        except Exception:  # noqa: BLE001 - an interpolation only the job can resolve
            return None
    folder = Path(raw)
    return folder.parent if folder.name == "%j" else None


def covering(jobs: list[list[str]]) -> list[list[str]]:
    """The jobs that between them hold every override value of the sweep at least once.

    Validating a job composes its config (Hydra's compose is the cost, a few tenths of a second),
    so a 155-job sweep would spend a minute before starting.  A bad value (unknown option, wrong
    type) is bad in any job that holds it, so one job per value catches it before anything is
    written."""
    seen: set[str] = set()
    out = []
    for job in jobs:
        new = set(job) - seen
        if new:
            out.append(job)
            seen |= new
    return out


# --- a multirun, watched ----------------------------------------------------------------------

from sphere_track.cli.exit_codes import EXIT_FAILED, EXIT_INTERRUPTED  # noqa: E402


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else ""


def run_sweep(entry, p: Plan, overrides: list[str], resume: bool, console: Console) -> int:
    """Call Hydra's multirun `entry` with a live count of its jobs, then write sweep.json and one
    line per failed job; returns the exit code (0, 1 if any job failed, 130 if interrupted).

    Hydra launches every job of the batch and raises only afterwards (SystemExit(1) from its
    error reporting), so a failing job is recorded here, not fatal to the others.  The
    environment the jobs see (resumed or not, no progress bars) is set for the sweep and put back
    after it: left set, a later sweep in the same process resumed while its summary did not."""
    import os

    from sphere_track.cli.task import RESUME_ENV

    saved = {k: os.environ.get(k) for k in ("SPHERE_TRACK_NO_PROGRESS", RESUME_ENV)}
    try:
        return _run_sweep(entry, p, overrides, resume, console)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_sweep(entry, p: Plan, overrides: list[str], resume: bool, console: Console) -> int:
    import os

    from sphere_track.cli.task import RESUME_ENV

    show = os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1"
    os.environ["SPHERE_TRACK_NO_PROGRESS"] = "1"  # workers: one sweep display, not N run bars
    # inherited by the launchers' worker processes; "0", not unset: a value inherited from the
    # caller's environment must not resume a sweep the summary counts as not resumed
    os.environ[RESUME_ENV] = "1" if resume else "0"
    t0 = time.time()
    code = 0
    roots = [p.cluster_root] if p.cluster_root is not None else None
    launcher_error = ""
    user_full_error = os.environ.get("HYDRA_FULL_ERROR") == "1"
    if roots:
        install_array_aware_watcher()
        # submitit's errors (a job the cluster ended, sbatch refusing the sweep) come from no user
        # frame, so Hydra would print its whole stack; let them reach this function instead, which
        # names them in one line.
        os.environ["HYDRA_FULL_ERROR"] = "1"
    with SweepMonitor([p.sweep_dir], len(p.jobs), resume, console, enabled=show, cluster_roots=roots) as monitor:
        try:
            entry()
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else EXIT_FAILED
        except KeyboardInterrupt:
            code = EXIT_INTERRUPTED
        except Exception as exc:  # noqa: BLE001 - only with roots (HYDRA_FULL_ERROR set above)
            if not roots or user_full_error:
                raise
            code = EXIT_FAILED
            launcher_error = f"{type(exc).__name__}: {_first_line(exc)}"
        finally:
            if roots and not user_full_error:
                os.environ.pop("HYDRA_FULL_ERROR", None)
        if code != EXIT_INTERRUPTED and roots:
            # Also after success: a task whose result is in is still RUNNING for SLURM until its
            # process has exited, and the summary records the cluster's final word.
            try:
                monitor.wait_for_cluster()
            except KeyboardInterrupt:
                code = EXIT_INTERRUPTED
    cluster = monitor.cluster()
    s = summarize(p.sweep_dir, len(p.jobs), monitor.since, resume, time.time() - t0, p.launcher, overrides,
                  cluster=cluster)
    path = write_summary(p.sweep_dir, s)
    if code == EXIT_INTERRUPTED and cluster is not None and cluster[1].pending + cluster[1].running:
        # Submitit's jobs outlive this process: say so, and how to stop them or pick them up.
        console.print(f"interrupted: {cluster[1].pending + cluster[1].running} job(s) still queued or running "
                      f"on the cluster (scancel {' '.join(cluster[0])} stops them; --resume picks up the finished)",
                      highlight=False, soft_wrap=True)
    console.print(f"sweep: {len(s.done)} done, {len(s.skipped)} skipped, {len(s.failed)} failed of {s.total} "
                  f"in {s.wall_s:.0f} s ({p.launcher}); summary: {path}", highlight=False, soft_wrap=True)
    for f in s.failed:
        console.print(f"[bold red]failed:[/] {f['job']}: {f['type']}: {f['error']}", highlight=False, soft_wrap=True)
    known = {f"{f['type']}: {f['error']}" for f in s.failed}
    if launcher_error and launcher_error not in known and "UncompletedJobError" not in launcher_error:
        # not one job's error (those are listed above) nor submitit's "no output" for a job the
        # cluster ended (named above with the cluster's state): the launcher itself failed
        console.print(f"[bold red]launcher:[/] {launcher_error}", highlight=False, soft_wrap=True)
    print_results(p.sweep_dir, console, monitor.since, resume)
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
    return format(value, spec) if is_number(value) else str(value)


def print_results(sweep_dir: Path, console: Console, since: float | None = None, resume: bool = False) -> None:
    """A table of every job's labels and headline indicators (from its metrics.json), then the
    command that builds the report of the sweep.  With ``since`` (the sweep's start) the run dirs
    an earlier sweep left in the dir (``classify``: stale) are counted, not listed as this one's."""
    from rich.table import Table

    table = Table(title=f"results: {sweep_dir}", title_justify="left")
    for col in ("job", "planner", "terrain", "trajectory", "Δu", "seed"):
        table.add_column(col, overflow="fold")
    for _, head, spec in RESULT_COLUMNS:  # numbers never squeezed to "…": labels fold first
        table.add_column(head, justify="right", no_wrap=True, min_width=6)
    table.add_column("status", overflow="fold")
    rows = earlier = 0
    for d in sorted(run_dirs(sweep_dir), key=lambda d: _natural(d.name)):
        job = read_job(d)
        state = classify(job, since, resume) if since is not None else None
        if state == "stale":
            earlier += 1
            continue
        try:
            m = json.loads((d / METRICS_FILE).read_text())
        except (OSError, ValueError):
            m = None
        if job.failed_after_metrics:
            m = None  # an earlier run's metrics: this dir's last job failed
        if state in ("failed", "running") and isinstance(m, dict) and m.get("complete"):
            m = None  # an earlier run's: this sweep's job ran again and left no result (killed)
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
    if earlier:
        console.print(f"{earlier} run dir{'s' if earlier > 1 else ''} of an earlier sweep in {sweep_dir} not listed "
                      "(the report of the dir reads them too)", highlight=False, soft_wrap=True)
    console.print(f"next: sphere-track report {sweep_dir}", highlight=False, soft_wrap=True)
