"""`sphere-track cache`: what the on-disk cache holds (compiled libraries, derived values), how to
prune what is no longer used (sphere_track.cache_prune) and how to empty it. Nothing depends on the
cache but speed: an emptied cache is rebuilt as runs need it."""

from __future__ import annotations

import math
import os
import shutil
import sys
from collections import Counter
from pathlib import Path

import typer
from rich.console import Console

from sphere_track.cli.exit_codes import EXIT_BAD_INPUT, EXIT_FAILED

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
    prune: bool = typer.Option(False, "--prune", help="Delete what no run has used for --older-than days "
                               "(default 14), then, with --max-size, the least recently used until the cache "
                               "fits; never a library a running process loaded (up to a quarter of its "
                               "ulimit -n), nor a build in progress."),
    older_than: float = typer.Option(None, "--older-than", metavar="DAYS", show_default=False,
                                     help="With --prune: the age of last use past which an entry goes (default 14)."),
    max_size: float = typer.Option(None, "--max-size", metavar="MB", show_default=False,
                                   help="With --prune: then remove the least recently used until the cache holds at most MB."),
    dry_run: bool = typer.Option(False, "--dry-run", help="With --prune: say what would be removed, remove nothing."),
) -> None:
    """Show where the cache is and what it holds: the compiled planner solvers, plant right-hand
    sides and controllers (sphere_track.compiled), and cached derived values. Each run marks what
    it uses; --prune deletes what has not been used for a while (see --dry-run first)."""
    from sphere_track.cache import cache_dir

    given = [name for name, on in (("--clear", clear), ("--build", build), ("--prune", prune)) if on]
    if len(given) > 1:
        _fail(f"{', '.join(given[:-1])} and {given[-1]}: one at a time")
    if not prune:
        for name, value in (("--older-than", older_than), ("--max-size", max_size), ("--dry-run", dry_run or None)):
            if value is not None:
                _fail(f"{name} is an option of --prune")
    root = cache_dir()
    if os.path.lexists(root) and not root.is_dir():
        _fail(f"the cache {root} is not a folder ($SPHERE_TRACK_CACHE names the cache's folder)")
    if prune:
        _prune(_days(older_than), _megabytes(max_size), dry_run)
        return
    if build:
        _build()

    # one walk, the prune's own, dry: what the cache holds (no link followed, a build's work folder
    # as one entry), which builds are in progress (not a dead one's marker) and what a prune removes
    from sphere_track.cache_prune import DAY_S, DEFAULT_DAYS, prune

    stale = prune(DEFAULT_DAYS * DAY_S, dry_run=True)
    held = [e for e in stale.entries if e.role != "link"]
    # compiled/'s own: not the library a build in progress writes into its work folder
    libraries = [e.name for e in held if e.role == "library"]
    failed = [Path(e.path) for e in held if e.folder == "compiled" and e.name.endswith(".failed")]
    out.print(f"cache: {root} ({sum(e.files for e in held)} files, {_size(sum(e.size for e in held))}; "
              "$SPHERE_TRACK_CACHE moves it)", highlight=False)
    kinds = Counter(name[: -len(".so")].rsplit("-", 1)[0] for name in libraries)  # <name>-<key>.so
    for kind, n in sorted(kinds.items()):
        out.print(f"  {kind}: {n} compiled librar{'y' if n == 1 else 'ies'}", highlight=False)
    if stale.building:
        out.print(f"  {stale.building} being compiled now", highlight=False)
    for p in failed:
        try:
            text = _read_unmarked(p).decode(errors="replace")
        except OSError:
            continue  # removed meanwhile (a prune)
        first = (text.strip().splitlines() or ["(no output)"])[0]
        out.print(f"  failed: {p.name}: {first}", highlight=False, soft_wrap=True)
    if not clear:
        t = stale.total(stale.removed)
        if t.files:
            out.print(f"  not used in {DEFAULT_DAYS:g} days{_left(stale)}: {_files(t.files)} ({_size(t.bytes)}); "
                      "`sphere-track cache --prune` removes them", highlight=False, soft_wrap=True)
    if clear and root.is_dir():
        refused = _clear(root)
        if refused:  # a read-only cache, another user's files: not cleared, whatever was printed above
            path, exc = refused[0]
            Console(stderr=True).print(f"error: could not clear {root}: {exc.strerror or exc}: {path}",
                                       highlight=False, soft_wrap=True)
            raise typer.Exit(EXIT_FAILED)
        out.print(f"cleared {root}", highlight=False)


def _clear(root: Path) -> list[tuple[str, OSError]]:
    """Everything in the cache's folder removed (the folder too, unless it is a link: its contents
    go, the link stays, as rmtree refuses a link); what the system refused, but for files that
    went meanwhile."""
    refused: list[tuple[str, OSError]] = []

    def note(_func, path, exc) -> None:
        exc = exc if isinstance(exc, BaseException) else exc[1]  # onerror gives exc_info, onexc the exception
        if not isinstance(exc, FileNotFoundError):
            refused.append((str(path), exc))

    how = {"onexc": note} if sys.version_info >= (3, 12) else {"onerror": note}
    if not root.is_symlink():
        shutil.rmtree(root, **how)
        return refused
    for child in root.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child, **how)
        else:
            try:
                child.unlink(missing_ok=True)
            except OSError as exc:
                refused.append((str(child), exc))
    return refused


def _read_unmarked(path: Path) -> bytes:
    """``path``'s bytes without setting its access time where the system allows it (the owner's
    O_NOATIME): a listing is no use of a failed build's record, and a read would keep it from
    being pruned (relatime sets the access time of a file read after it was written)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOATIME", 0) | os.O_CLOEXEC)
    except PermissionError:  # O_NOATIME is the owner's
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    with os.fdopen(fd, "rb") as fh:
        return fh.read()


def _fail(message: str) -> None:
    Console(stderr=True).print(f"error: {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(EXIT_BAD_INPUT)


def _days(value: float | None) -> float:
    from sphere_track.cache_prune import DEFAULT_DAYS

    if value is None:
        return DEFAULT_DAYS
    if not math.isfinite(value) or value < 0:
        _fail(f"--older-than must be a number of days >= 0 (got {value:g})")
    return value


def _megabytes(value: float | None) -> int | None:
    if value is None:
        return None
    if not math.isfinite(value) or value < 0:
        _fail(f"--max-size must be a number of MB >= 0 (got {value:g})")
    size = value * 1024 * 1024
    return int(size) if math.isfinite(size) else None  # more than a float holds: no bound


def _files(n: int) -> str:
    return f"{n} file{'' if n == 1 else 's'}"


def _left(done) -> str:
    """What a dead build left goes whatever its age: said so, not counted as unused for days."""
    n = done.leftovers.files
    return f" or left by builds that died ({_files(n)})" if n else ""


def _prune(days: float, max_bytes: int | None, dry_run: bool) -> None:
    from sphere_track.cache_prune import DAY_S, prune

    done = prune(days * DAY_S, max_bytes, dry_run)
    gone, kept = done.total(done.removed), done.total(done.kept)
    verb = "would remove" if dry_run else "removed"
    bound = f" and beyond {_size(max_bytes)}" if max_bytes is not None else ""
    out.print(f"cache: {done.root}: {verb} {_files(gone.files)} ({_size(gone.bytes)}) not used in {days:g} "
              f"day{'' if days == 1 else 's'}{bound}{_left(done)}; kept {_files(kept.files)} ({_size(kept.bytes)})",
              highlight=False, soft_wrap=True)
    kinds = sorted(set(done.removed) | set(done.kept))
    if kinds:
        width = max(len(k) for k in kinds)
        out.print(f"  {'':{width}}  {verb:>20}  {'kept':>20}", highlight=False)
    for kind in kinds:
        r, k = done.removed.get(kind), done.kept.get(kind)
        cell = lambda t: f"{t.files:>6} {_size(t.bytes):>10}" if t else f"{'-':>17}"  # noqa: E731
        out.print(f"  {kind:{width}}  {cell(r):>20}  {cell(k):>20}", highlight=False)
    notes = [f"{n} {one if n == 1 else many}" for n, one, many in (
        (done.in_use, "library held by a running process", "libraries held by running processes"),
        (done.building, "build in progress", "builds in progress"),
        (done.links, "symbolic link, not followed", "symbolic links, not followed")) if n]
    if notes:
        out.print(f"  kept whatever their age: {'; '.join(notes)}", highlight=False)
    if done.refused:  # a read-only cache, another user's folder: the prune did not do what was asked
        Console(stderr=True).print(f"error: could not remove {_files(done.refused)} the prune would have "
                                   f"({done.refusal})", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_FAILED)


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
