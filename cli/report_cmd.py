"""`sphere-track report` (tables, figures and documents from run logs) and `sphere-track paper`
(the paper's whole experiment set, then its report).

`paper` runs the union of the paper's sweeps (conf/experiment/table1, table2, varied; with
``--seeds K`` every seed) in ONE pool of ``--jobs`` worker processes (``cli.pool``), each running
many jobs: the workers start and import once, every job is Hydra's own job in a worker
(``cli.pool_jobs``: the run dirs and their files are those of a Hydra multirun), and the report
that follows reads the logs and renders its figures in the same workers.  A job that fails leaves
the others running; Ctrl-C stops the runs in flight at their next planner step and exits 130.
The set is a union of three Cartesian products (Hydra's basic sweeper sweeps one), so each sweep
keeps its own sweep dir, sweep.json and job numbering.  One display
(``sphere_track.cli.sweep.SweepMonitor``) counts the jobs done, running and failed across the
three, with the time left; with ``--seeds K`` the report adds mean ± 95 % t-intervals over seeds
and the paired VAN-MPC comparison on d_m.

``--launcher joblib|slurm|local`` runs each sweep instead as its own Hydra multirun in a child
process (the joblib launcher, or one SLURM array job per sweep, or submitit's local mode), one
sweep after the other, and builds the report in this process.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

err = Console(stderr=True, soft_wrap=True, highlight=False)
out = Console(soft_wrap=True, highlight=False)

from sphere_track.cli.exit_codes import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED  # noqa: E402

PAPER_SWEEPS = ("table1", "table2", "varied")
PAPER_LAUNCHERS = ("pool", "joblib", "slurm", "local")  # our worker pool (cli/pool.py); hydra/launcher options: joblib, a SLURM cluster, submitit's local mode


def _bad(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(EXIT_BAD_INPUT)


def _progress() -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err, transient=True,
                    disable=os.environ.get("SPHERE_TRACK_NO_PROGRESS") == "1" or not err.is_terminal)


def build(root: Path, dest: Path, style: str = "screen", mapper=None, preread=None) -> "object":
    """The report of root into dest, with a progress bar and one warning line per bad log;
    ``mapper`` (a worker pool's ``starmap``) reads the logs and renders the figures in its workers;
    ``preread``: logs the pool's jobs read already (``report.collect.collect``)."""
    from sphere_track.report.collect import serial_map
    from sphere_track.report.document import build_report

    with _progress() as bar:
        tasks: dict[str, int] = {}

        def step(phase: str, done: int, total: int) -> None:
            if phase not in tasks:
                tasks[phase] = bar.add_task(phase, total=total)
            bar.update(tasks[phase], completed=done, total=total)

        rep = build_report(root, dest, progress=step, style=style, mapper=mapper or serial_map, preread=preread)
    for f in rep.collection.failed:  # first: a failed job is a hole in the tables
        err.print(f"[bold red]failed job:[/] {f.path}: {f.type}: {f.error}")
    _warn_skipped(rep.collection.skipped)
    for line in rep.collection.warnings:
        err.print(f"[yellow]warning:[/] {line}")
    return rep


def _warn_skipped(skipped) -> None:
    """One warning line per log the report could not read, with why."""
    for path, why in skipped:
        err.print(f"[yellow]warning:[/] skipped {path}: {why}")


def _print_paired(rep) -> None:
    """The paired d_m comparison on the console: the question a seed sweep is run to answer."""
    from rich.table import Table as RichTable

    from sphere_track.report import seed_tables as S

    if rep.seeds is None or not rep.seeds.pairs or rep.seeds.max_seeds < 2:
        return
    t = RichTable(title="VAN-MPC vs each planner, d_m paired over seeds (Δ < 0: VAN-MPC closer)",
                  title_justify="left")
    rows = [S.pair_cells(p) for p in rep.seeds.pairs]
    # each number keeps its whole width (an 80-column terminal cut the CI to "[-4.86E-0…"): the
    # headers and the condition and planner names wrap instead
    for i, h in enumerate(S.pair_header()):
        if i < 2:
            t.add_column(h, justify="left", overflow="fold")
        else:
            t.add_column(h, justify="right", min_width=max(len(r[i]) for r in rows))
    for r in rows:
        t.add_row(*r)
    out.print(t)


def _print_claims(rep) -> None:
    """'claims held k/n' for each variant the runs hold (report/claims.py)."""
    for board in getattr(rep, "claims", []) or []:
        out.print(board.summary())


def report(
    directory: Path = typer.Argument(..., help="A run dir or a sweep dir (searched recursively for run.mcap)."),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Output dir (default DIR/report)."),
    style: str = typer.Option("screen", "--style", help="Figures: paper (IEEE column widths, TrueType fonts, for print) or screen."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="Worker processes that read the logs and render the figures (1: this process)."),
) -> None:
    """Rebuild the paper's tables and figures from the runs' MCAP logs: tables/, figures/, report.md, report.html."""
    from sphere_track.report.style import STYLES

    if style not in STYLES:
        _bad(f"unknown --style {style!r} (choose: {', '.join(STYLES)})")
    from sphere_track.report.collect import find_failures, find_logs
    from sphere_track.report.document import NoRuns

    if directory.exists() and not directory.is_dir():  # e.g. the run.mcap itself: "no such directory" misled
        _bad(f"not a directory: {directory} (give the run dir or sweep dir that holds the run.mcap files)")
    if not directory.is_dir():
        _bad(f"no such directory: {directory}")
    if not find_logs(directory):
        for f in find_failures(directory):  # a sweep whose every job failed still says why
            err.print(f"[bold red]failed job:[/] {f.path}: {f.type}: {f.error}")
        _bad(f"no runs (run.mcap) under {directory}")
    dest = out_dir or directory / "report"
    pool = None
    try:
        if jobs > 1:
            from sphere_track.cli.pool import WorkerPool
            from sphere_track.cli.pool_jobs import PRELOAD, worker_init

            pool = WorkerPool(jobs, init=worker_init, preload=PRELOAD)
        rep = build(directory, dest, style, pool.starmap if pool is not None else None)
    except NoRuns as exc:
        _warn_skipped(exc.skipped)  # why no log could be read: the error alone did not say
        _bad(str(exc))
    except OSError as exc:
        _bad(f"cannot write the report into {dest}: {exc.strerror or exc}")
    except KeyboardInterrupt:
        err.print("interrupted: the report is not complete")
        raise typer.Exit(EXIT_INTERRUPTED)
    finally:
        if pool is not None:
            pool.close()
    runs = rep.collection.runs
    n_inc = sum(not r.complete for r in runs)
    _print_paired(rep)
    _print_claims(rep)
    out.print(f"report: {dest / 'report.html'} ({len(runs)} runs, {n_inc} incomplete, "
              f"{len(rep.collection.skipped)} skipped, {len(rep.collection.failed)} failed jobs)")


# --- paper ------------------------------------------------------------------------------------


def _sweep_params(name: str) -> dict[str, str]:
    from sphere_track.compose import experiment_sweep

    return experiment_sweep(name)


def _plan(name: str, extra: list[str], add_planners: list[str] | None = None) -> tuple[list[str], int, list[str]]:
    """Overrides for one sweep, its number of jobs, and the terrains left out because conf/terrain
    lacks them (another part of the project may not have written them yet)."""
    from sphere_track.compose import group_choices, sweep_jobs

    from sphere_track.compose import UserError

    params = _sweep_params(name)
    if add_planners and "planner" in params:  # the user's planners beside the paper's
        theirs = [p.strip() for p in params["planner"].split(",")]
        again = sorted({p for p in add_planners if p in theirs or add_planners.count(p) > 1})
        if again:  # run twice at the same seeds, a cell would read as a mean over two seeds
            raise UserError(f"--add-planner {', '.join(again)}: already in {name}'s planners "
                            f"({', '.join(theirs)}) or given twice; add planners of your own")
        params["planner"] = ",".join([params["planner"], *add_planners])
    have = set(group_choices().get("terrain", []))
    missing: list[str] = []
    overrides: list[str] = []
    if "terrain" in params:
        wanted = [t.strip() for t in params["terrain"].split(",")]
        missing = [t for t in wanted if t not in have]
        kept = [t for t in wanted if t in have]
        if not kept:
            return [], 0, missing
        if missing:
            overrides.append(f"terrain={','.join(kept)}")
    given = {o.split("=", 1)[0].lstrip("+~") for o in extra}
    if add_planners and "planner" in params and "planner" not in given:
        overrides.append(f"planner={params['planner']}")  # replaces the experiment's list, in its place
    swept = [f"{k}={v}" for k, v in params.items() if k not in given and k != "terrain"]
    if "terrain" in params and "terrain" not in given:
        swept.append(f"terrain={','.join(kept)}")
    n_jobs = len(sweep_jobs(swept + extra))
    return overrides, n_jobs, missing


def _plans(names: list[str], extra: list[str], seed_override: list[str], add_planner: list[str],
           hydra_args) -> tuple[list, dict[str, float]]:
    """Each sweep's overrides and number of jobs, checked before anything runs: per sweep, jobs
    that between them hold every value of the extra overrides (``covering``, as `run -m` checks a
    sweep; one job when nothing extra is swept), and one per added planner, composed and checked
    against the schema (through the config cache `run` uses: a config composed and checked before
    is not again); each sweep's run length, so the pool starts the longest runs first.  Exits 2
    on a bad input."""
    from sphere_track.cli.sweep import covering
    from sphere_track.compose import UserError, sweep_jobs, validate

    plans = []
    t_end: dict[str, float] = {}
    try:
        # a swept extra value (trajectory.t_end=10,-1) is checked too: it used to be left out of
        # the check, so its jobs ran and failed (exit 1) instead of exit 2 before any run
        extra_jobs = covering(sweep_jobs(extra)) if extra else [[]]
        for name in names:
            overrides, n, missing = _plan(name, extra + seed_override, add_planner)
            if missing:
                err.print(f"[yellow]warning:[/] {name}: terrain {', '.join(missing)} not in conf/terrain, "
                          f"{'sweep skipped' if n == 0 else 'those rows left out'}")
            if n == 0:
                continue
            for job in extra_jobs:
                plain = validate([f"experiment={name}", *job], hydra_args, cached=True)
                t_end[name] = max(t_end.get(name, 0.0), float((plain.get("trajectory") or {}).get("t_end") or 0.0))
            for p in add_planner:
                validate([f"experiment={name}", *extra_jobs[0], f"planner={p}"], hydra_args, cached=True)
            plans.append((name, overrides, n))
    except UserError as exc:
        _bad(str(exc))
    if not plans:
        _bad("nothing to run (no sweep has its terrains in conf/terrain)")
    return plans, t_end


def paper(
    ctx: typer.Context,
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Output dir (default runs/paper-<date-time>)."),
    jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Local worker processes (the pool, or the joblib launcher)."),
    seeds: int = typer.Option(1, "--seeds", "-s", min=1, help="Seeds per condition and planner (0..K-1)."),
    only: Optional[str] = typer.Option(None, "--only", help="Comma list of sweeps to run: table1,table2,varied (default all)."),
    resume: bool = typer.Option(False, "--resume", help="Into an existing --out: skip runs that are already complete."),
    add_planner: list[str] = typer.Option([], "--add-planner", help="A planner of yours to run beside the paper's (repeatable; with -cd DIR for its config)."),
    style: str = typer.Option("screen", "--style", help="Report figures: paper (IEEE column widths, for print) or screen."),
    launcher: str = typer.Option("pool", "--launcher", help="pool: every run of every sweep, then the report, in one "
                                 "pool of --jobs local worker processes; joblib: one Hydra multirun per sweep with "
                                 "the joblib launcher (the former way); slurm: one SLURM array job per sweep "
                                 "(conf/hydra/launcher/slurm.yaml; its keys as extra arguments, e.g. "
                                 "hydra.launcher.partition=cpu); local: submitit's local mode."),
) -> None:
    """Run the paper's whole experiment set (Table I, Table II, varied terrain) in parallel, then build its report.

    Extra arguments are Hydra overrides applied to every run, e.g. `trajectory.t_end=10`."""
    from sphere_track.compose import UserError, split_hydra_flags

    from sphere_track.report.style import STYLES

    if style not in STYLES:
        _bad(f"unknown --style {style!r} (choose: {', '.join(STYLES)})")
    try:
        extra, hydra_args = split_hydra_flags(list(ctx.args))
    except UserError as exc:
        _bad(str(exc))
    names = [n.strip() for n in only.split(",")] if only else list(PAPER_SWEEPS)
    unknown = [n for n in names if n not in PAPER_SWEEPS]
    if unknown:
        _bad(f"unknown sweep '{unknown[0]}' (choose from: {', '.join(PAPER_SWEEPS)})")
    if launcher not in PAPER_LAUNCHERS:
        _bad(f"unknown launcher '{launcher}' (choose from: {', '.join(PAPER_LAUNCHERS)})")
    if launcher == "pool" and any(o.lstrip("+~").startswith("hydra/launcher=") for o in extra):
        _bad("the pool runs the jobs itself: leave hydra/launcher out, or choose --launcher joblib|slurm|local")
    dest = out_dir or Path("runs") / f"paper-{dt.datetime.now():%Y-%m-%d_%H-%M-%S}"
    seed_override = [f"seed=range(0,{seeds})"] if seeds > 1 else ["seed=0"]
    pool = None
    on_term = signal.getsignal(signal.SIGTERM)
    made_dest = not dest.exists()
    if launcher == "pool":
        from sphere_track.cli.pool import WorkerPool
        from sphere_track.cli.pool_jobs import PRELOAD, worker_init
        from sphere_track.cli.task import RESUME_ENV

        # SIGTERM (a batch system's stop) means what Ctrl-C does: the runs in flight stop, exit 130
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        # The pool starts first: its fork server's imports (~2 s of CPU, once for all workers:
        # cli/pool.py) then overlap this process's checks and multirun composes instead of
        # following them.
        dest.mkdir(parents=True, exist_ok=True)
        env = {"SPHERE_TRACK_NO_PROGRESS": "1", RESUME_ENV: "1" if resume else "0"}
        pool = WorkerPool(jobs, env=env, log_path=dest / "pool.log", init=worker_init, preload=PRELOAD)
    try:
        plans, t_end = _plans(names, extra, seed_override, add_planner, hydra_args)
    except BaseException as exc:  # a bad input (typer.Exit), or Ctrl-C before any run started
        if pool is not None:
            pool.close()
            signal.signal(signal.SIGTERM, on_term)
            if made_dest:  # nothing ran: no output dir left behind
                shutil.rmtree(dest, ignore_errors=True)
        if isinstance(exc, KeyboardInterrupt):
            err.print("interrupted before any run started")
            raise typer.Exit(EXIT_INTERRUPTED) from None
        raise
    dest.mkdir(parents=True, exist_ok=True)
    total = sum(n for _, _, n in plans)
    where = {"pool": f"a pool of {jobs} processes", "joblib": f"{jobs} processes per sweep (joblib)"}.get(
        launcher, f"the {launcher} launcher")
    out.print(f"paper: {total} runs on {where} into {dest}")
    t0 = time.perf_counter()
    show = os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1"
    stats: dict = {}
    preread: dict = {}  # the logs the pool's jobs read right after their runs
    try:
        if pool is not None:
            failed = _run_pool(pool, plans, dest, seed_override + extra, hydra_args, resume, t_end, total, show, stats,
                               preread)
        else:
            failed = _run_sweeps(plans, dest, launcher, jobs, extra, seed_override, hydra_args, resume, total, show)
        run_s = time.perf_counter() - t0
        mapper = pool.starmap if pool is not None else None
        from sphere_track.report.document import NoRuns  # build imports it: no extra cost

        try:
            rep = build(dest, dest / "report", style, mapper, preread) if any(dest.rglob("run.mcap")) else None
        except KeyboardInterrupt:
            err.print(f"interrupted while building the report; `sphere-track report {dest}` builds it")
            raise typer.Exit(EXIT_INTERRUPTED)
        except NoRuns as exc:  # every run's log unreadable: the runs failed, say why (exit 1 below)
            _warn_skipped(exc.skipped)
            err.print(f"[bold red]error:[/] {exc}: no report built")
            rep = None
    except KeyboardInterrupt:  # between the pool's own handling (set-up, summaries)
        _interrupted(dest)
    finally:
        if pool is not None:
            pool.close()
        signal.signal(signal.SIGTERM, on_term)
    total_s = time.perf_counter() - t0
    summary = {"runs_planned": total, "launcher": launcher, "jobs": jobs, "seeds": seeds, "resumed": resume, "sweeps": [p[0] for p in plans],
               "failed_sweeps": failed, "overrides": extra, "runs_wall_s": round(run_s, 1),
               "report_wall_s": round(total_s - run_s, 1), "total_wall_s": round(total_s, 1),
               "runs_reported": len(rep.collection.runs) if rep else 0, "logs_read_by_jobs": len(preread),
               "report_phases_s": rep.phases_s if rep else {}, **stats}
    (dest / "paper.json").write_text(json.dumps(summary, indent=2) + "\n")
    if rep is not None:
        _print_paired(rep)
        _print_claims(rep)
    out.print(f"paper: {total} runs planned, {summary['runs_reported']} reported from {dest} in {total_s:.0f} s "
              f"(runs {run_s:.0f} s, report {total_s - run_s:.0f} s); report: {dest / 'report' / 'report.html'}")
    if failed or rep is None:
        raise typer.Exit(EXIT_FAILED)


def _interrupted(dest: Path) -> None:
    err.print(f"interrupted: partial runs in {dest}; `sphere-track report {dest}` reports them")
    raise typer.Exit(EXIT_INTERRUPTED)


def _import_report() -> None:
    try:
        import sphere_track.report.document  # noqa: F401
    except Exception:  # noqa: BLE001 - imported again, and any error shown, when the report is built
        pass


def _run_pool(pool, plans, dest: Path, overrides: list[str], hydra_args, resume: bool, t_end: dict[str, float],
              total: int, show: bool, stats: dict, preread: dict | None = None) -> list[str]:
    """Every job of every sweep on the pool, the longest first (by the jobs' wall times in earlier
    sets when known: ``cli.pool_jobs.longest_first``; the tail of the set then holds short runs,
    which balance the workers); per sweep its sweep.json, and <sweep>.log with
    the summary and the results table (what the sweep's own process used to print).  Returns the
    sweeps with a failed job; exits 130 on Ctrl-C once the runs in flight have stopped.  ``stats``
    gets how many jobs each worker process ran (paper.json's ``pool``); ``preread`` the logs the
    jobs read after their runs (``cli.pool_jobs.run_hydra_job_and_read``), for the report."""
    from sphere_track.cli import pool as P
    from sphere_track.cli.pool_jobs import (
        duration_key,
        known_durations,
        longest_first,
        prepare_sweep,
        remember_durations,
        run_hydra_job_and_read,
    )
    from sphere_track.cli.sweep import SweepMonitor, print_results, summarize, write_summary

    from hydra.core.global_hydra import GlobalHydra
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    from sphere_track.compose import one_line

    specs = []
    try:
        for name, sweep_overrides, _ in plans:
            specs.append(prepare_sweep(name, [f"experiment={name}", *sweep_overrides, *overrides], dest / name,
                                       tuple(hydra_args.config_dirs), hydra_args.config_name))
    except (HydraException, OmegaConfBaseException, ValueError) as exc:  # validated before: unlikely, still the input's
        _bad(one_line(exc, hydra_args.config_dirs))
    finally:
        GlobalHydra.instance().clear()  # the parent composes nothing more; the workers have their own
    # the longest jobs first (by their wall times in earlier sets, else their run lengths), so the
    # two workers finish together (cli.pool_jobs.longest_first)
    entries = [(s, idx, job) for s in sorted(specs, key=lambda s: -t_end.get(s.name, 0.0))
               for idx, job in enumerate(s.jobs)]
    keys = [duration_key(s.name, s.config_dirs, job) for s, _, job in entries]
    order = longest_first(keys, [t_end.get(s.name, 0.0) for s, _, _ in entries], known_durations())
    tasks = [(run_hydra_job_and_read, (entries[i][0].master, entries[i][0].config_dirs, entries[i][1], entries[i][2]))
             for i in order]
    owner = [(entries[i][0], entries[i][1]) for i in order]
    timed: dict[str, float] = {}
    lost: dict[str, list[str]] = {}
    by_worker: dict[int, int] = {}

    def on_done(i: int, o) -> None:
        s, idx = owner[i]
        if o.status != P.CANCELLED:
            by_worker[o.worker] = by_worker.get(o.worker, 0) + 1
        if o.status in (P.ERROR, P.LOST):  # not a job's own failure (run_job records those): the machinery's
            lost.setdefault(s.name, []).append(f"job {idx}: {o.value}")
        elif o.status == P.OK and preread is not None and isinstance(o.value, dict) and "read" in o.value:
            key, entry = o.value.pop("read")
            preread[key] = entry
        if (o.status == P.OK and not resume and isinstance(o.value, dict)
                and o.value.get("status") == "COMPLETED"):  # a resumed job's time is not its run's
            timed[keys[order[i]]] = round(o.wall_s, 3)

    t0 = time.time()
    # this process's imports for the report (pandas, the report's modules) while the workers run
    threading.Thread(target=_import_report, name="report-imports", daemon=True).start()
    with SweepMonitor([s.sweep_dir for s in specs], total, resume, err, label="paper", enabled=show) as monitor:
        pool.run(tasks, on_done=on_done)
    wall = time.time() - t0
    if not pool.interrupted:
        remember_durations(timed)
    stats["pool"] = {"workers": pool.size, "jobs_per_worker": sorted(by_worker.values(), reverse=True)}
    failed = []
    for s in specs:
        summary = summarize(s.sweep_dir, len(s.jobs), monitor.since, resume, wall, "pool", [f"experiment={s.name}", *overrides])
        path = write_summary(s.sweep_dir, summary)
        with open(dest / f"{s.name}.log", "w") as f:
            log = Console(file=f, width=160, soft_wrap=True, highlight=False)
            log.print(f"sweep: {len(summary.done)} done, {len(summary.skipped)} skipped, {len(summary.failed)} failed "
                      f"of {summary.total} in {wall:.0f} s (pool of {pool.size}); summary: {path}")
            for line in lost.get(s.name, []):
                log.print(f"pool: {line}")
            for fj in summary.failed:
                log.print(f"failed: {fj['job']}: {fj['type']}: {fj['error']}")
            print_results(s.sweep_dir, log, monitor.since, resume)
        if summary.failed and not pool.interrupted:
            failed.append(s.name)
            for fj in summary.failed:
                err.print(f"[bold red]failed:[/] {s.name}/{fj['job']}: {fj['type']}: {fj['error']}")
            err.print(f"[yellow]warning:[/] {s.name}: {len(summary.failed)} job(s) failed, see {path} and "
                      f"{dest / (s.name + '.log')}; the other runs are reported")
    if pool.interrupted:
        _interrupted(dest)
    return failed


def _run_sweeps(plans, dest: Path, launcher: str, jobs: int, extra: list[str], seed_override: list[str], hydra_args,
                resume: bool, total: int, show: bool) -> list[str]:
    """Each sweep as its own Hydra multirun (``run -m``) in a child process, one after the other:
    the joblib launcher, or submitit's (SLURM, local).  Returns the sweeps whose process failed."""
    from sphere_track.cli.sweep import SweepMonitor

    failed: list[str] = []
    env = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1"}
    # One display for the whole set, fed by the run dirs every child's workers write into.
    # On SLURM the counts of pending/running/done come from the cluster (the sweeps' submitit folders).
    roots = [dest / name / ".submitit" for name, _, _ in plans] if launcher == "slurm" else None
    launch = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={jobs}"] if launcher == "joblib" else [f"hydra/launcher={launcher}"]
    with SweepMonitor([dest / name for name, _, _ in plans], total, resume, err, label="paper", enabled=show,
                      cluster_roots=roots):
        for name, overrides, n in plans:
            sweep_dir = dest / name
            cmd = [sys.executable, "-m", "sphere_track.cli.main", "run", "-m", *(["--resume"] if resume else []),
                   f"experiment={name}", f"hydra.sweep.dir={sweep_dir}",
                   *launch,
                   *hydra_args.flags, *overrides, *seed_override, *extra]
            with open(dest / f"{name}.log", "w") as log:
                proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
                try:
                    proc.wait()
                except KeyboardInterrupt:
                    proc.send_signal(signal.SIGINT)
                    proc.wait(timeout=60)
                    _interrupted(dest)
            if proc.returncode != 0:
                failed.append(name)
                err.print(f"[yellow]warning:[/] {name}: a job failed (exit {proc.returncode}), see "
                          f"{sweep_dir / 'sweep.json'} and {dest / (name + '.log')}; the other runs are reported")
    return failed


def register(app: typer.Typer) -> None:
    """Add `report` and `paper` to the CLI."""
    app.command(help=report.__doc__)(report)
    app.command(help=paper.__doc__, context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(paper)
