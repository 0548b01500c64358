"""`sphere-track bench`: how fast the planners and the closed loop are, against do-mpc on the same
problem (issues #8, #13). Prints a table and writes bench.json; the measuring lives in
``sphere_track.bench.runner``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Optional

import typer
from sphere_track.cli.exit_codes import EXIT_BAD_INPUT
from rich.console import Console
from rich.table import Table

out = Console()
err = Console(stderr=True)


def _compose(overrides: list[str]) -> dict:
    from sphere_track.compose import compose, to_plain

    return to_plain(compose(overrides))


def _paper_wall() -> tuple[Optional[float], str]:
    """Wall seconds of `sphere-track paper --jobs 2` (runs and report) in a scratch dir."""
    from sphere_track.cli.main import LAZY_COMMANDS, app

    names = {c.name or (c.callback.__name__ if c.callback else "") for c in app.registered_commands}
    if "paper" not in names | set(LAZY_COMMANDS):
        return None, "`sphere-track paper` does not exist in this checkout"
    # the paper's libraries compiled first, untimed: on a cold cache its first runs would otherwise
    # be timed on CasADi's interpreter while they compile (sphere_track/warm_cache.py)
    from sphere_track.warm_cache import build_compiled, paper_jobs

    made = build_compiled(paper_jobs())
    with tempfile.TemporaryDirectory(prefix="sphere_track_bench_paper_") as tmp:
        cmd = [sys.executable, "-m", "sphere_track.cli.main", "paper", "--jobs", "2", "--out", str(Path(tmp) / "paper")]
        env = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1"}
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
        return None, f"`sphere-track paper --jobs 2` failed (exit {proc.returncode}): {tail[0]}"
    first = f"; {made} libraries it lacked compiled first, untimed" if made else ""
    return wall, f"sphere-track paper --jobs 2 (every run of the paper set and its report{first})"


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "—" if v is None else format(v, spec)


def _print(result: dict) -> None:
    t = Table(title="planner step, ms (cpu: thread CPU time, not inflated by a busy machine)")
    for col in ("planner", "solver", "p50", "p95", "p99", "max", "cpu", "d_m"):
        left = col in ("planner", "solver")
        t.add_column(col, justify="left" if left else "right", no_wrap=left)
    rows = [*result["planner_ms"].items(), *result["variants"].items()]
    peer = result["peer"]
    for name, r in rows:
        solver = {"sqpmethod": "sqp"}.get(r["solver"], r["solver"])
        t.add_row(name, solver, _fmt(r["p50"]), _fmt(r["p95"]), _fmt(r["p99"]), _fmt(r["max"], ".1f"),
                  _fmt(r["cpu"]["p50"]), _fmt(r["d_m"]))
    if peer.get("available"):
        p = peer["peer_ms"]
        t.add_row("do-mpc", "ipopt", _fmt(p["p50"]), _fmt(p["p95"]), "", _fmt(p["max"], ".1f"), "", "")
    out.print(t)
    if peer.get("available"):
        a = peer["agreement"]
        out.print(f"do-mpc vs ours, side by side: speedup {_fmt(result['speedup_vs_do_mpc'], '.1f')}x at p50; "
                  f"first commands {'agree' if a['agree'] else 'DIFFER'} (max |Δu| {a['max_abs_diff']:.1e}, "
                  f"tolerance {a['tolerance']:.0e})", highlight=False)
    else:
        out.print(f"do-mpc peer: {peer.get('note')}", highlight=False)
    split = result["split_s"]
    loop = result["closed_loop"]
    out.print(f"closed loop {loop['labels']['planner']} {loop['labels']['trajectory']}: "
              f"{loop['sim_time_s']:.1f} s simulated in {loop['wall_s']:.2f} s, real-time factor "
              f"{result['realtime_factor']:.1f}; split " +
              ", ".join(f"{k} {v:.2f} s" for k, v in split.items()), highlight=False)
    peer = result["closed_loop_interpreted"]
    out.print(f"  the same run interpreted (no compiled path): {peer['wall_s']:.2f} s, real-time factor "
              f"{result['realtime_factor_interpreted']:.1f}", highlight=False)
    for label, r in result["one_run"].items():
        if r is not None:
            out.print(f"one run from the command line, cache {label}: {_fmt(r['wall_s'], '.2f')} s"
                      + (f" ({r['note']})" if r.get("note") else ""), highlight=False)
    c = result["config"]
    out.print(f"sphere-track config: a group combination never composed {_fmt(c['new_combination_s'], '.2f')} s, "
              f"seen before {_fmt(c.get('seen_before_s'), '.2f')} s, a new seed of it {_fmt(c.get('new_value_s'), '.2f')} s"
              + (f" ({c['note']})" if c.get("note") else ""), highlight=False)
    out.print(f"paper sweep: {_fmt(result['paper_wall_s'], '.1f')} s ({result['paper_note']})", highlight=False)
    # a number of the interpreter's is not the compiled default's: say where the bench got one
    fell = {name: r.get("compiled_missing") for name, r in [*result["planner_ms"].items(), *result["variants"].items(),
                                                            ("do-mpc side by side", result["peer"]),
                                                            ("closed loop", result["closed_loop"]),
                                                            ("one run, cache warm", result["one_run"]["warm"])]}
    fell = {k: v for k, v in fell.items() if v}
    if fell:
        out.print("[yellow]not compiled[/] (interpreted instead, slower than the default): "
                  + "; ".join(f"{k}: {', '.join(v)}" for k, v in fell.items()), highlight=False)
    missed = [k for k, v in result["targets"].items() if v["met"] is False]
    note = " (quick: 3 s of start transient, not the targets' conditions)" if result["quick"] else ""
    out.print("targets missed: " + (", ".join(missed) if missed else "none") + note, highlight=False)


def bench(
    out_path: Path = typer.Option(Path("bench.json"), "--out", "-o", help="Where to write bench.json."),
    paper: bool = typer.Option(False, "--paper", help="Also time `sphere-track paper --jobs 2` (minutes)."),
    quick: bool = typer.Option(False, "--quick", help="3 s trajectories, no solver variants: a smoke run."),
) -> None:
    """Time every planner, the do-mpc peer and the closed loop; print a table and write bench.json."""
    from sphere_track.bench.runner import bench as run_bench

    from sphere_track.compose import UserError

    try:  # before minutes of measuring: a bench.json that cannot be written loses them all
        out_path.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(out_path.parent, os.W_OK) or out_path.is_dir():
            raise PermissionError(13, "not a writable file path")
    except OSError as exc:
        err.print(f"[bold red]error:[/] cannot write {out_path}: {exc.strerror}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_BAD_INPUT)
    show = os.environ.get("SPHERE_TRACK_NO_PROGRESS") != "1"
    try:
        result = run_bench(
            _compose, quick=quick, paper=_paper_wall if paper else None,
            progress=(lambda msg: err.print(f"bench: {msg}", highlight=False)) if show else (lambda msg: None),
        )
    except UserError as exc:  # the configs in conf/ do not compose: say which, exit 2 like `run`
        err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_BAD_INPUT)
    out_path.write_text(json.dumps(result, indent=2) + "\n")
    _print(result)
    out.print(f"wrote {out_path}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command(name="bench")(bench)
