"""`sphere-track calibrate`: identify the simulated world from the paper's MPC rows (issue #11).

Stages (sphere_track/calibration/spec.py) run one after the other; the robot stage's values carry
into the terrain stages. Each stage's cells run over the seeds on a joblib process pool, with a
progress bar of objective evaluations. Writes calibration.json (provenance), calibration.md and
calibration.png into --out; with --apply also writes the calibrated values into conf/ (comments
kept, lines marked) and the report into docs/calibration/.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

err = Console(stderr=True, soft_wrap=True, highlight=False)
out = Console(soft_wrap=True, highlight=False)

from sphere_track.cli.exit_codes import EXIT_BAD_INPUT  # noqa: E402


def _bad(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(EXIT_BAD_INPUT)


def calibrate(
    ctx: typer.Context,
    stages: Optional[str] = typer.Option(None, "--stages", help="Comma list of stages: robot,rubber,hollow_tiles,grass (default all)."),
    seeds: int = typer.Option(3, "--seeds", "-s", min=1, help="Seeds 0..K-1 per stochastic cell (common random numbers)."),
    budget: int = typer.Option(14, "--budget", "-b", min=1, help="Objective evaluations per stage (the start point included)."),
    jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Worker processes of the pool."),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Output dir (default runs/calibration-<date-time>)."),
    apply: bool = typer.Option(False, "--apply", help="Write the calibrated values into conf/ and the report into docs/calibration/."),
    into: Optional[Path] = typer.Option(None, "--into", help="With --apply: the checkout whose conf/ and docs/ to write (default: this package's source checkout)."),
    from_record: Optional[Path] = typer.Option(None, "--from", help="No fitting: take a recorded calibration.json (with --apply: write it into conf/)."),
) -> None:
    """Fit the world's free parameters (speed bound, terrain coefficients) to the paper's MPC rows only.

    Extra arguments are Hydra overrides applied to every run (e.g. trajectory.t_end=5 for a smoke test)."""
    from sphere_track.compose import UserError, compose, source_checkout, to_plain
    from sphere_track.calibration import provenance as P
    from sphere_track.calibration import report as Rep
    from sphere_track.calibration.driver import calibrate_stage, set_path
    from sphere_track.calibration.spec import BASE_OVERRIDES, STAGE_NAMES, stage

    if into is not None and not apply:
        _bad("--into says where --apply writes: give --apply too")
    target = _apply_target(into) if apply else None
    if from_record is not None:
        _from_record(from_record, target)
        return
    names = [n.strip() for n in stages.split(",")] if stages else list(STAGE_NAMES)
    bad = [n for n in names if n not in STAGE_NAMES]
    if bad:
        _bad(f"unknown stage '{bad[0]}' (choose from: {', '.join(STAGE_NAMES)})")
    names = [n for n in STAGE_NAMES if n in names]  # the fixed order: robot first
    extra = list(ctx.args)
    if _is_sweep(extra):  # a list value (planner.R=[10,50]) is one value, a,b or range() a sweep
        _bad("calibrate takes single-valued overrides (no sweeps)")
    chosen = [o for o in extra if _CELL_GROUP.match(o)]
    if chosen:
        _bad(f"{chosen[0]}: each cell fixes its planner (mpc), terrain, trajectory and uncertainty; "
             "calibrate fits the paper's MPC rows only")
    specs = [stage(n) for n in names]
    from sphere_track import experiment

    base: dict[str, dict] = {}
    try:
        for s in specs:
            for c in s.cells:
                cfg = to_plain(compose([*BASE_OVERRIDES, *c.overrides, *extra]))
                _check_cell(cfg, c, extra)
                try:
                    experiment.build(cfg)
                except (ValueError, TypeError, KeyError) as exc:
                    raise UserError(str(exc).splitlines()[0]) from None
                base[c.label] = cfg
    except UserError as exc:
        _bad(str(exc))
    dest = out_dir or Path("runs") / f"calibration-{dt.datetime.now():%Y-%m-%d_%H-%M-%S}"
    try:
        dest.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _bad(f"cannot create {dest}: {exc.strerror or exc}")
    seed_list = list(range(seeds))
    out.print(f"calibrate: stages {', '.join(names)}; seeds {seed_list}; budget {budget} per stage; {jobs} processes")
    results = []
    show = os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1" and err.is_terminal
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("best {task.fields[best]}"), TimeElapsedColumn(), console=err,
                  disable=not show) as bar:
        for s in specs:
            task = bar.add_task(s.name, total=budget, best="—")

            def progress(done: int, total: int, best: float, task=task) -> None:
                bar.update(task, completed=min(done, total), best=f"{best:.4f}")

            r = calibrate_stage(s, base, seed_list, jobs, budget, progress)
            results.append(r)
            out.print(f"  {s.name}: objective {r.history[0].objective:.4f} → {r.best.objective:.4f} "
                      f"({len(r.history)} evaluations) " +
                      ", ".join(f"{k}={v:.4g}" for k, v in r.best.values.items()))
            if s.name == "robot":  # the robot's limits hold on every terrain: carry them on
                for cfg in base.values():
                    for k, v in r.best.values.items():
                        set_path(cfg, k, v)
    try:
        repo = source_checkout()
    except UserError:
        repo = None  # an installed package: the provenance says so (no commit to record)
    prov = P.provenance(results, seed_list, budget, jobs, repo)
    prov["overrides"] = extra
    prov["command"] = " ".join(["sphere-track calibrate", "--stages", ",".join(names), "--seeds", str(seeds),
                                "--budget", str(budget), "--jobs", str(jobs), *extra])
    (dest / "calibration.json").write_text(json.dumps(prov, indent=2) + "\n")
    Rep.figure(prov, dest / "calibration.png")
    (dest / "calibration.md").write_text(Rep.to_markdown(prov))
    for s in prov["stages"]:
        for c in s["cells"]:
            out.print(f"  {c['cell']:<24} d_m {c['ours']['d_m']:.3f} (paper {c['paper']['d_m']:.3f}, "
                      f"ratio {c['d_m_ratio']:.2f}), d_fp {c['ours']['d_fp']:.3f} (paper {c['paper']['d_fp']:.3f}), "
                      f"t_r share {c['ours']['t_r_share']:.2f} (paper {'yes' if c['paper']['t_r'] is not None else 'None'})")
    if target is not None:
        _apply(prov, target)
    out.print(f"calibration: {dest / 'calibration.md'}")


# a group choice (planner=vanmpc, +terrain=grass, ...) that would replace what a cell selects, or
# a key of the cell's artificial uncertainty (uncertainty.xi_v=...: another Table I row)
_CELL_GROUP = re.compile(r"^[+~]{0,2}((planner|terrain|trajectory|uncertainty)(@[\w.]+)?=|uncertainty\.)")


def _is_sweep(overrides: list[str]) -> bool:
    from sphere_track.compose import UserError, sweep_jobs

    try:
        return len(sweep_jobs(overrides)) > 1
    except UserError as exc:
        _bad(str(exc))


def _check_cell(cfg: dict, cell, extra: list[str]) -> None:
    """The composed config is the cell's: the paper's MPC on the cell's condition (an override
    such as planner.kind=... must not put another planner against the MPC rows)."""
    from sphere_track.compose import UserError

    planner = cfg.get("planner", {})
    got = (str(cfg["terrain"].get("name")), str(cfg["trajectory"].get("name")), str(cfg["uncertainty"].get("name")))
    if planner.get("kind") != "mpc" or planner.get("name") != "mpc" or got != tuple(cell.condition):
        raise UserError(f"overrides {' '.join(extra)}: the cell '{cell.label}' would run planner "
                        f"{planner.get('name')} ({planner.get('kind')}) on {'/'.join(got)}, not the paper's "
                        f"MPC on {'/'.join(cell.condition)}")
    backend = str((cfg.get("backend") or {}).get("name"))
    if backend != "sim":  # the robot is no world to fit: its trials would drive it, --jobs at once
        raise UserError(f"backend={backend}: calibrate fits the simulated world (backend=sim), not a robot")


def _apply_target(into: Path | None) -> Path:
    """The checkout --apply writes into, checked before anything is fitted (a wrong --into, or an
    installed package, was found only after the whole fit)."""
    from sphere_track.compose import UserError, source_checkout

    try:
        repo = into if into is not None else source_checkout()
    except UserError as exc:
        _bad(str(exc))
    if not (repo / "conf" / "config.yaml").is_file():
        _bad(f"--into {repo}: no conf/config.yaml there")
    return repo


def _apply(prov: dict, repo: Path) -> None:
    from sphere_track.calibration import provenance as P

    try:  # every file's new text is made before any is written: a miss leaves conf/ as it was
        files = P.apply(prov, repo / "conf")
    except (OSError, KeyError) as exc:
        why = f"{exc.strerror}: {exc.filename}" if isinstance(exc, OSError) else f"key {exc} not found"
        _bad(f"cannot write the calibrated values into {repo / 'conf'} ({why})")
    docs = repo / "docs" / "calibration"
    docs.mkdir(parents=True, exist_ok=True)
    try:
        previous = json.loads((docs / "calibration.json").read_text())
    except (OSError, ValueError):
        previous = None  # none yet (or unreadable: replaced)
    # the record of stages not fitted again stays, each saying where it comes from; the report is
    # rebuilt from the record (a --from record may come without its .md and .png)
    merged = P.with_kept_stages(prov, previous)
    from sphere_track.calibration import report as Rep

    (docs / "calibration.json").write_text(json.dumps(merged, indent=2) + "\n")
    Rep.figure(merged, docs / "calibration.png")
    (docs / "calibration.md").write_text(Rep.to_markdown(merged))
    kept = [st["stage"] for st in merged["stages"] if "kept_from" in st]
    if kept:
        out.print(f"kept the record of stages {', '.join(kept)} from {docs / 'calibration.json'}")
    out.print(f"applied to conf/: {', '.join(files)}; report in {docs}")


def _from_record(path: Path, target: Path | None) -> None:
    try:
        prov = json.loads(path.read_text())
        stages = prov["stages"]
        _ = [(p["best"], p["targets"]) for s in stages for p in s["parameters"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        _bad(f"{path}: not a calibration record ({exc.__class__.__name__}: {exc})")
    _note_other_code(prov)
    for s in stages:
        out.print(f"  {s['stage']}: objective {s['objective']:.4f}; " +
                  ", ".join(f"{p['name']}={p['best']:.4g}" for p in s["parameters"]))
    if target is not None:
        _apply(prov, target)


def _note_other_code(prov: dict) -> None:
    """Say so when a record was fitted on other code than this (another commit, a dirty tree, an
    installed package): its values may not reproduce here."""
    from sphere_track.calibration.provenance import git_commit
    from sphere_track.compose import UserError, source_checkout

    try:
        here = git_commit(source_checkout())
    except UserError:
        here = git_commit(None)
    recorded = str(prov.get("commit", "unknown"))
    if recorded != here or "+dirty" in recorded or "unknown" in recorded:
        err.print(f"note: the record was fitted at commit {recorded}; this code is at {here}")


def register(app: typer.Typer) -> None:
    app.command(help=calibrate.__doc__, context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(calibrate)
