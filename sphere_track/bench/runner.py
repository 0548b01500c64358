"""The bench itself: every measurement of issue #8 in one process, returned as bench.json's dict.

1. each planner over the full flat/sine/dv02 closed loop, logging off: every step's wall time;
2. our plain MPC and the do-mpc peer stepped side by side on the same closed loop (ours drives,
   the peer is handed the same observation at every step): both step times and how far apart
   their first commands are;
3. one full flat/sine/dv02 run of the default planner with the MCAP log written, components wrapped in
   timing proxies: the real-time factor and where the wall time goes; the same run with every
   compiled path off (``INTERPRETED``) beside it, its peer;
4. that run from the command line (`sphere-track run ...` in a process of its own), with the compiled
   artefacts' cache warm and cold (an empty cache: every library compiled in that run).
The configs come from the caller (composed by Hydra), so the bench times what `run` runs, with
one difference: a compiled library missing from the cache is compiled before the measurement that
needs it (``compiled_first``), not in the background while an interpreted run is timed as the
compiled default; ``compiled_missing`` names what ran interpreted after all.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import platform
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sphere_track import compiled
from sphere_track.bench import peer_dompc
from sphere_track.bench.timing import CpuSampled, Stopwatch, TimedProxy, percentiles_ms
from sphere_track.experiment import build, run
from sphere_track.interfaces import Observation, PlannerOutput
from sphere_track.planners.mpc import MPCSettings

PLANNERS = ("mpc", "anmpc_small", "anmpc_large", "vanmpc")
LOOP = ["terrain=flat", "trajectory=sine", "uncertainty=dv02"]  # the paper's main condition (Table I, Fig. 14)
# <planner>_<setting>: planners under the solver settings that are not the default (docs/bench.md)
# every compiled path off: CasADi's interpreter evaluates the same functions (the peer of the default)
INTERPRETED = ["planner.solver.compiled=false", "backend.compiled=false", "controller.compiled=false"]
VARIANTS = {
    "vanmpc_interpreted": ["planner.solver.compiled=false"],
    "mpc_interpreted": ["planner.solver.compiled=false"],
    "vanmpc_ipopt": ["planner.solver.name=ipopt"],
    "mpc_ipopt": ["planner.solver.name=ipopt"],
    "vanmpc_sqp_jit": ["planner.solver.compiled=false", "planner.solver.jit=true"],
}
AGREE_TOL = 1e-3  # max |Δ first command| (m/s, rad): far below what the bottom controllers resolve

ComposeFn = Callable[[list[str]], dict]


class SideBySide:
    """Our planner drives the loop; the peer gets the same observation each step and is timed
    and compared, so both solve exactly the same sequence of problems' initial states."""

    def __init__(self, ours: Any, peer: peer_dompc.DoMPCPlanner) -> None:
        self.ours, self.peer = ours, peer
        self.dt_s = ours.dt_s
        self.ours_ms: list[float] = []
        self.peer_ms: list[float] = []
        self.diff: list[float] = []
        self.peer_failures = 0

    def reset(self, obs: Observation) -> None:
        self.ours.reset(obs)
        self.peer.reset(obs)

    def step(self, obs: Observation, k: int) -> PlannerOutput:
        t0 = time.perf_counter()
        out = self.ours.step(obs, k)
        t1 = time.perf_counter()
        peer_out = self.peer.step(obs, k)
        t2 = time.perf_counter()
        self.ours_ms.append(1e3 * (t1 - t0))
        self.peer_ms.append(1e3 * (t2 - t1))
        self.peer_failures += not peer_out.solver.success
        self.diff.append(float(np.max(np.abs(out.command - peer_out.command))))
        return out


def _load() -> float | None:
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return None


@contextlib.contextmanager
def compiled_first() -> Iterator[list[str]]:
    """The compile policy of one in-process measurement: the default ``background`` becomes
    ``wait``, so a cold cache is compiled before the timing instead of the run being timed on
    CasADi's interpreter while its libraries compile on the other core (a first bench reported
    VAN-MPC at 2.6 ms of CPU a step, the compiled step is 0.55 ms); ``off`` (or a value
    ``compiled`` refuses) is left as it is. Yields a list that names, once the block is done, the
    functions that were asked for compiled and ran interpreted all the same (no compiler, ``off``,
    a failed build)."""
    before = compiled.fallbacks()
    missing: list[str] = []
    with compiled.waiting():
        try:
            yield missing
        finally:
            missing.extend(sorted(k for k, n in compiled.fallbacks().items() if n > before.get(k, 0)))


def planner_steps(compose: ComposeFn, planner: str, extra: list[str]) -> dict[str, Any]:
    """Step times (ms) of one planner over a closed loop with logging off."""
    cfg = compose([f"planner={planner}", *LOOP, *extra])
    with compiled_first() as missing:
        t0 = time.perf_counter()
        c = build(cfg)
        build_s = time.perf_counter() - t0  # with the compile of a library the cache lacked
        sampled = CpuSampled(c.planner)
        res = run(dataclasses.replace(c, planner=sampled))
    stats: dict[str, Any] = percentiles_ms(res.records.step_ms)
    stats.update({
        "cpu": percentiles_ms(sampled.cpu_ms),
        "steps": len(res.records.step_ms),
        "build_s": build_s,
        "solver": cfg["planner"]["solver"]["name"],
        "solver_failures": res.metrics["solver_failures"],
        "d_m": res.metrics["d_m"],
        "d_mr": res.metrics["d_mr"],
        "t_r": res.metrics["t_r"],
        "compiled_missing": missing,
    })
    return stats


def peer_side_by_side(compose: ComposeFn, extra: list[str]) -> dict[str, Any]:
    """Our MPC and do-mpc's on the same loop (flat/sine/dv02), or a note when do-mpc is missing."""
    if not peer_dompc.available():
        return {"available": False, "note": "do-mpc not installed (pip install 'sphere-track[bench]')"}
    cfg = compose(["planner=mpc", *LOOP, *extra])
    with compiled_first() as missing:
        c = build(cfg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # do-mpc's "rterm not set" (none is intended) and casadi notices
            peer = peer_dompc.DoMPCPlanner(MPCSettings.from_cfg(cfg["planner"]), c.trajectory, c.robot.R)
            sbs = SideBySide(c.planner, peer)
            run(dataclasses.replace(c, planner=sbs))
    diff = np.asarray(sbs.diff)
    return {
        "available": True,
        "compiled_missing": missing,
        "ours_ms": percentiles_ms(sbs.ours_ms),
        "peer_ms": percentiles_ms(sbs.peer_ms, ("p50", "p95", "max")),
        "agreement": {
            "tolerance": AGREE_TOL,
            "max_abs_diff": float(diff.max()) if diff.size else None,
            "p50_abs_diff": float(np.median(diff)) if diff.size else None,
            "fraction_within": float(np.mean(diff <= AGREE_TOL)) if diff.size else None,
            "first_step_abs_diff": float(diff[0]) if diff.size else None,
            "agree": bool(diff.size and np.all(diff <= AGREE_TOL)),
            "peer_failures": sbs.peer_failures,
            "steps": int(diff.size),
        },
    }


def closed_loop_split(compose: ComposeFn, extra: list[str]) -> dict[str, Any]:
    """Real-time factor and time split of one full run (the default planner on flat/sine/dv02)
    with its MCAP log written, as `sphere-track run` writes it."""
    cfg = compose([*LOOP, *extra])
    with compiled_first() as missing:
        return _closed_loop_split(cfg, missing)


def _closed_loop_split(cfg: dict, missing: list[str]) -> dict[str, Any]:
    from sphere_track.log import RunLogWriter

    c = build(cfg)
    w = {k: Stopwatch() for k in ("planner", "controllers", "plant", "logging")}
    timed = dataclasses.replace(
        c,
        planner=TimedProxy(c.planner, w["planner"], ("step",)),
        controllers=TimedProxy(c.controllers, w["controllers"], ("torque",)),
        backend=TimedProxy(c.backend, w["plant"], ("apply",)),
    )
    with tempfile.TemporaryDirectory(prefix="sphere_track_bench_") as tmp:
        writer = RunLogWriter(Path(tmp) / "run.mcap")
        t0 = time.perf_counter()
        try:
            res = run(timed, log=TimedProxy(writer, w["logging"]))
        finally:
            writer.close()
        wall = time.perf_counter() - t0
    split = {k: v.total_s for k, v in w.items()}
    split["other"] = max(wall - sum(split.values()), 0.0)  # loop body: references, records, log dicts
    sim = float(res.metrics["sim_time_s"])
    return {
        "labels": c.labels,
        "sim_time_s": sim,
        "wall_s": wall,
        "realtime_factor": sim / wall if wall > 0 else None,
        "split_s": split,
        "plant_calls": w["plant"].calls,
        "plant_ms_per_call": 1e3 * w["plant"].total_s / max(w["plant"].calls, 1),
        "controller_us_per_call": 1e6 * w["controllers"].total_s / max(w["controllers"].calls, 1),
        "compiled_missing": missing,  # filled when the measurement is done (compiled_first)
    }


ONE_RUN = ["planner=vanmpc", *LOOP]  # issue #13: one 37.7 s sine run from the command line


def _wait_for_builds(folder: Path, timeout_s: float = 300.0) -> float:
    """Seconds until no background build is left in ``folder`` (its ``.building`` markers gone),
    at most ``timeout_s``."""
    t0 = time.perf_counter()
    while folder.is_dir() and any(folder.glob("*.building")) and time.perf_counter() - t0 < timeout_s:
        time.sleep(0.5)
    return time.perf_counter() - t0


def _command_line() -> list[str]:
    """`sphere-track` as a user types it: this environment's console script (else the module)."""
    import sys

    exe = Path(sys.executable).with_name("sphere-track")
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "sphere_track.cli.main"]


def one_run_cli(extra: list[str], cold: bool, repeats: int = 3) -> dict[str, Any]:
    """Wall seconds of `sphere-track run <ONE_RUN>` in a process of its own, as a user types it:
    warm (the compiled artefacts cached; the median of ``repeats`` after one priming run) or cold
    (an empty cache dir: what a first run meets, interpreted while the libraries compile in the
    background)."""
    import shutil
    import subprocess

    cmd = _command_line()
    walls: list[float] = []
    with tempfile.TemporaryDirectory(prefix="sphere_track_bench_run_") as tmp:
        env = {**os.environ, "SPHERE_TRACK_NO_PROGRESS": "1"}
        if cold:
            env["SPHERE_TRACK_CACHE"] = str(Path(tmp) / "cache")
        for i in range(1 if cold else repeats + 1):
            run_dir = Path(tmp) / f"run{i}"
            t0 = time.perf_counter()
            proc = subprocess.run([*cmd, "run", *ONE_RUN, *extra, f"hydra.run.dir={run_dir}"],
                                  capture_output=True, text=True, env=env)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
                return {"wall_s": None, "note": f"run failed (exit {proc.returncode}): {tail[0]}"}
            shutil.rmtree(run_dir, ignore_errors=True)
            if cold or i > 0:
                walls.append(wall)
        # A cold run leaves its libraries compiling in the background: wait for them, so they
        # neither take the cores from the measurements after this one nor lose their cache dir.
        builds_s = _wait_for_builds(Path(tmp) / "cache" / "compiled") if cold else None
    return {"wall_s": float(np.median(walls)), "walls_s": walls, "background_builds_s": builds_s,
            "cache": ("cold (an empty cache: the run is interpreted while its libraries compile in the background, "
                      "$SPHERE_TRACK_COMPILE's default)") if cold else f"warm (median of {repeats})",
            "command": "sphere-track run " + " ".join([*ONE_RUN, *extra])}


# `sphere-track config` (issue #12: under 0.6 s): group combinations never composed, each in a cache
# whose YAML parses are on disk (sphere_track/yaml_memo.py) from the priming composes, which use
# every file of the measured ones but none of their combinations: what a user's second day meets
CONFIG_NEW = [["planner=mpc", "terrain=rubber"], ["planner=anmpc_small", "terrain=flat"],
              ["planner=anmpc_large", "terrain=hollow_tiles", "uncertainty=dv02"],
              ["planner=vanmpc_paper", "trajectory=gerono", "uncertainty=dv04"]]
CONFIG_PRIMING = [["planner=mpc"], ["planner=anmpc_small"], ["planner=anmpc_large"], ["planner=vanmpc_paper"],
                  ["terrain=rubber"], ["terrain=flat"], ["terrain=hollow_tiles", "trajectory=gerono"],
                  ["uncertainty=dv02"], ["uncertainty=dv04"]]


def config_cli(quick: bool = False) -> dict[str, Any]:
    """Wall seconds of `sphere-track config ...` in a process of its own, in a cache of its own:
    a group combination never composed (Hydra composes, the schema checks), the same command again
    (both remembered) and a new seed of it (the values applied to the cached compose, then checked)."""
    import subprocess
    import sys

    cmd = _command_line()
    combos = CONFIG_NEW[:2] if quick else CONFIG_NEW
    with tempfile.TemporaryDirectory(prefix="sphere_track_bench_config_") as tmp:
        env = {**os.environ, "SPHERE_TRACK_CACHE": str(Path(tmp) / "cache")}
        # checked too: the schema's roll-gain bound is computed once per cache (roll-gain-ratio-*.json)
        prime = ("import json, sys\nfrom sphere_track.compose import compose, validate_composed\n"
                 "for o in json.loads(sys.argv[1]): validate_composed(compose(o, cached=True), cached=True)\n")
        proc = subprocess.run([sys.executable, "-c", prime, json.dumps(CONFIG_PRIMING)],
                              capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            return {"new_combination_s": None, "note": f"priming failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}"}

        def timed(overrides: list[str]) -> float | None:
            t0 = time.perf_counter()
            done = subprocess.run([*cmd, "config", *overrides], capture_output=True, text=True, env=env)
            return time.perf_counter() - t0 if done.returncode == 0 else None

        new = [timed(o) for o in combos]
        seen = [timed(o) for o in combos]
        new_seed = [timed([*o, "seed=5"]) for o in combos]
    if None in new + seen + new_seed:
        return {"new_combination_s": None, "note": "a `config` command failed"}
    return {"new_combination_s": float(np.median(new)), "new_combination_walls_s": new,
            "seen_before_s": float(np.median(seen)), "new_value_s": float(np.median(new_seed)),
            "commands": ["sphere-track config " + " ".join(o) for o in combos]}


def one_run_warm(compose: ComposeFn, extra: list[str], repeats: int = 3) -> dict[str, Any]:
    """:func:`one_run_cli` with the cache warm: the run's libraries compiled first, as for the
    in-process measurements (``compiled_first``: a first bench under the default policy timed the
    priming run's background compiles' leftovers as warm), and ``compiled_missing`` naming what
    ran interpreted all the same (``$SPHERE_TRACK_COMPILE=off`` on a cache without them)."""
    with compiled_first() as missing:
        build(compose([*ONE_RUN, *extra]))
    return {**one_run_cli(extra, cold=False, repeats=repeats), "compiled_missing": missing}


def bench(
    compose: ComposeFn,
    quick: bool = False,
    paper: Callable[[], tuple[float | None, str]] | None = None,
    progress: Callable[[str], None] = lambda msg: None,
) -> dict[str, Any]:
    """bench.json's content. ``quick`` shortens every run to 3 s of trajectory (smoke test) and
    skips the solver variants and the cold command-line run; ``paper`` runs the paper sweep and
    returns (wall seconds or None, note)."""
    extra = ["trajectory.t_end=3"] if quick else []
    load0 = _load()
    t_start = time.perf_counter()
    planner_ms: dict[str, Any] = {}
    for name in PLANNERS:
        progress(f"planner {name}")
        planner_ms[name] = planner_steps(compose, name, extra)
    variants: dict[str, Any] = {}
    if not quick:  # the other solver settings on the paper's main planner, for the record
        for label, overrides in VARIANTS.items():
            progress(f"variant {label}")
            variants[label] = planner_steps(compose, label.split("_")[0], [*extra, *overrides])
    progress("do-mpc peer")
    peer = peer_side_by_side(compose, extra)
    progress("closed loop")
    loop = closed_loop_split(compose, extra)
    progress("closed loop, interpreted (its peer)")
    loop_peer = closed_loop_split(compose, [*extra, *INTERPRETED])
    progress("one run from the command line, cache warm")
    run_warm = one_run_warm(compose, extra, repeats=1 if quick else 3)
    run_cold = None
    if not quick:
        progress("one run from the command line, cache cold")
        run_cold = one_run_cli(extra, cold=True)
    progress("sphere-track config")
    config = config_cli(quick)
    paper_wall, paper_note = (None, "not run (pass --paper)")
    if paper is not None:
        progress("paper sweep")
        paper_wall, paper_note = paper()
    speedup = None
    if peer.get("available"):
        speedup = peer["peer_ms"]["p50"] / peer["ours_ms"]["p50"]
    solver = compose(["planner=vanmpc", *extra])["planner"]["solver"]
    return {
        "planner_ms": planner_ms,
        "variants": variants,
        "peer_ms": {"do_mpc": peer.get("peer_ms")},
        "peer": peer,
        "speedup_vs_do_mpc": speedup,
        "realtime_factor": loop["realtime_factor"],
        "realtime_factor_interpreted": loop_peer["realtime_factor"],
        "split_s": loop["split_s"],
        "closed_loop": loop,
        "closed_loop_interpreted": loop_peer,
        "one_run_wall_s": run_warm["wall_s"],
        "one_run": {"warm": run_warm, "cold": run_cold},
        "config": config,
        "paper_wall_s": paper_wall,
        "paper_note": paper_note,
        "targets": _targets(planner_ms, speedup, loop["realtime_factor"], paper_wall, run_warm["wall_s"],
                            config["new_combination_s"]),
        "solver": solver,
        "quick": quick,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "load_avg_1min_start": load0,
            "load_avg_1min_end": _load(),
        },
        "bench_wall_s": time.perf_counter() - t_start,
    }


def _targets(planner_ms: Mapping, speedup: float | None, rtf: float | None, paper_wall: float | None,
             one_run: float | None, config_new: float | None = None) -> dict:
    """Issue #13's targets and #12's `config` one, each with the measured value and whether it is met (None: not measured)."""
    v = planner_ms["vanmpc"]
    met = lambda ok, measured: {"measured": measured, "met": ok}  # noqa: E731
    return {
        "realtime_factor_ge_100": met(None if rtf is None else rtf >= 100.0, rtf),
        "vanmpc_p50_le_0.3ms": met(v["p50"] <= 0.3, v["p50"]),
        "vanmpc_p99_le_1ms": met(v["p99"] <= 1.0, v["p99"]),
        "speedup_ge_20": met(None if speedup is None else speedup >= 20.0, speedup),
        "one_run_le_1.2s": met(None if one_run is None else one_run <= 1.2, one_run),
        "paper_wall_le_30s": met(None if paper_wall is None else paper_wall <= 30.0, paper_wall),
        "config_new_combination_lt_0.6s": met(None if config_new is None else config_new < 0.6, config_new),
    }
