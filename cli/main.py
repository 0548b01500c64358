"""`sphere-track`: run experiments, print configs (and, as they land: report, paper, bench).

Exit codes: 0 success; 1 a run failed (a bug or a numerical failure: see run.log); 2 bad input
(unknown group option or key, wrong type or value); 3 the robot link was lost; 130 interrupted (Ctrl-C or SIGTERM; the run's
metrics.json says ``complete: false``). A closed output pipe (`| head`) ends a command quietly with 1,
as Typer does (cli/closed_pipe.py).
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Optional

# One BLAS thread per process, unless the user says otherwise, set before anything imports numpy:
# our arrays have 2 to 80 entries, so OpenBLAS's thread pool never helps, and its threads spin
# on the other core (~0.15 s of CPU in every run, taken from the other workers of a sweep, a
# `paper` pool or the test suite). The pool's and launchers' workers inherit it.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# pydantic here checks our config schema only: without this, building its models first scans every
# installed distribution's entry points for pydantic plugins (~40 ms of `sphere-track config`).
# A user who wants theirs sets PYDANTIC_DISABLE_PLUGINS= (empty) in the environment.
os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")

import typer  # noqa: E402

from sphere_track.cli import unset_options  # noqa: E402
from sphere_track.cli.lazy import LazyConsole, lazy_group  # noqa: E402
from sphere_track.cli.usage_errors import one_line_usage_errors  # noqa: E402
from sphere_track.compose import (
    PRIMARY_CONFIG,
    HydraArgs,
    UserError,
    compose,
    compose_run,
    group_choices,
    group_defaults,
    split_hydra_flags,
    validate,
    validate_composed,
)

app = typer.Typer(
    name="sphere-track",
    help="Trajectory tracking of pendulum-driven spherical robots on multiple terrains: "
    "MPC, AN-MPC and VAN-MPC planners over HSMC/HTSMC bottom controllers.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
err = LazyConsole(stderr=True)
out = LazyConsole()

from sphere_track.cli.exit_codes import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_LINK_LOST  # noqa: E402,F401


def _version(value: bool) -> None:
    if value:
        from importlib import metadata

        out.print(f"sphere-track {metadata.version('sphere-track')}", highlight=False)
        raise typer.Exit(0)


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", "-V", callback=_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """Trajectory tracking of pendulum-driven spherical robots on multiple terrains."""
    _check_compile_policy()


def _check_compile_policy() -> None:
    """``$SPHERE_TRACK_COMPILE`` is the user's input too: a value it cannot take is bad input,
    said once before anything runs (each load would warn and run interpreted, exit 0; with every
    library cached, nothing said it at all)."""
    if os.environ.get("SPHERE_TRACK_COMPILE") is None:
        return  # the default: nothing to import
    from sphere_track.compiled import CompileError, policy

    try:
        policy()
    except CompileError as exc:
        _fail(str(exc))


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def _run_help() -> str:
    lines = [
        "Usage: sphere-track run [-m] [OVERRIDE ...]",
        "",
        "  Run one experiment (or, with -m, a Hydra multirun sweep) composed from conf/.",
        "  Every argument is a Hydra override: group=option, key=value, +new.key=value.",
        "",
        "Config groups (* marks the default):",
    ]
    defaults = group_defaults()
    for group, choices in group_choices().items():
        marked = [f"{c}*" if defaults.get(group) == c else c for c in choices]
        lines.append(f"  {group:<12} {', '.join(marked)}")
    lines += [
        "",
        "Common keys:",
        "  seed=INT                 seeds every stochastic element (default 0)",
        "  trajectory.t_end=SEC     length of the run",
        "  planner.horizon=INT      MPC horizon N (shared by all planners)",
        "  uncertainty.xi_v=FLOAT   artificial Δv = xi_v·v_d;  uncertainty.dq_r=RAD",
        "  initial_pose=[X,Y,PHI]   start pose (default: reference start, heading 0)",
        "  hydra.run.dir=DIR        run dir (default runs/<date>/<time>_<planner>_<terrain>_<trajectory>_<uncertainty>)",
        "  hydra.sweep.dir=DIR      sweep dir for -m",
        "  progress=false           no progress bar;  log_mcap=false  no run.mcap",
        "  live=true (--live)       serve the run to Foxglove on ws://127.0.0.1:8765 (live_port=PORT)",
        "  realtime=true            pace a simulation to the wall clock (to watch it live)",
        "",
        "Options:",
        "  -m, --multirun           sweep: comma lists and range(a,b) expand to one job each",
        "  -j, --jobs N             N local processes (joblib launcher); implies -m",
        "  --live                   Foxglove live view while the run goes on (live=true)",
        "  --resume                 sweep again, skipping jobs already complete",
        "  -h, --help               show this message",
        "",
        "Hydra's own flags:",
        "  -cd, --config-dir DIR    add your config dir (e.g. DIR/planner/mine.yaml -> planner=mine)",
        "  -cn, --config-name NAME  primary config other than config.yaml",
        "  -c, --cfg job|hydra|all  print the composed config and run nothing (--resolve resolves it)",
        "  -i, --info [searchpath|defaults-tree|...]   where configs come from",
        "  --hydra-help             Hydra's flags in full",
        "",
        "Examples:",
        "  sphere-track run planner=vanmpc uncertainty=dv02",
        "  sphere-track run planner=mpc trajectory=gerono trajectory.t_end=20 hydra.run.dir=/tmp/r1",
        "  sphere-track run -m planner=mpc,vanmpc 'seed=range(0,3)'",
        "  sphere-track run --jobs 2 experiment=table2 hydra.sweep.dir=runs/t2",
        "  sphere-track run --jobs 2 --resume experiment=table2 hydra.sweep.dir=runs/t2",
        "  sphere-track run -m hydra/launcher=slurm hydra.launcher.partition=cpu",
        "  sphere-track run -cd ~/my_conf planner=mympc",
        "  sphere-track run --cfg job planner=mpc",
        "",
        "Sweeps: a live line counts jobs done, running and failed, with the time left;",
        "a job that raises leaves <run dir>/failed.json and the others go on; at the",
        "end sweep.json in the sweep dir sums up. --resume needs the first sweep's",
        "overrides and hydra.sweep.dir. hydra/launcher=joblib|local|slurm (conf/hydra).",
        "",
        "Exit codes: 0 ok, 1 run failed, 2 bad input, 3 robot link lost, 130 interrupted.",
    ]
    return "\n".join(lines)


_INDICATOR_ROWS = (
    ("t_r", "s", "first fall of the distance below {rise} m"),
    ("d_m", "m", "mean distance"),
    ("d_mr", "m", "mean distance after t_r"),
    ("d_fp", "m", "first peak of the distance"),
    ("e_rmsv", "m/s", "fluctuation of the estimate Δv̂"),
    ("e_rmsq", "rad", "fluctuation of the estimate Δq̂_r"),
    ("t_re", "s", "first zero of the relative error"),
    ("e_rmser", "", "RMS of the estimate's relative error"),
    ("planner_ms_p50", "ms", "planner step, median"),
    ("solver_failures", "", "failed solves (fallback commands)"),
)


def _print_indicators(metrics: dict, run_dir: str | None = None, plain: bool | None = None,
                      rise_threshold_m: float = 0.2) -> None:
    """The run's indicators as a table (the paper's value beside ours on a paper cell): rich's
    on a terminal, aligned plain text otherwise (``plain``; default: stdout is not a terminal), as
    a pipe, a log or a script wants it, and without importing rich (~45 ms of a run)."""
    from sphere_track.report.published import published

    title = (f"{metrics['planner']} · {metrics['terrain']} · {metrics['trajectory']} · "
             f"{metrics['uncertainty']} · seed {metrics['seed']}")
    # the paper's value beside ours when this run is one of its cells (a *_paper planner is the
    # paper's planner with our robust options off: same published row)
    condition = (metrics["terrain"], metrics["trajectory"], metrics["uncertainty"])
    paper = published(condition, str(metrics["planner"]).removesuffix("_paper"))
    fmt = lambda v: "None" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))  # noqa: E731
    header = ["indicator", "value", *(["paper"] if paper else []), "unit", "meaning"]
    rows = [[key, fmt(metrics[key]), *([fmt(paper[key]) if key in paper else "—"] if paper else []), unit,
             meaning.format(rise=f"{rise_threshold_m:g}")]  # the run's own threshold (metrics.rise_threshold_m)
            for key, unit, meaning in _INDICATOR_ROWS]
    if plain if plain is not None else not sys.stdout.isatty():
        right = {1, 2} if paper else {1}  # the numbers' columns, right-aligned as in the rich table
        widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
        lines = [title] + ["  ".join(c.rjust(w) if i in right else c.ljust(w)
                                     for i, (c, w) in enumerate(zip(r, widths))).rstrip() for r in [header, *rows]]
        if run_dir:
            lines.append(f"run dir: {run_dir}")
        sys.stdout.write("\n".join(lines) + "\n")
        sys.stdout.flush()
        return
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for name in header:
        style = {"paper": "cyan", "meaning": "dim"}.get(name)
        table.add_column(name, justify="right" if name in ("value", "paper") else "left", style=style)
    for r in rows:
        table.add_row(*r)
    out.print(table)
    if run_dir:
        out.print(f"run dir: {run_dir}", highlight=False)


def _check_output_dirs(overrides: list[str]) -> None:
    """A run or sweep dir the user named must be creatable: say so now, not in a traceback later
    (it is created here, as Hydra would a moment later; the config was validated before)."""
    from pathlib import Path

    for o in overrides:
        key, _, value = o.partition("=")
        if key not in ("hydra.run.dir", "hydra.sweep.dir") or not value or "${" in value:
            continue
        try:
            Path(value).expanduser().mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"{key}={value}: cannot create the directory ({exc.strerror or exc})") from None


def _sweep_of(cfg) -> dict:
    """The sweep an experiment file defines (``hydra.sweeper.params``), if any."""
    from omegaconf import OmegaConf

    return dict(OmegaConf.select(cfg, "hydra.sweeper.params") or {})


@app.command(
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []},
    help="Run an experiment; arguments are Hydra overrides and flags (see `sphere-track run --help`).",
)
def run(
    ctx: typer.Context,
    multirun: bool = typer.Option(False, "-m", "--multirun", help="Hydra multirun sweep."),
    # None, not 1: an option not given costs no coercion (cli/unset_options.py); None means 1
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", min=1, help="Parallel local processes (joblib launcher); N > 1 implies -m."),
    resume: bool = typer.Option(False, "--resume", help="Sweep: skip jobs whose run dir already holds a complete run."),
    show_help: bool = typer.Option(False, "-h", "--help", help="Groups, keys and examples."),
    live: bool = typer.Option(False, "--live", help="Serve the run to Foxglove live (live=true)."),
) -> None:
    if show_help:
        out.print(_run_help(), highlight=False, markup=False)
        raise typer.Exit(0)
    plan = None
    try:
        jobs = jobs or 1
        overrides, hydra_args = split_hydra_flags(list(ctx.args))
        _warn_shadowed(hydra_args, overrides)
        overrides += ["live=true"] if live else []
        multirun = multirun or jobs > 1
        if resume and not multirun:
            raise UserError("--resume applies to sweeps (-m): give the same overrides and hydra.sweep.dir as the first time")
        shown = [f for f in ("--cfg", "--info", "--shell-completion") if f in hydra_args.flags]
        if multirun and shown:  # Hydra would raise (a traceback): it does one of the two
            raise UserError(f"{shown[0]} prints one job's config and runs nothing: leave out -m/--jobs")
        if multirun and "live=true" in (o.lower() for o in overrides) and "live_port=0" not in overrides:
            raise UserError("live=true in a sweep: its jobs cannot share one port; add live_port=0 (each job takes a free one)")
        single = None
        # One job with nothing but overrides (the common case) is composed once, here, and that
        # config is what the job runs (compose_run); Hydra's flags and search paths keep hydra.main.
        once = not hydra_args.flags and not any(
            o.lstrip("+~").startswith(("hydra.searchpath=", "hydra.mode=", "hydra.verbose=")) for o in overrides)
        if not multirun and not hydra_args.prints:
            single = (compose_run(overrides, cached=True) if once
                      else compose(overrides, hydra_args, with_hydra=True, cached=True))
            sweep = _sweep_of(single)
            if sweep:  # an experiment file's sweep (experiment=table1) is what the user asked for
                err.print(f"note: this experiment sweeps {', '.join(sweep)}: running it as a sweep (-m)", highlight=False)
                multirun, single = True, None
        elif hydra_args.prints and any(o.lstrip("+").startswith("experiment=") for o in overrides):
            # Hydra's --cfg shows the config before a sweep's values; the run would apply them
            given = {o.lstrip("+~").split("=", 1)[0] for o in overrides}  # these win over the sweep's
            sweep = {k: v for k, v in _sweep_of(compose(overrides, hydra_args, with_hydra=True, cached=True)).items()
                     if k not in given}
            if sweep:
                err.print(f"note: this experiment sweeps {', '.join(f'{k}={v}' for k, v in sweep.items())}; "
                          "Hydra's --cfg/--info show its config before those values, which its runs apply",
                          highlight=False, soft_wrap=True)
        if multirun and not hydra_args.prints:
            from sphere_track.cli.sweep import covering
            from sphere_track.cli.sweep import plan as sweep_plan

            chosen = [o.split("=", 1)[1] for o in overrides if o.lstrip("+~").startswith("hydra/launcher=")]
            if jobs > 1:
                if chosen and chosen[-1] != "joblib":
                    raise UserError(f"--jobs runs the joblib launcher; with hydra/launcher={chosen[-1]} "
                                    "set its own parallelism (e.g. hydra.launcher.array_parallelism=N)")
                overrides += [*([] if chosen else ["hydra/launcher=joblib"]), f"hydra.launcher.n_jobs={jobs}"]
            plan = sweep_plan(overrides, hydra_args)
            if not any(o.startswith("hydra.sweep.dir=") for o in overrides):
                overrides.append(f"hydra.sweep.dir={plan.sweep_dir}")  # fixed now, so it can be watched
            job_list = covering(plan.jobs)
        else:
            job_list = [] if single is not None else [overrides]
        if single is not None:
            validate_composed(single, cached=True)
        for job in job_list:
            validate(job, hydra_args, cached=True)
        if not hydra_args.prints:
            _check_output_dirs(overrides)
    except UserError as exc:
        _fail(str(exc))
    _launch(overrides, hydra_args, multirun, plan, resume, single if once else None)


def _run_composed(cfg, task) -> None:
    """What hydra.main does for one job (Hydra.run), with the config composed once already
    (compose_run) instead of composed twice more: Hydra's logging, callbacks and run_job (the run
    dir, .hydra/, the job's logging), and Hydra's report of a job that raised (then exit 1)."""
    from hydra._internal.callbacks import Callbacks
    from hydra._internal.utils import run_and_report
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.utils import configure_log, run_job
    from hydra.types import HydraContext

    from sphere_track.compose import run_hydra

    hydra_app = run_hydra()

    def run_one() -> None:
        configure_log(cfg.hydra.hydra_logging, cfg.hydra.verbose)
        callbacks = Callbacks(cfg)
        callbacks.on_run_start(config=cfg, config_name="config")
        ret = run_job(hydra_context=HydraContext(config_loader=hydra_app.config_loader, callbacks=callbacks),
                      task_function=task, config=cfg, job_dir_key="hydra.run.dir", job_subdir_key=None,
                      configure_logging=True)
        callbacks.on_run_end(config=cfg, config_name="config", job_return=ret)
        _ = ret.return_value  # re-raises the job's exception, as Hydra.run does

    try:
        run_and_report(run_one)
    finally:
        GlobalHydra.instance().clear()


def _launch(overrides: list[str], hydra_args: HydraArgs, multirun: bool, plan, resume: bool,
            composed=None) -> None:
    """Hand the validated command line to Hydra, as if it had been typed to a Hydra app: the
    ``composed`` config of one job straight to its run (_run_composed), anything else through
    hydra.main."""
    from sphere_track.cli.task import request_stop, run_task

    result: dict = {}

    def task(cfg):
        from hydra.core.hydra_config import HydraConfig

        result.update(run_task(cfg) or {})
        result["_run_dir"] = HydraConfig.get().runtime.output_dir
        result["_rise_threshold_m"] = float(cfg.metrics.rise_threshold_m)

    if composed is None:
        import hydra

        from sphere_track.cli.sweep_configs import cached_loader
        from sphere_track.yaml_memo import yaml_memo

        hydra_entry = hydra.main(config_path=PRIMARY_CONFIG, config_name="config", version_base="1.3")(task)

        def _entry():
            # Hydra composes a sweep's master twice (its mode, the sweep), the first and last
            # job's to check the batch, and each job's once more (in this process for the basic
            # launcher, in the job's for joblib and submitit): each compose is read from the
            # on-disk cache when made before (cli/sweep_configs.py), and each YAML file parsed
            # once, or never when its parse is on disk (yaml_memo).
            with yaml_memo(), cached_loader():
                hydra_entry()
    else:
        def _entry():
            _run_composed(composed, task)

    # Ctrl-C and SIGTERM stop a run at the next planner step: metrics complete=false, exit 130.
    # The caller's handlers come back afterwards (an in-process caller: Typer's runner, a notebook).
    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        _launch_entry(_entry, overrides, hydra_args, multirun, plan, resume, result)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _launch_entry(_entry, overrides: list[str], hydra_args: HydraArgs, multirun: bool, plan, resume: bool,
                  result: dict) -> None:
    from sphere_track.cli.task import BadBuildExit, LinkLostExit

    sys.argv = ["sphere-track", *hydra_args.flags, *(["--multirun"] if multirun else []), *overrides]
    if plan is not None:
        from sphere_track.cli.sweep import run_sweep

        code = run_sweep(_entry, plan, overrides, resume, err.get())
        if code:
            raise typer.Exit(code)
        return
    try:
        _entry()
    except KeyboardInterrupt:
        err.print("interrupted: metrics.json written with complete: false")
        raise typer.Exit(EXIT_INTERRUPTED)
    except LinkLostExit as exc:
        _fail(f"robot link lost: {exc} (metrics.json written with complete: false)", EXIT_LINK_LOST)
    except BadBuildExit as exc:
        _fail(str(exc))
    except SystemExit as exc:  # Hydra reports a failed job itself and exits 1
        if exc.code:
            raise typer.Exit(exc.code if isinstance(exc.code, int) else EXIT_FAILED)
    if result:
        _print_indicators(result, result.get("_run_dir"), rise_threshold_m=result.get("_rise_threshold_m", 0.2))


def _warn_shadowed(hydra_args, overrides: list[str]) -> None:
    """Say which of the user's config files Hydra never reads (compose.shadowed): a user's
    ``planner/mpc.yaml`` is silently not the ``planner=mpc`` that runs."""
    from sphere_track.compose import shadowed

    if not hydra_args.config_dirs and not any("hydra.searchpath" in o for o in overrides):
        return
    for path, rel in shadowed(hydra_args, overrides):
        err.print(f"warning: {path} is not read: the packaged {rel} comes first in the search path "
                  f"(give yours a name of its own)", highlight=False, soft_wrap=True)


@app.command(
    context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
    help="Check and print the composed config as YAML for the given overrides, e.g. `sphere-track config planner=mpc` "
    "(also -cd DIR for your own config dir).",
)
def config(ctx: typer.Context) -> None:
    from omegaconf import OmegaConf

    from sphere_track import forked_check

    try:
        overrides, hydra_args = split_hydra_flags(list(ctx.args))
        _warn_shadowed(hydra_args, overrides)
        # the schema loads in a child while Hydra composes here: ~0.2 s less on two cores
        with forked_check.started() as checker:
            cfg = compose(overrides, hydra_args, cached=True)
            validate_composed(cfg, cached=True, checker=checker)
        text = OmegaConf.to_yaml(cfg, resolve=True)
    except UserError as exc:
        _fail(str(exc))
    # as it is, not through rich: a console wraps long lines, and piped YAML must stay YAML
    print(text, end="", flush=True)  # a closed stdout (`>&-`, sys.stdout None): nothing to write to


# --- commands that live in modules of their own: name -> the module whose register(app) adds it,
# imported only when that command runs or --help lists it (cli/lazy.py; tests/test_cli_lazy.py
# checks this table against what the modules register). A module may also register eagerly here.
LAZY_COMMANDS = {
    "report": "sphere_track.cli.report_cmd", "paper": "sphere_track.cli.report_cmd",
    "robot-emulator": "sphere_track.cli.robot_cmd", "robot-keygen": "sphere_track.cli.robot_cmd",
    "bench": "sphere_track.cli.bench_cmd",
    "layout": "sphere_track.cli.layout_cmd",
    "calibrate": "sphere_track.cli.calibrate_cmd",
    "ablation": "sphere_track.cli.ablation_cmd",
    "cache": "sphere_track.cli.cache_cmd",
}
app.info.cls = one_line_usage_errors(lazy_group(app, LAZY_COMMANDS))  # Typer's usage errors: one line (cli/usage_errors.py)
unset_options.install()  # options not given build no pydantic adapters (cli/unset_options.py)


def main(argv: Optional[list[str]] = None) -> None:
    from sphere_track.cli import closed_pipe

    with closed_pipe.quiet():  # `sphere-track run --info | head`: no logging traceback per line
        app(argv)


if __name__ == "__main__":
    main()
