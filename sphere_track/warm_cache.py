"""Every compiled library a set of runs uses, built before the runs (``sphere-track cache --build``).

By default a run that finds a library missing starts its compile in the background and runs on
CasADi's interpreter meanwhile (sphere_track/compiled.py): right for one run, but a first sweep
on a new machine (or after an edit of a planner's or the plant's source, which changes their
keys) then runs its first jobs interpreted, and a first ``bench --paper`` would time them so.
Building each job's components once with the ``wait`` policy compiles all of them first."""

from __future__ import annotations

from collections.abc import Callable, Sequence

PAPER_SWEEPS = ("table1", "table2", "varied")  # `sphere-track paper`'s set


def paper_jobs(extra: Sequence[str] = ()) -> list[list[str]]:
    """The override list of each distinct run of the paper's set (its sweeps' jobs, seed aside:
    a seed changes no compiled library), with ``extra`` overrides after them."""
    from sphere_track.compose import experiment_sweep, sweep_jobs

    jobs = []
    for name in PAPER_SWEEPS:
        swept = [f"{k}={v}" for k, v in experiment_sweep(name).items() if k != "seed"]
        jobs += [[f"experiment={name}", *job, *extra] for job in sweep_jobs(swept)]
    return jobs


def _libraries() -> set[str]:
    from sphere_track.cache import cache_dir

    folder = cache_dir() / "compiled"
    return {p.name for p in folder.glob("*.so")} if folder.is_dir() else set()


def build_compiled(jobs: Sequence[Sequence[str]], progress: Callable[[int, int], None] | None = None) -> int:
    """Builds each job's components (planner, plant, controllers) with the compile policy
    ``wait`` (``compiled.waiting``), so each library they need is in the cache after; the number
    of libraries compiled. ``$SPHERE_TRACK_COMPILE=off`` is kept: then nothing is compiled."""
    from sphere_track import compiled
    from sphere_track.compose import compose, to_plain
    from sphere_track.experiment import build

    before = _libraries()
    with compiled.waiting():
        for i, job in enumerate(jobs):
            build(to_plain(compose(list(job))))
            if progress is not None:
                progress(i + 1, len(jobs))
    return len(_libraries() - before)
