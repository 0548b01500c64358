"""`sphere-track cache`: what the on-disk cache holds (compiled libraries, derived values) and how to
empty it. Nothing depends on the cache but speed: an emptied cache is rebuilt as runs need it."""

from __future__ import annotations

import shutil
from collections import Counter

import typer
from rich.console import Console

out = Console()


def _size(n: float) -> str:
    for unit in ("B", "KB", "MB"):
        if n < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GB"


def cache(
    clear: bool = typer.Option(False, "--clear", help="Delete everything in the cache (it is rebuilt as runs need it)."),
    build: bool = typer.Option(False, "--build", help="Compile now every library the paper's set of runs uses "
                               "(minutes on an empty cache), so a first sweep runs none of them interpreted."),
) -> None:
    """Show where the cache is and what it holds: the compiled planner solvers, plant right-hand
    sides and controllers (sphere_track.compiled), and cached derived values."""
    from sphere_track.cache import cache_dir

    if clear and build:
        Console(stderr=True).print("error: --clear and --build: one at a time", highlight=False)
        raise typer.Exit(2)
    if build:
        _build()

    root = cache_dir()
    files = [p for p in root.rglob("*") if p.is_file()] if root.is_dir() else []
    libraries = [p for p in files if p.suffix == ".so"]
    building = [p for p in files if p.suffix == ".building"]
    failed = [p for p in files if p.suffix == ".failed"]
    total = sum(p.stat().st_size for p in files)
    out.print(f"cache: {root} ({len(files)} files, {_size(total)}; $SPHERE_TRACK_CACHE moves it)", highlight=False)
    kinds = Counter(p.stem.rsplit("-", 1)[0] for p in libraries)  # <name>-<key>.so
    for kind, n in sorted(kinds.items()):
        out.print(f"  {kind}: {n} compiled librar{'y' if n == 1 else 'ies'}", highlight=False)
    if building:
        out.print(f"  {len(building)} being compiled now", highlight=False)
    for p in failed:
        first = (p.read_text(errors="replace").strip().splitlines() or ["(no output)"])[0]
        out.print(f"  failed: {p.name}: {first}", highlight=False, soft_wrap=True)
    if clear and root.is_dir():
        shutil.rmtree(root, ignore_errors=True)
        out.print(f"cleared {root}", highlight=False)


def _build() -> None:
    import time

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from sphere_track.warm_cache import build_compiled, paper_jobs

    jobs = paper_jobs()
    t0 = time.perf_counter()
    with Progress(TextColumn("[bold]compiling"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("runs", total=len(jobs))
        made = build_compiled(jobs, lambda done, total: bar.update(task, completed=done))
    out.print(f"built the components of the paper's {len(jobs)} distinct runs: {made} "
              f"librar{'y' if made == 1 else 'ies'} compiled in {time.perf_counter() - t0:.0f} s", highlight=False)


def register(app: typer.Typer) -> None:
    app.command(name="cache")(cache)
