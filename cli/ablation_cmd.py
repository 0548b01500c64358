"""`sphere-track ablation`: every robust option off, each alone, all on × the seven conditions ×
seeds, for all four planners (issue #11). Rebuilds the ablation section of docs/reproduction.md.

Runs go on a joblib process pool (no MCAP: the table needs the indicators only). MPC has no
adaptive state, so it is run once and shared by every variant. On the flat floor the plant has
no stochastic element and every seed gives the same run: those cells are run at seed 0 only and
that run stands for all seeds (CI 0), which the table's note says.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Optional

import typer
from sphere_track.cli.exit_codes import EXIT_BAD_INPUT, EXIT_INTERRUPTED
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

err = Console(stderr=True, soft_wrap=True, highlight=False)
out = Console(soft_wrap=True, highlight=False)

BEGIN, END = "<!-- ablation:begin (sphere-track ablation rewrites this section) -->", "<!-- ablation:end -->"

_CONDITION_OVERRIDES = {
    ("flat", "sine", "none"): ["terrain=flat", "trajectory=sine", "uncertainty=none"],
    ("flat", "sine", "dv02"): ["terrain=flat", "trajectory=sine", "uncertainty=dv02"],
    ("flat", "sine", "dv04"): ["terrain=flat", "trajectory=sine", "uncertainty=dv04"],
    ("rubber", "sine", "none"): ["terrain=rubber", "trajectory=sine", "uncertainty=none"],
    ("hollow_tiles", "sine", "none"): ["terrain=hollow_tiles", "trajectory=sine", "uncertainty=none"],
    ("grass", "sine", "none"): ["terrain=grass", "trajectory=sine", "uncertainty=none"],
    ("varied", "gerono", "none"): ["terrain=varied", "trajectory=gerono", "uncertainty=none"],
}


def run_one(cfg: dict, tags: dict) -> dict:
    """One closed-loop run in a worker: its metrics with the ablation's tags."""
    from sphere_track import experiment

    m = experiment.run(experiment.build(cfg)).metrics
    return {**{k: m[k] for k in ("terrain", "trajectory", "uncertainty", "seed", "t_r", "d_m", "d_mr", "d_fp",
                                 "e_rmsv", "e_rmsq", "t_re", "e_rmser", "complete")}, **tags}


def _overrides(cond: tuple, planner: str, variant, extra: list[str]) -> list[str]:
    """The overrides of one ablation cell's runs (``variant`` None: MPC, shared by every column)."""
    return [f"planner={planner}", *_CONDITION_OVERRIDES[cond], "progress=false", "log_mcap=false",
            *(variant.overrides() if variant else []), *extra]


def _reusable_digests(cond: tuple, planner: str, seed: int, extra: list[str]) -> set[str]:
    """The ``config_sha256`` a run must have recorded to stand for this cell's run: the config the
    ablation would run, with ``log_mcap`` either way (a recording option: ``paper`` logs, the
    ablation does not; the indicators are the same).  One compose: the other value is set in the
    plain config (a config interpolating ``log_mcap`` elsewhere gives no match: run again)."""
    from sphere_track.compose import compose, to_plain
    from sphere_track.config_digest import config_digest
    from sphere_track.report.ablation import DEFAULT, VARIANTS

    variant = None if planner == "mpc" else next(v for v in VARIANTS if v.name == DEFAULT)
    plain = to_plain(compose([*_overrides(cond, planner, variant, extra), f"seed={seed}"]))
    return {config_digest({**plain, "log_mcap": log}) for log in (True, False)}


def _logged_commit(run_dir: Path) -> str | None:
    """The commit a run's log records (``run`` metadata: ``git_commit``); None without a readable
    log (then the run's code is not known)."""
    from sphere_track.log.reader import read_run

    try:
        return read_run(run_dir / "run.mcap", topics=()).metadata.get("run", {}).get("git_commit")
    except (OSError, ValueError):
        return None


def reused_runs(root: Path, seeds: list[int], extra: list[str] = ()) -> tuple[list[dict], int]:
    """Complete runs of the robust default (and MPC) from a `sphere-track paper` output dir:
    the ablation's "all on" and MPC columns are exactly those runs, so they are not run twice.
    A run stands for its cell only when the config it ran (its ``config_sha256``) is the one the
    ablation would run with these ``extra`` overrides, and the commit its log records is this
    code's: a paper dir made with other overrides (``trajectory.t_end=5``, another horizon) or by
    other code is run again.  Returns the runs and how many complete runs of a cell were set
    aside for that."""
    from sphere_track.source_commit import this_code
    from sphere_track.config_digest import DIGEST_KEY
    from sphere_track.report.ablation import CONDITIONS, PLANNERS

    here = this_code()

    out, set_aside = [], 0
    expected: dict[tuple, set[str]] = {}
    for path in sorted(root.rglob("metrics.json")):
        try:
            m = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        cond = (m.get("terrain"), m.get("trajectory"), m.get("uncertainty"))
        if m.get("planner") not in PLANNERS or cond not in CONDITIONS or m.get("seed") not in seeds or not m.get("complete"):
            continue
        if DIGEST_KEY not in m:  # made before runs recorded their config: not known to be this cell's run
            set_aside += 1
            continue
        key = (cond, m["planner"], m["seed"])
        if key not in expected:
            expected[key] = _reusable_digests(cond, m["planner"], m["seed"], list(extra))
        if m.get(DIGEST_KEY) not in expected[key] or _logged_commit(path.parent) != here:
            set_aside += 1
            continue
        out.append({**{k: m.get(k) for k in ("terrain", "trajectory", "uncertainty", "seed", "t_r", "d_m", "d_mr", "d_fp",
                                              "e_rmsv", "e_rmsq", "t_re", "e_rmser", "complete")},
                    "variant": "shared" if m["planner"] == "mpc" else "all", "base_planner": m["planner"],
                    "replicated": False, "from": str(path.parent)})
    return out, set_aside


def _jobs(seeds: list[int], extra: list[str], skip: set = frozenset()):
    from sphere_track.compose import compose, to_plain
    from sphere_track.report.ablation import CONDITIONS, PLANNERS, VARIANTS

    jobs = []
    for cond in CONDITIONS:
        cond_seeds = seeds[:1] if cond[0] == "flat" else seeds
        for p in PLANNERS:
            variants = [None] if p == "mpc" else list(VARIANTS)
            for v in variants:
                if (cond, p, v.name if v else "shared") in skip:
                    continue
                base = to_plain(compose(_overrides(cond, p, v, extra)))
                for s in cond_seeds:
                    cfg = {**base, "seed": s}
                    jobs.append((cfg, {"variant": v.name if v else "shared", "base_planner": p,
                                       "replicated": cond[0] == "flat"}))
    return jobs


def _replicate(results: list[dict], seeds: list[int]) -> list[dict]:
    """A deterministic (flat-floor) run stands for every seed."""
    out = []
    for r in results:
        if r["replicated"]:
            out += [{**r, "seed": s} for s in seeds]
        else:
            out.append(r)
    return out


def write_section(doc: Path, body: str) -> None:
    text = doc.read_text() if doc.exists() else "# Reproduction\n\n"
    section = f"{BEGIN}\n{body.rstrip()}\n{END}"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + section + rest.split(END, 1)[1]
    else:
        text = text.rstrip() + "\n\n## Ablation of the robust options\n\n" + section + "\n"
    doc.write_text(text)


def ablation(
    ctx: typer.Context,
    seeds: int = typer.Option(5, "--seeds", "-s", min=1, help="Seeds 0..K-1 per stochastic cell."),
    jobs: int = typer.Option(2, "--jobs", "-j", min=1, help="Worker processes."),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Where ablation.json and ablation.md go (default runs/ablation-<date-time>)."),
    doc: Optional[Path] = typer.Option(None, "--doc", help="Rewrite the ablation section of this Markdown file (e.g. docs/reproduction.md)."),
    reuse: Optional[Path] = typer.Option(None, "--reuse", help="A `sphere-track paper --seeds K` dir: its runs whose recorded config and commit are this ablation's (same overrides, same code) are the all-on and MPC columns; the others are run again."),
) -> None:
    """Ablation of the robust options: all off, each alone, all on × 7 conditions × seeds, mean d_m ± 95 % CI."""
    import datetime as dt

    from joblib import Parallel, delayed

    from sphere_track.compose import UserError, validate
    from sphere_track.source_commit import this_code
    from sphere_track.report.ablation import to_markdown

    extra = list(ctx.args)
    try:
        from sphere_track.compose import sweep_jobs

        if extra and len(sweep_jobs(extra)) > 1:  # a list value (planner.R=[10,50]) is one value
            raise UserError("ablation takes single-valued overrides (no sweeps)")
        validate(["planner=vanmpc", *extra])
        if reuse is not None and not reuse.is_dir():
            raise UserError(f"--reuse: no such directory: {reuse}")
        seed_list = list(range(seeds))
        reused, set_aside = reused_runs(reuse, seed_list, extra) if reuse is not None else ([], 0)
        if set_aside:
            err.print(f"--reuse: {set_aside} complete run(s) in {reuse} ran another config or other code than "
                      f"this ablation's (other overrides, another commit, no log): they are run again")
        have: dict[tuple, set] = {}
        for r in reused:
            have.setdefault(((r["terrain"], r["trajectory"], r["uncertainty"]), r["base_planner"], r["variant"]), set()).add(r["seed"])
        skip = {k for k, v in have.items() if v == set(seed_list)}  # only cells with every seed are reused
        reused = [r for r in reused if ((r["terrain"], r["trajectory"], r["uncertainty"]), r["base_planner"], r["variant"]) in skip]
        job_list = _jobs(seed_list, extra, skip)
    except UserError as exc:
        err.print(f"[bold red]error:[/] {exc}")
        raise typer.Exit(EXIT_BAD_INPUT)
    dest = out_dir or Path("runs") / f"ablation-{dt.datetime.now():%Y-%m-%d_%H-%M-%S}"
    dest.mkdir(parents=True, exist_ok=True)
    out.print(f"ablation: {len(job_list)} runs on {jobs} processes into {dest}")
    t0 = time.perf_counter()
    show = os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1" and err.is_terminal
    results = []
    # the Gerono runs are ~3x the sine runs: last, so an interrupted ablation misses the fewest cells
    job_list.sort(key=lambda j: j[0]["trajectory"]["name"] == "gerono")
    interrupted = False
    with Progress(TextColumn("[bold]ablation"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  TimeRemainingColumn(), console=err, disable=not show) as bar:
        task = bar.add_task("runs", total=len(job_list))
        pool = Parallel(n_jobs=jobs, return_as="generator_unordered")
        try:
            for r in pool(delayed(run_one)(cfg, tags) for cfg, tags in job_list):
                results.append(r)
                bar.advance(task)
                if len(results) % 20 == 0:  # a partial record survives a kill
                    (dest / "ablation.partial.json").write_text(json.dumps(results) + "\n")
        except KeyboardInterrupt:
            interrupted = True
            err.print(f"interrupted after {len(results)}/{len(job_list)} runs: writing the table of those")
    n_done = len(results)
    results = _replicate(results, list(range(seeds))) + reused
    wall = time.perf_counter() - t0
    note = ("Flat-floor cells have no stochastic element: one run stands for every seed (CI 0). "
            "MPC has no adaptive state: the same runs in every column.")
    if interrupted:
        note += f" INTERRUPTED: {n_done} of {len(job_list)} runs; cells with fewer seeds have wider intervals or none."
    body = to_markdown(results, list(range(seeds)), note)
    stamp = (f"Rebuilt by `sphere-track ablation --seeds {seeds} --jobs {jobs}"
             + (f" --doc {doc}" if doc else "") + (f" --reuse {reuse}" if reuse else "")
             + (" " + " ".join(extra) if extra else "") + "` on "
             f"{dt.datetime.now():%Y-%m-%d %H:%M} at commit `{this_code()}` "
             f"({len(job_list)} runs, {wall:.0f} s"
             + (f"; the all-on and MPC columns are the {len(reused)} runs of `{reuse}`" if reused else "") + ").\n\n")
    (dest / "ablation.json").write_text(json.dumps({"seeds": seeds, "overrides": extra, "runs": results}, indent=1) + "\n")
    (dest / "ablation.md").write_text(stamp + body)
    if doc is not None:
        write_section(doc, stamp + body)
    out.print(body)
    out.print(f"ablation: {dest / 'ablation.md'}" + (f"; section rewritten in {doc}" if doc else ""))
    if interrupted:
        raise typer.Exit(EXIT_INTERRUPTED)


def register(app: typer.Typer) -> None:
    app.command(help=ablation.__doc__, context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(ablation)
